//! Drags that carry `ttl_ms`: a deadman for frozen clients. Each such drag is due for
//! release `ttl_ms` after the last drag of its id; a later drag of the id renews it (or,
//! without `ttl_ms`, makes it permanent), and a `set` or `clear` of the id forgets it.

use std::time::{Duration, Instant};

use crate::protocol::ForceCmd;

/// When each deadman drag is due, by id. Few at a time: a list.
#[derive(Debug, Default)]
pub struct Deadlines {
    due: Vec<(String, Instant)>,
}

impl Deadlines {
    pub fn is_empty(&self) -> bool {
        self.due.is_empty()
    }

    /// Notes an applied force command, at `now`.
    pub fn note(&mut self, cmd: &ForceCmd, now: Instant) {
        match cmd {
            ForceCmd::Drag {
                id,
                ttl_ms: Some(ms),
                ..
            } => {
                let at = now + Duration::from_millis(*ms);
                match self.due.iter_mut().find(|(d, _)| d == id) {
                    Some(slot) => slot.1 = at,
                    None => self.due.push((id.clone(), at)),
                }
            }
            ForceCmd::Drag { id, .. } | ForceCmd::Set { id, .. } => self.forget(id),
            ForceCmd::Clear { id: Some(id) } => self.forget(id),
            ForceCmd::Clear { id: None } => self.due.clear(),
            ForceCmd::Impulse { .. } => {}
        }
    }

    /// Forgets `id` (its force went another way).
    pub fn forget(&mut self, id: &str) {
        self.due.retain(|(d, _)| d != id);
    }

    /// One id whose deadline has passed at `now`, removed from the list.
    pub fn pop_expired(&mut self, now: Instant) -> Option<String> {
        let i = self.due.iter().position(|(_, at)| *at <= now)?;
        Some(self.due.swap_remove(i).0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drag(id: &str, ttl_ms: Option<u64>) -> ForceCmd {
        ForceCmd::Drag {
            id: id.into(),
            particle: 0,
            target: [0.0; 3],
            stiffness: 1.0,
            damping_ratio: 1.0,
            client: None,
            ttl_ms,
        }
    }

    #[test]
    fn a_drag_is_due_at_its_last_renewal_plus_its_ttl() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut d = Deadlines::default();
        d.note(&drag("a", Some(100)), t0);
        d.note(&drag("b", Some(50)), t0);
        d.note(&drag("a", Some(100)), t0 + ms(80)); // renewed: due at 180
        assert_eq!(d.pop_expired(t0 + ms(49)), None);
        assert_eq!(d.pop_expired(t0 + ms(50)).as_deref(), Some("b"));
        assert_eq!(d.pop_expired(t0 + ms(179)), None);
        assert_eq!(d.pop_expired(t0 + ms(180)).as_deref(), Some("a"));
        assert!(d.is_empty());
        // Without ttl_ms, or set or cleared, the id is no longer due.
        d.note(&drag("a", Some(10)), t0);
        d.note(&drag("a", None), t0);
        d.note(&drag("b", Some(10)), t0);
        d.note(
            &ForceCmd::Clear {
                id: Some("b".into()),
            },
            t0,
        );
        d.note(&drag("c", Some(10)), t0);
        d.note(&ForceCmd::Clear { id: None }, t0);
        assert_eq!(d.pop_expired(t0 + ms(1000)), None);
    }
}
