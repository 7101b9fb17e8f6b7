"""A Zenoh session with one simulation: discovery, acknowledged commands, subscriptions.

`connect(args)` opens the session the connection arguments describe (args.py), finds the
simulation with a get on `<prefix>/*/info` (or `<prefix>/<sim>/info` with --sim), and returns
a `Client` whose keys come from that `info` reply (keys.py). Every payload is MessagePack
with field names, so replies are dicts. A command sent as the payload of a get is
acknowledged: `command()` returns the decoded reply (an Event {tick, t, kind, key, cmd} for
most commands) or raises `DaemonError` with the daemon's error code and message; when nothing
answers it raises `Unreachable`.
"""

import json
import re
import threading
import time

import msgpack
import zenoh

from .args import DEFAULT_CONNECT, DEFAULT_MODE, DEFAULT_PREFIX, DEFAULT_TIMEOUT
from .errors import ClientError, DaemonError, Unreachable
from .keys import Keys

#: The Zenoh encoding of every payload.
MSGPACK = "application/msgpack"

#: One key segment: no wildcards, nothing Zenoh reserves.
_SEGMENT = re.compile(r"^[^/*$?#]+$")


def pack(obj):
    return msgpack.packb(obj, use_bin_type=True)


def unpack(data):
    return msgpack.unpackb(data, raw=False)


def check_prefix(prefix):
    """Raises ClientError unless `prefix` is one or more plain key segments."""
    if not prefix or not all(_SEGMENT.match(s) for s in prefix.split("/")):
        raise ClientError("invalid_key", f"--prefix {prefix!r} is not a plain key (segments "
                          "without wildcards, separated by single slashes)")


