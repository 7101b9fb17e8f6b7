#!/usr/bin/env python3
"""Shared client code for the particled Python scripts (wire protocol version 1).

Import it from a script next to it:

    import particled_client as pc

    parser = argparse.ArgumentParser(...)
    pc.add_connection_args(parser)
    args = parser.parse_args()
    with pc.connect(args) as client:
        print(client.info()["integrator"])
        client.param_set({"penalty.k": 2000.0})
        reply = client.command("cmd/control", {"op": "pause"})

Run it directly to print what a daemon reports about itself:

    python3 scripts/particled_client.py [--connect tcp/127.0.0.1:7447] [--sim NAME] [--json]

Every payload is MessagePack with field names (so replies are dicts). A command sent as the
payload of a Zenoh `get` is acknowledged: `command()` returns the decoded reply (an Event map
{tick, t, kind, key, cmd} for most commands) or raises `DaemonError` carrying the daemon's
error `code` (bad_request, not_found, out_of_range, incorrect_state, unsupported, internal)
and `message`. When nothing answers, `Unreachable` (code "unreachable") is raised.
`main_guard()` turns these into one line `error: <code>: <message>` on stderr and an exit
status (1 for an error reply, 3 when no daemon answers, 130 on Ctrl-C), without a traceback.
"""

import argparse
import json
import signal
import sys
import threading
import time

try:
    import msgpack
    import zenoh
except ImportError as e:  # pragma: no cover - depends on the machine
    sys.stderr.write(
        f"error: missing Python package ({e.name}): "
        "pip install -r scripts/requirements.txt\n"
    )
    sys.exit(4)

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
DEFAULT_PREFIX = "particled"
DEFAULT_TIMEOUT = 5.0

#: Exit statuses used by every script.
EXIT_ERROR = 1  # the daemon replied with an error, or the experiment failed
EXIT_UNREACHABLE = 3  # no daemon answered
EXIT_INTERRUPTED = 130  # Ctrl-C


class DaemonError(Exception):
    """An error reply ({code, message}) from the daemon, or a client-side failure."""

    def __init__(self, code, message):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class Unreachable(DaemonError):
    """Nothing answered a query: no daemon at the endpoint, or no simulation of that name."""

    def __init__(self, message):
        super().__init__("unreachable", message)


def add_connection_args(parser):
    """Adds --connect, --mode, --sim, --prefix and --timeout to an argparse parser."""
    g = parser.add_argument_group("connection")
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to connect to (repeatable; default {DEFAULT_CONNECT}, "
        "where `particled run` listens by default)",
    )
    g.add_argument(
        "--mode",
        choices=["peer", "client"],
        default="peer",
        help="Zenoh session mode (default peer; use client to go through a router)",
    )
    g.add_argument(
        "--sim",
        metavar="NAME",
        help="the <sim> key segment (the scene name unless the daemon got --name); "
        "by default discovered with a get on <prefix>/*/info, which must find "
        "exactly one simulation",
    )
    g.add_argument(
        "--prefix",
        default=DEFAULT_PREFIX,
        help=f"first key segment (default {DEFAULT_PREFIX})",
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
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}")
    if not (x > 0 and x < float("inf")):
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
    if not all(abs(c) < float("inf") for c in v):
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


def zenoh_config(endpoints, mode="peer"):
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    # The daemon's default is a loopback peer with multicast scouting off: connect directly.
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def pack(obj):
    return msgpack.packb(obj, use_bin_type=True)


def unpack(data):
    return msgpack.unpackb(data, raw=False)


def _decode_error(payload):
    try:
        body = unpack(payload)
        if isinstance(body, dict) and "code" in body:
            return DaemonError(str(body["code"]), str(body.get("message", "")))
        return DaemonError("error", repr(body))
    except Exception:  # not msgpack: show it as text
        return DaemonError("error", payload.decode("utf-8", "replace"))


