"""The keys of one simulation, as its daemon's `info` reply states them.

A client knows only the prefix (`particled` by default) before it finds a simulation: the
discovery get `<prefix>/*/info` (or `<prefix>/<sim>/info` with --sim) is the one key built
from it. Every other key comes from that reply: `info.keys` names the keys of state, stats,
events, cmd/force, cmd/param, cmd/control and snapshot (and, where the daemon lists them,
state_packed, state_packed_f32, info, alive and clients); a key the reply does not list is taken under the key the reply came
on (`P/info` gives `P`), as PROTOCOL.md's key space places it.
"""

#: Where PROTOCOL.md's key space puts each key under P = <prefix>/<sim>.
SUFFIXES = {
    "state": "state",
    "state_packed": "state/packed",
    "state_packed_f32": "state/packed/f32",
    "stats": "stats",
    "events": "events",
    "force": "cmd/force",
    "param": "cmd/param",
    "control": "cmd/control",
    "info": "info",
    "snapshot": "snapshot",
    "alive": "alive",
    "clients": "clients/*",
}


class Keys:
    """The concrete keys of one simulation: `keys.state`, `keys.force`, `keys.client(name)`."""

    def __init__(self, root, listed=None):
        """`root` is P; `listed` maps names of SUFFIXES to keys that replace the defaults."""
        self.root = root
        listed = listed or {}
        for name, suffix in SUFFIXES.items():
            key = listed.get(name)
            setattr(self, name, str(key) if key else f"{root}/{suffix}")

    @classmethod
    def from_info(cls, info, replied_on):
        """The keys of the simulation whose `info` reply came on the key `replied_on`."""
        root = replied_on[: -len("/info")] if replied_on.endswith("/info") else replied_on
        listed = info.get("keys") if isinstance(info, dict) else None
        return cls(root, listed if isinstance(listed, dict) else {})

    def client(self, name):
        """The liveliness token a client named `name` declares (P/clients/<name>)."""
        if not name or "/" in name or any(c in name for c in "*$?#"):
            raise ValueError(f"a client name is one key segment, got {name!r}")
        pattern = self.clients
        if pattern.endswith("/*"):
            return pattern[:-1] + name
        return f"{pattern}/{name}"

    def as_dict(self):
        return {name: getattr(self, name) for name in SUFFIXES}

    def __repr__(self):
        return f"Keys({self.root!r}, {self.as_dict()!r})"
