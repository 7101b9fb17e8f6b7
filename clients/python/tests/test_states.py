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


def packed(tick, t, x, v=None, dtype="f64"):
    """A packed State as the daemon writes it: little-endian float64 (or float32) binaries."""
    layout = {"f64": "<3d", "f32": "<3f"}[dtype]
    msg = {"tick": tick, "t": t, "n": len(x), "dtype": dtype,
           "x": b"".join(struct.pack(layout, *p) for p in x)}
    if v is not None:
        msg["v"] = b"".join(struct.pack(layout, *p) for p in v)
    return pc.unpack(pc.pack(msg))


def single(rows):
    """rows rounded to float32 (to nearest, as struct and the daemon round) and widened."""
    return [[struct.unpack("<f", struct.pack("<f", c))[0] for c in row] for row in rows]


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

    def test_f32_states_decode_to_the_values_rounded_to_float32(self):
        import numpy as np

        x = [[0.1, -2.5e-3, 1 / 3], [1e20, -0.0, 7.0]]
        v = [[3.3, 0.0, -1.0], [2.0 ** -20, 5.5, 1e-3]]
        msg = packed(5, 0.25, x, v, dtype="f32")
        self.assertEqual(len(msg["x"]), 12 * 2)
        state = pc.unpack_state(msg)
        self.assertEqual(bits(state["x"]), bits(single(x)))
        self.assertEqual(bits(state["v"]), bits(single(v)))
        self.assertNotEqual(state["x"][0][0], 0.1, "0.1 has no float32 of its own")
        ax, av = pc.packed_arrays(msg)
        self.assertEqual((ax.shape, ax.dtype), ((2, 3), np.dtype("<f4")))
        self.assertEqual(ax.astype("<f8").tolist(), single(x))
        self.assertEqual(av.astype("<f8").tolist(), single(v))

    def test_malformed_packed_states_are_refused(self):
        good = packed(1, 0.1, vectors(2), vectors(2))
        for change in [{"dtype": "f32"}, {"dtype": "f16"}, {"dtype": None}, {"n": 3}, {"n": -1}, {"n": 2.0},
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
