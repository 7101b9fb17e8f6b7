"""Decoding State messages: the plain ones of P/state and the packed ones of P/state/packed.

A packed State (the protocol addition `state.packed`, announced in `info.additions`) is the
dict {tick, t, n, dtype, x, v?} whose `x` and `v` are bytes: 3n little-endian float64 each,
particle by particle. `packed_arrays` views them as numpy arrays of shape (n, 3) without
copying (numpy is needed only there); `unpack_state` turns one into the plain State dict
{tick, t, x: [[x, y, z], ...], v?} with the same floats, bit for bit, without numpy.
"""

import struct

#: The one dtype a packed State has today, and numpy's name for it.
DTYPES = {"f64": "<f8"}

#: What `info.additions` lists when the daemon publishes P/state/packed.
ADDITION = "state.packed"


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
        if len(data) != 24 * n:
            raise ValueError(f"packed State: {name} has {len(data)} bytes, expected 24 * {n}")
    return n, DTYPES[dtype]


def is_packed(msg):
    """Whether `msg` (a decoded State) is a packed one."""
    return isinstance(msg, dict) and "dtype" in msg and isinstance(msg.get("x"), (bytes, bytearray))


def packed_arrays(msg):
    """(x, v) of a packed State as read-only numpy float64 arrays of shape (n, 3), views of
    the message's bytes; v is None when the daemon publishes no velocities."""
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
    layout = struct.Struct("<3d")

    def lists(data):
        return [list(p) for p in layout.iter_unpack(data)] if n else []

    out = {"tick": msg["tick"], "t": msg["t"], "x": lists(msg["x"])}
    if "v" in msg:
        out["v"] = lists(msg["v"])
    return out
