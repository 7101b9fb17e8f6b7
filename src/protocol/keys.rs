//! The key space of one daemon, `P = <prefix>/<sim>` and the keys under it, and the checks
//! that a prefix or a name can be part of a key.

use super::{Keys, ProtocolError};

/// The keys of one daemon: `P = <prefix>/<sim>` and everything under it (PROTOCOL.md, "Key
/// space").
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeySpace {
    root: String,
    state: String,
    state_packed: String,
    state_packed_f32: String,
    stats: String,
    events: String,
    force: String,
    param: String,
    control: String,
    info: String,
    snapshot: String,
    alive: String,
    clients: String,
}

impl KeySpace {
    /// `prefix` may have several segments (`lab/particled`); `sim` is exactly one. Neither may
    /// hold wildcards or characters Zenoh reserves.
    pub fn new(prefix: &str, sim: &str) -> Result<Self, ProtocolError> {
        check_key_prefix(prefix)?;
        check_key_segment(sim)?;
        let root = format!("{prefix}/{sim}");
        let key = |suffix: &str| format!("{root}/{suffix}");
        Ok(KeySpace {
            state: key("state"),
            state_packed: key("state/packed"),
            state_packed_f32: key("state/packed/f32"),
            stats: key("stats"),
            events: key("events"),
            force: key("cmd/force"),
            param: key("cmd/param"),
            control: key("cmd/control"),
            info: key("info"),
            snapshot: key("snapshot"),
            alive: key("alive"),
            clients: key("clients/*"),
            root,
        })
    }

    /// `P` itself.
    pub fn root(&self) -> &str {
        &self.root
    }

    pub fn state(&self) -> &str {
        &self.state
    }

    /// `P/state/packed`: the states with binary arrays (the addition `state.packed`).
    pub fn state_packed(&self) -> &str {
        &self.state_packed
    }

    /// `P/state/packed/f32`: the same with `f32` arrays (the addition `state.packed.f32`).
    pub fn state_packed_f32(&self) -> &str {
        &self.state_packed_f32
    }

    pub fn stats(&self) -> &str {
        &self.stats
    }

    pub fn events(&self) -> &str {
        &self.events
    }

    pub fn force(&self) -> &str {
        &self.force
    }

    pub fn param(&self) -> &str {
        &self.param
    }

    pub fn control(&self) -> &str {
        &self.control
    }

    pub fn info(&self) -> &str {
        &self.info
    }

    pub fn snapshot(&self) -> &str {
        &self.snapshot
    }

    /// The daemon's liveliness token.
    pub fn alive(&self) -> &str {
        &self.alive
    }

    /// `P/clients/*`: what the daemon's liveliness subscriber watches.
    pub fn clients(&self) -> &str {
        &self.clients
    }

    /// `P/clients/<client>`: the liveliness token a client declares.
    pub fn client(&self, client: &str) -> Result<String, ProtocolError> {
        check_key_segment(client)?;
        Ok(format!("{}/clients/{client}", self.root))
    }

    /// The client named by a key under [`KeySpace::clients`], if it is one.
    pub fn client_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let rest = key.strip_prefix(self.root.as_str())?;
        let name = rest.strip_prefix("/clients/")?;
        (!name.is_empty() && !name.contains('/')).then_some(name)
    }

    /// `info.keys`.
    pub fn keys(&self) -> Keys {
        Keys {
            state: self.state.clone(),
            stats: self.stats.clone(),
            events: self.events.clone(),
            force: self.force.clone(),
            param: self.param.clone(),
            control: self.control.clone(),
            snapshot: self.snapshot.clone(),
            state_packed: Some(self.state_packed.clone()),
            state_packed_f32: Some(self.state_packed_f32.clone()),
        }
    }
}

/// Checks that `prefix` can start a key: one or more segments, no wildcards, nothing Zenoh
/// reserves.
pub fn check_key_prefix(prefix: &str) -> Result<(), ProtocolError> {
    let bad = |reason: &str| ProtocolError::BadKey {
        key: prefix.to_owned(),
        reason: reason.to_owned(),
    };
    zenoh::key_expr::nonwild_keyexpr::new(prefix).map_err(|e| bad(&e.to_string()))?;
    if prefix.starts_with('@') {
        return Err(bad("`@` starts Zenoh's reserved key space"));
    }
    Ok(())
}

/// Checks that `segment` is exactly one key segment (a sim or client name).
pub fn check_key_segment(segment: &str) -> Result<(), ProtocolError> {
    check_key_prefix(segment)?;
    if segment.contains('/') {
        return Err(ProtocolError::BadKey {
            key: segment.to_owned(),
            reason: "must be a single key segment, without `/`".to_owned(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_space_follows_the_protocol() {
        let keys = KeySpace::new("particled", "line").expect("valid");
        assert_eq!(keys.root(), "particled/line");
        assert_eq!(keys.state(), "particled/line/state");
        assert_eq!(keys.state_packed(), "particled/line/state/packed");
        assert_eq!(keys.state_packed_f32(), "particled/line/state/packed/f32");
        assert_eq!(
            keys.keys().state_packed.as_deref(),
            Some("particled/line/state/packed")
        );
        assert_eq!(keys.stats(), "particled/line/stats");
        assert_eq!(keys.events(), "particled/line/events");
        assert_eq!(keys.force(), "particled/line/cmd/force");
        assert_eq!(keys.param(), "particled/line/cmd/param");
        assert_eq!(keys.control(), "particled/line/cmd/control");
        assert_eq!(keys.info(), "particled/line/info");
        assert_eq!(keys.snapshot(), "particled/line/snapshot");
        assert_eq!(keys.alive(), "particled/line/alive");
        assert_eq!(keys.clients(), "particled/line/clients/*");
        assert_eq!(
            keys.client("alice").expect("valid"),
            "particled/line/clients/alice"
        );
        assert_eq!(
            keys.client_of("particled/line/clients/alice"),
            Some("alice")
        );
        assert_eq!(keys.client_of("particled/other/clients/alice"), None);
        assert_eq!(keys.client_of("particled/line/clients/a/b"), None);
        assert_eq!(keys.keys().snapshot, "particled/line/snapshot");

        let nested = KeySpace::new("lab/particled", "cloth").expect("multi-segment prefix");
        assert_eq!(nested.control(), "lab/particled/cloth/cmd/control");

        for (prefix, sim) in [
            ("particled", "a/b"),
            ("particled", "*"),
            ("particled", ""),
            ("particled/", "x"),
            ("parti**", "x"),
            ("@admin", "x"),
            ("particled", "x?y"),
            ("particled", "x#y"),
        ] {
            assert!(
                matches!(
                    KeySpace::new(prefix, sim),
                    Err(ProtocolError::BadKey { .. })
                ),
                "{prefix:?} / {sim:?} should be rejected"
            );
        }
    }
}
