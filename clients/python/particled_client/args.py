"""Command-line arguments shared by the scripts: the connection options and value types.

The connection options are the `particled` CLI's (--zenoh, --connect, --listen, --prefix,
--sim, --timeout, with its defaults: a Zenoh client of tcp/127.0.0.1:7447, multicast
scouting off, 5 s per reply), plus --mode, which the CLI leaves to a --zenoh file.
"""

import argparse
import math

#: Where `particled run` listens, and clients connect, by default.
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
#: The first key segment(s).
DEFAULT_PREFIX = "particled"
#: Seconds to wait for each reply.
DEFAULT_TIMEOUT = 5.0
#: The Zenoh mode without --zenoh: a client of the daemon's peer, as the CLI's verbs are.
DEFAULT_MODE = "client"


def add_connection_args(parser):
    """Adds the connection options to an argparse parser; returns their group."""
    g = parser.add_argument_group("connection")
    g.add_argument(
        "--zenoh",
        metavar="FILE.json5",
        help="Zenoh configuration file (see config/zenoh/); --connect, --listen and --mode "
        "replace what it says. Without it: a Zenoh client of --connect with multicast "
        "scouting off",
    )
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to connect to (repeatable; default {DEFAULT_CONNECT} without "
        "--zenoh, where `particled run` listens by default)",
    )
    g.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (repeatable; none by default without --zenoh)",
    )
    g.add_argument(
        "--mode",
        choices=["client", "peer"],
        default=None,
        help=f"Zenoh session mode (default {DEFAULT_MODE}, as the particled CLI; with --zenoh, "
        "the file's)",
    )
    g.add_argument(
        "--sim",
        metavar="NAME",
        help="the <sim> key segment (the scene name unless the daemon got --name); "
        "by default found with a get on <prefix>/*/info, which must find exactly one "
        "simulation",
    )
    g.add_argument(
        "--prefix",
        default=DEFAULT_PREFIX,
        help=f"first key segment(s), for finding the simulation (default {DEFAULT_PREFIX})",
    )
    g.add_argument(
        "--timeout",
        type=positive_float,
        default=DEFAULT_TIMEOUT,
        metavar="SECONDS",
        help=f"how long to wait for each reply (default {DEFAULT_TIMEOUT:g} s)",
    )
    return g


def positive_float(text):
    """argparse type for a positive, finite number."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}")
    if not (x > 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return x


def vec3(text):
    """argparse type for 'x,y,z'."""
    parts = [p for p in text.replace(" ", "").split(",") if p != ""]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected x,y,z (3 numbers), got {text!r}")
    try:
        v = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,z (3 numbers), got {text!r}")
    if not all(math.isfinite(c) for c in v):
        raise argparse.ArgumentTypeError(f"components must be finite, got {text!r}")
    return v


def float_list(text):
    """argparse type for 'a,b,c' (at least one number)."""
    try:
        v = [float(p) for p in text.replace(" ", "").split(",") if p != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    if not v:
        raise argparse.ArgumentTypeError("expected at least one number")
    return v


def int_list(text):
    """argparse type for '0,1,2' (non-negative integers)."""
    try:
        v = [int(p) for p in text.replace(" ", "").split(",") if p != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}")
    if not v or any(i < 0 for i in v):
        raise argparse.ArgumentTypeError(f"expected non-negative integers, got {text!r}")
    return v