def zenoh_config(zenoh_file=None, connect=(), listen=(), mode=None):
    """The session configuration, as the particled CLI builds it: with `zenoh_file`, that
    file with the given endpoints and mode replacing its own; without, a `mode` (default
    client) session of `connect` (default tcp/127.0.0.1:7447) with multicast scouting off."""
    if zenoh_file:
        conf = zenoh.Config.from_file(str(zenoh_file))
    else:
        conf = zenoh.Config()
        mode = mode or DEFAULT_MODE
        connect = list(connect) or [DEFAULT_CONNECT]
        conf.insert_json5("scouting/multicast/enabled", "false")
    if mode:
        conf.insert_json5("mode", json.dumps(mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def _decode_error(payload):
    try:
        body = unpack(payload)
    except Exception:  # not MessagePack: show it as text
        return DaemonError("error", payload.decode("utf-8", "replace"))
    if isinstance(body, dict) and "code" in body:
        return DaemonError(str(body["code"]), str(body.get("message", "")))
    return DaemonError("error", repr(body))


def _zenoh_error(e):
    text = str(e)
    cut = text.find(" at /")  # Zenoh appends source locations
    return ClientError("zenoh", (text[:cut] if cut > 0 else text).strip())


class Client:
    """A Zenoh session talking to one simulation; `keys` are its keys (keys.Keys)."""

    def __init__(self, session, keys, info=None, timeout=DEFAULT_TIMEOUT, place=""):
        self.session = session
        self.keys = keys
        self.first_info = info or {}
        self.timeout = timeout
        self.place = place or "the configured endpoints"
        self._tokens = []

    @property
    def root(self):
        """P, the key every key of this simulation is under."""
        return self.keys.root

    @property
    def sim(self):
        """The simulation's name, the <sim> key segment."""
        return self.first_info.get("name") or self.root.rsplit("/", 1)[-1]

    # -- raw queries -------------------------------------------------------------------------

    def query(self, key, payload=None, timeout=None):
        """A get on `key`, with `payload` (packed) if given; the decoded payload of the reply.
        Raises DaemonError on an error reply and Unreachable when nothing answers."""
        wait = self.timeout if timeout is None else timeout
        kwargs = {"timeout": wait}
        if payload is not None:
            kwargs["payload"] = pack(payload)
            kwargs["encoding"] = MSGPACK
        try:
            replies = list(self.session.get(key, **kwargs))
        except zenoh.ZError as e:
            raise _zenoh_error(e)
        for r in replies:
            if r.ok is not None:
                try:
                    return unpack(r.ok.payload.to_bytes())
                except Exception as e:
                    raise ClientError("decode", f"undecodable reply on {key}: {e}")
            raise _decode_error(r.err.payload.to_bytes())
        raise Unreachable(
            f"nothing answered {key} within {wait:g} s at {self.place}: is a daemon "
            f"simulating '{self.sim}' running?"
        )

    def command(self, key, cmd, timeout=None):
        """Sends `cmd` (a dict) on `key` (one of self.keys) as an acknowledged command.

        Returns the reply (usually an Event {tick, t, kind, key, cmd}); raises DaemonError on
        an error reply and Unreachable when nothing answers."""
        return self.query(key, cmd, timeout)

    def put(self, key, cmd):
        """Fire-and-forget: the outcome only appears on keys.events."""
        self.session.put(key, pack(cmd), encoding=MSGPACK)

    def subscribe(self, key, callback):
        """Subscribes to `key` (keys.state, keys.stats or keys.events); `callback` gets each
        decoded message. Returns the subscriber (undeclare() it, or close the client)."""

        def on_sample(sample):
            callback(unpack(sample.payload.to_bytes()))

        return self.session.declare_subscriber(key, on_sample)

    # -- the protocol's queries and commands -------------------------------------------------

    def info(self):
        return self.query(self.keys.info)

    def snapshot(self):
        return self.query(self.keys.snapshot)

    def param_get(self, names=None):
        """Current values of the named parameters (all when `names` is None), as a dict."""
        cmd = {"op": "get"}
        if names is not None:
            cmd["names"] = list(names)
        return self.command(self.keys.param, cmd)

    def param_set(self, values):
        """Sets several parameters at one step boundary, all or none."""
        return self.command(self.keys.param, {"op": "set", "values": dict(values)})

    def control(self, op, timeout=None, **fields):
        return self.command(self.keys.control, dict(op=op, **fields), timeout)

    def force(self, cmd):
        return self.command(self.keys.force, cmd)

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

        sub = self.session.declare_subscriber(self.keys.stats, on_stats)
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
        """Declares the liveliness token keys.client(client); forces tagged with this client
        are released by the daemon when the token goes (undeclared, or the session closed or
        lost)."""
        try:
            key = self.keys.client(client)
        except ValueError as e:
            raise ClientError("invalid_key", str(e))
        token = self.session.liveliness().declare_token(key)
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


def discover(session, prefix=DEFAULT_PREFIX, timeout=DEFAULT_TIMEOUT, sim=None):
    """The simulations answering `<prefix>/*/info` (or `<prefix>/<sim>/info`) within
    `timeout`: {name: (the key the reply came on, the info dict)}."""
    check_prefix(prefix)
    selector = f"{prefix}/{sim or '*'}/info"
    deadline = time.monotonic() + timeout
    while True:
        found = {}
        try:
            replies = session.get(
                selector,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=max(0.1, deadline - time.monotonic()),
            )
        except zenoh.ZError as e:
            raise _zenoh_error(e)
        for r in replies:
            if r.ok is None:
                continue
            key = str(r.ok.key_expr)
            try:
                info = unpack(r.ok.payload.to_bytes())
            except Exception:
                continue
            if not isinstance(info, dict):
                continue
            name = str(info.get("name") or key[: -len("/info")].rsplit("/", 1)[-1])
            found.setdefault(name, (key, info))
        # Right after opening, routes may not be known yet: retry until the timeout.
        if found or time.monotonic() >= deadline:
            return found
        time.sleep(0.1)


def open_session(args):
    """The Zenoh session the connection arguments describe, and where it looks (for
    messages)."""
    endpoints = list(args.connect or [])
    zenoh_file = getattr(args, "zenoh", None)
    if not zenoh_file and not endpoints:
        endpoints = [DEFAULT_CONNECT]
    place = ", ".join(endpoints) or f"the network of {zenoh_file}"
    try:
        conf = zenoh_config(zenoh_file, endpoints, getattr(args, "listen", None) or [],
                            getattr(args, "mode", None))
    except (zenoh.ZError, OSError, ValueError) as e:
        raise ClientError("zenoh", f"bad Zenoh configuration: {e}")
    try:
        return zenoh.open(conf), place
    except zenoh.ZError as e:
        raise Unreachable(f"no daemon found at {place}: {_zenoh_error(e).message}")


def connect(args):
    """Opens the session described by the connection arguments and finds the simulation
    (exactly one must answer unless --sim names it). Returns a Client."""
    check_prefix(args.prefix)
    if args.sim is not None and not _SEGMENT.match(args.sim):
        raise ClientError("invalid_key", f"--sim {args.sim!r} is not one plain key segment")
    session, place = open_session(args)
    try:
        found = discover(session, args.prefix, args.timeout, args.sim)
        if not found:
            what = f"{args.prefix}/{args.sim or '*'}/info"
            raise Unreachable(
                f"no daemon found at {place} (nothing answered {what} within "
                f"{args.timeout:g} s; is `particled run` running there?)"
            )
        if len(found) > 1:
            raise ClientError(
                "ambiguous",
                f"several simulations answer at {place}: " + ", ".join(sorted(found))
                + "; choose one with --sim",
            )
        replied_on, info = next(iter(found.values()))
        return Client(session, Keys.from_info(info, replied_on), info, args.timeout, place)
    except BaseException:
        session.close()
        raise
