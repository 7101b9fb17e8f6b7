"""Unit tests of particled_client.states: packed States (P/state/packed) decode to the floats
they were made of, bit for bit, with and without numpy, and malformed ones are refused."""

import math
import struct
import sys
import unittest

import msgpack

import particled_client as pc

AWKWARD = [-0.0, sys.float_info.min / 3, sys.float_info.max, -sys.float_info.max,
           sys.float_info.epsilon, 1 / 3, -math.pi * 1e-300, 0.0101, 0.13]


def vectors(n, shift=0):
    """n vectors of awkward floats (signed zero, subnormals, extremes, no short decimal)."""
    flat = [AWKWARD[(j + shift) % len(AWKWARD)] * (1 + j) for j in range(3 * n)]
    return [flat[3 * i:3 * i + 3] for i in range(n)]


def packed(tick, t, x, v=None):
    """A packed State as the daemon writes it: little-endian float64 binaries."""
    msg = {"tick": tick, "t": t, "n": len(x), "dtype": "f64",
           "x": b"".join(struct.pack("<3d", *p) for p in x)}
    if v is not None:
        msg["v"] = b"".join(struct.pack("<3d", *p) for p in v)
    return pc.unpack(pc.pack(msg))


def bits(rows):
    return [struct.pack("<d", c) for row in rows for c in row]


class PackedStates(unittest.TestCase):
    def test_unpack_state_gives_the_plain_state_bit_for_bit(self):
        for n, with_v in [(0, True), (1, True), (4, False), (1000, True)]:
            x, v = vectors(n), vectors(n, shift=4)
            msg = packed(12, 0.012, x, v if with_v else None)
            self.assertTrue(pc.is_packed(msg))
            plain = pc.unpack(pc.pack({"tick": 12, "t": 0.012, "x": x,
                                       **({"v": v} if with_v else {})}))
            self.assertFalse(pc.is_packed(plain))
            state = pc.unpack_state(msg)
            self.assertEqual(sorted(state), sorted(plain))
            self.assertEqual(bits(state["x"]), bits(plain["x"]))
            self.assertEqual(bits(state["x"]), bits(x))
            if with_v:
                self.assertEqual(bits(state["v"]), bits(v))
            # A plain State passes through unchanged.
            self.assertIs(pc.unpack_state(plain), plain)

    def test_packed_arrays_are_numpy_views_of_the_same_bits(self):
        import numpy as np

        x, v = vectors(50), vectors(50, shift=2)
        msg = packed(3, 0.5, x, v)
        ax, av = pc.packed_arrays(msg)
        self.assertEqual(ax.shape, (50, 3))
        self.assertEqual(ax.dtype, np.dtype("<f8"))
        self.assertEqual(ax.tobytes(), msg["x"])
        self.assertEqual([struct.pack("<d", c) for c in ax.ravel().tolist()], bits(x))
        self.assertEqual(av[7].tolist(), v[7])
        self.assertFalse(ax.flags.writeable, "a view of the message, not a copy")
        _, none = pc.packed_arrays(packed(3, 0.5, x))
        self.assertIsNone(none)
        empty, _ = pc.packed_arrays(packed(0, 0.0, []))
        self.assertEqual(empty.shape, (0, 3))

    def test_malformed_packed_states_are_refused(self):
        good = packed(1, 0.1, vectors(2), vectors(2))
        for change in [{"dtype": "f32"}, {"dtype": None}, {"n": 3}, {"n": -1}, {"n": 2.0},
                       {"x": good["x"][:-1]}, {"v": b""}, {"x": [0.0] * 6}]:
            bad = dict(good, **change)
            with self.subTest(change=str(change)[:40]):
                with self.assertRaises(ValueError):
                    pc.packed_arrays(bad)
                if pc.is_packed(bad):
                    with self.assertRaises(ValueError):
                        pc.unpack_state(bad)

    def test_the_key_comes_from_info_or_sits_under_state(self):
        keys = pc.Keys.from_info({"keys": {"state_packed": "lab/a/out/packed"}}, "lab/a/info")
        self.assertEqual(keys.state_packed, "lab/a/out/packed")
        self.assertEqual(pc.Keys("particled/a").state_packed, "particled/a/state/packed")


if __name__ == "__main__":
    unittest.main()