class Client:
    """A Zenoh session talking to one simulation `<prefix>/<sim>`."""

    def __init__(self, session, sim, prefix=DEFAULT_PREFIX, timeout=DEFAULT_TIMEOUT,
                 endpoints=()):
        self.session = session
        self.sim = sim
        self.prefix = prefix
        self.timeout = timeout
        self.endpoints = list(endpoints)
        self._tokens = []

    # -- keys and raw queries ------------------------------------------------------------

    @property
    def root(self):
        return f"{self.prefix}/{self.sim}"

    def key(self, suffix):
        return f"{self.root}/{suffix}"

    def _where(self):
        return ", ".join(self.endpoints) or "the configured endpoints"

    def query(self, key, payload=None, timeout=None):
        """A get on `key`; returns the decoded payload of the one reply."""
        kwargs = {"timeout": self.timeout if timeout is None else timeout}
        if payload is not None:
            kwargs["payload"] = pack(payload)
        try:
            replies = list(self.session.get(key, **kwargs))
        except zenoh.ZError as e:
            raise DaemonError("zenoh", str(e))
        for r in replies:
            if r.ok is not None:
                return unpack(r.ok.payload.to_bytes())
            raise _decode_error(r.err.payload.to_bytes())
        raise Unreachable(
            f"no reply on {key} within {kwargs['timeout']:g} s from {self._where()} "
            "(is `particled run` running there, and is --sim right?)"
        )

    def command(self, key_suffix, cmd, timeout=None):
        """Sends `cmd` (a dict) as an acknowledged command on <root>/<key_suffix>.

        Returns the reply dict (usually an Event {tick, t, kind, key, cmd}); raises
        DaemonError(code, message) on an error reply and Unreachable when nothing answers.
        """
        return self.query(self.key(key_suffix), cmd, timeout)

    def put(self, key_suffix, cmd):
        """Fire-and-forget: the outcome only appears on <root>/events."""
        self.session.put(self.key(key_suffix), pack(cmd), encoding="application/msgpack")

    # -- the protocol's queries and commands ------------------------------------------------

    def info(self):
        return self.query(self.key("info"))

    def snapshot(self):
        return self.query(self.key("snapshot"))

    def param_get(self, names=None):
        """Current values of the named parameters (all when `names` is None), as a dict."""
        cmd = {"op": "get"}
        if names is not None:
            cmd["names"] = list(names)
        return self.command("cmd/param", cmd)

    def param_set(self, values):
        """Sets several parameters at one step boundary, all or none."""
        return self.command("cmd/param", {"op": "set", "values": dict(values)})

    def control(self, op, timeout=None, **fields):
        return self.command("cmd/control", dict(op=op, **fields), timeout)

    def force(self, cmd):
        return self.command("cmd/force", cmd)

    def pause(self):
        return self.control("pause")

    def resume(self):
        return self.control("resume")

    def reset(self):
        return self.control("reset")

    def step(self, n=1, timeout=None):
        """Runs n steps while paused; the reply comes after they ran."""
        return self.control("step", timeout=timeout, n=int(n))

    def is_paused(self, wait=1.5):
        """Whether the loop is paused, from the next Stats message (about 10 Hz)."""
        got = threading.Event()
        box = {}

        def on_stats(sample):
            try:
                box["paused"] = bool(unpack(sample.payload.to_bytes())["paused"])
                got.set()
            except Exception:
                pass

        sub = self.session.declare_subscriber(self.key("stats"), on_stats)
        try:
            if got.wait(wait):
                return box["paused"]
        finally:
            sub.undeclare()
        # No stats: compare ticks instead.
        t0 = self.snapshot()["tick"]
        time.sleep(0.1)
        return self.snapshot()["tick"] == t0

    def declare_client_token(self, client):
        """Declares the liveliness token <root>/clients/<client>; forces tagged with this
        client are released by the daemon when the token goes (undeclared, or the session
        closed or lost)."""
        token = self.session.liveliness().declare_token(self.key(f"clients/{client}"))
        self._tokens.append(token)
        return token

    def close(self):
        for token in self._tokens:
            try:
                token.undeclare()
            except Exception:
                pass
        self._tokens.clear()
        try:
            self.session.close()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def discover(session, prefix, timeout, endpoints=()):
    """The names of the simulations answering <prefix>/*/info: {sim: info}."""
    deadline = time.monotonic() + timeout
    while True:
        found = {}
        for r in session.get(f"{prefix}/*/info", timeout=max(0.1, deadline - time.monotonic())):
            if r.ok is None:
                continue
            key = str(r.ok.key_expr)
            try:
                info = unpack(r.ok.payload.to_bytes())
            except Exception:
                continue
            sim = key[len(prefix) + 1:].rsplit("/", 1)[0]
            found[sim] = info
        # Right after opening, routes may not be known yet: retry until the timeout.
        if found or time.monotonic() >= deadline:
            return found
        time.sleep(0.1)


def connect(args):
    """Opens the session described by the connection arguments and resolves --sim."""
    endpoints = args.connect or [DEFAULT_CONNECT]
    try:
        session = zenoh.open(zenoh_config(endpoints, args.mode))
    except zenoh.ZError as e:
        raise DaemonError("zenoh", f"cannot open a Zenoh session: {e}")
    try:
        sim = args.sim
        if sim is None:
            found = discover(session, args.prefix, args.timeout, endpoints)
            if not found:
                raise Unreachable(
                    f"no simulation answered {args.prefix}/*/info via {', '.join(endpoints)} "
                    f"within {args.timeout:g} s (is `particled run` running? "
                    "try --connect ENDPOINT)"
                )
            if len(found) > 1:
                raise DaemonError(
                    "ambiguous",
                    "several simulations answer: " + ", ".join(sorted(found))
                    + "; choose one with --sim",
                )
            sim = next(iter(found))
        return Client(session, sim, args.prefix, args.timeout, endpoints)
    except BaseException:
        session.close()
        raise


def main_guard(main):
    """Runs main() and turns errors into `error: <code>: <message>` and an exit status.
    SIGTERM is handled like Ctrl-C, so that scripts clean up (release forces, restore
    parameters) when they are terminated."""

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    try:
        status = main()
    except Unreachable as e:
        sys.stderr.write(f"error: {e.code}: {e.message}\n")
        return EXIT_UNREACHABLE
    except DaemonError as e:
        sys.stderr.write(f"error: {e.code}: {e.message}\n")
        return EXIT_ERROR
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return 0
    return 0 if status is None else status


def _main():
    parser = argparse.ArgumentParser(
        description="Print a running particled daemon's info (protocol, integrators, "
        "parameters with their values and ranges).",
        epilog="Exit status: 0 ok, 1 error reply, 3 no daemon answered.",
    )
    add_connection_args(parser)
    parser.add_argument("--json", action="store_true", help="print the Info reply as JSON")
    args = parser.parse_args()

    def run():
        with connect(args) as c:
            info = c.info()
            if args.json:
                print(json.dumps(info, indent=2))
                return 0
            print(f"{c.root}: protocol {info['protocol']}, particled {info['version']}, "
                  f"{info['particles']} particle(s), integrator {info['integrator']}, "
                  f"dt {info['dt']:g} s, rtf {info['rtf_target']:g}")
            for p in info["params"]:
                rng = ""
                if "min" in p or "max" in p:
                    rng = f" [{p.get('min', '')}, {p.get('max', '')}]"
                print(f"  {p['name']:<24} {p['type']:<6} {json.dumps(p['value']):<18}{rng}  "
                      f"{p['doc']}")
            return 0

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(_main())
