"""particled_client: the Python client of a running particled daemon (wire protocol 1).

    import argparse
    import particled_client as pc

    parser = argparse.ArgumentParser()
    pc.add_connection_args(parser)        # --zenoh --connect --listen --mode --sim --prefix --timeout
    args = parser.parse_args()

    def run():
        with pc.connect(args) as c:       # finds the simulation; c.keys come from its info
            print(c.info()["integrator"])
            c.param_set({"penalty.k": 2000.0})
            c.control("pause")

    sys.exit(pc.main_guard(run))          # error lines and the particled CLI's exit statuses

Modules: args (command-line options and value types), client (Client, connect, discover),
keys (the key space from `info`), states (decoding plain and packed State messages), errors
(exceptions and exit statuses). `python -m
particled_client` prints what a daemon reports about itself. docs/python.md is the manual.
"""

from .args import (
    DEFAULT_CONNECT,
    DEFAULT_MODE,
    DEFAULT_PREFIX,
    DEFAULT_TIMEOUT,
    add_connection_args,
    float_list,
    int_list,
    positive_float,
    vec3,
)
from .client import MSGPACK, Client, connect, discover, open_session, pack, unpack, zenoh_config
from .errors import (
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_REJECTED,
    EXIT_UNREACHABLE,
    EXIT_USAGE,
    ClientError,
    DaemonError,
    Unreachable,
    main_guard,
)
from .keys import Keys
from .states import is_packed, packed_arrays, unpack_state

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_CONNECT",
    "DEFAULT_MODE",
    "DEFAULT_PREFIX",
    "DEFAULT_TIMEOUT",
    "EXIT_FAILURE",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_REJECTED",
    "EXIT_UNREACHABLE",
    "EXIT_USAGE",
    "MSGPACK",
    "Client",
    "ClientError",
    "DaemonError",
    "Keys",
    "Unreachable",
    "add_connection_args",
    "connect",
    "discover",
    "float_list",
    "int_list",
    "is_packed",
    "main_guard",
    "open_session",
    "pack",
    "packed_arrays",
    "positive_float",
    "unpack",
    "unpack_state",
    "vec3",
    "zenoh_config",
]
