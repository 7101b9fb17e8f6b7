"""Decoding State messages: the plain ones of P/state and the packed ones of P/state/packed
(and P/state/packed/f32).

A packed State (the protocol addition `state.packed`, announced in `info.additions`) is the
dict {tick, t, n, dtype, x, v?} whose `x` and `v` are bytes: 3n little-endian float64 each
(dtype "f64"), particle by particle; on P/state/packed/f32 (the addition `state.packed.f32`)
they are float32 (dtype "f32"), each value rounded to nearest, in half the bytes.
`packed_arrays` views them as numpy arrays of shape (n, 3) without copying (numpy is needed
only there); `unpack_state` turns one into the plain State dict {tick, t, x: [[x, y, z], ...],
v?} with the same floats (float32 ones widened), bit for bit, without numpy.
"""

import struct

#: The dtypes a packed State has: numpy's name for each, and struct's for one particle.
DTYPES = {"f64": "<f8", "f32": "<f4"}
_LAYOUTS = {"f64": "<3d", "f32": "<3f"}

#: What `info.additions` lists when the daemon publishes P/state/packed.
ADDITION = "state.packed"

#: What `info.additions` lists when the daemon publishes P/state/packed/f32.
ADDITION_F32 = "state.packed.f32"


def _check(msg):
    """The particle count and numpy dtype of a packed State; ValueError if it is not one."""
    if not isinstance(msg, dict):
        raise ValueError(f"a packed State is a map, got {type(msg).__name__}")
    dtype = msg.get("dtype")
    if dtype not in DTYPES:
        raise ValueError(f"packed State: unknown dtype {dtype!r} (known: {sorted(DTYPES)})")
    n = msg.get("n")
    if not isinstance(n, int) or isinstance(n, bool) or n < 0:
        raise ValueError(f"packed State: n must be a count, got {n!r}")
    for name in ("x", "v"):
        if name not in msg:
            if name == "x":
                raise ValueError("packed State: no x")
            continue
        data = msg[name]
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise ValueError(f"packed State: {name} must be a binary, got {type(data).__name__}")
        size = struct.calcsize(_LAYOUTS[dtype])
        if len(data) != size * n:
            raise ValueError(
                f"packed State: {name} has {len(data)} bytes, expected {size} * {n}")
    return n, DTYPES[dtype]


def is_packed(msg):
    """Whether `msg` (a decoded State) is a packed one."""
    return isinstance(msg, dict) and "dtype" in msg and isinstance(msg.get("x"), (bytes, bytearray))


def packed_arrays(msg):
    """(x, v) of a packed State as read-only numpy arrays of shape (n, 3) (float64, or
    float32 for dtype "f32"), views of the message's bytes; v is None when the daemon
    publishes no velocities."""
    import numpy as np

    n, dtype = _check(msg)

    def view(data):
        return np.frombuffer(data, dtype=dtype).reshape(n, 3)

    return view(msg["x"]), (view(msg["v"]) if "v" in msg else None)


def unpack_state(msg):
    """The plain State dict of `msg`: a packed State decoded, a plain one as it is."""
    if not is_packed(msg):
        return msg
    n, _ = _check(msg)
    layout = struct.Struct(_LAYOUTS[msg["dtype"]])

    def lists(data):
        return [list(p) for p in layout.iter_unpack(data)] if n else []

    out = {"tick": msg["tick"], "t": msg["t"], "x": lists(msg["x"])}
    if "v" in msg:
        out["v"] = lists(msg["v"])
    return out
