//! Coalescing of mouse-spring updates sent as puts: the newest target for an id supersedes the ones still waiting.

use std::collections::HashMap;
use std::sync::Mutex;

use crate::daemon::stepper::sync::lock;
use crate::protocol::ForceCmd;

/// Drag puts waiting for the stepping thread, at most one per force id.
///
/// A mouse sends a new target for the same id many times a step; queueing each would fill the
/// command queue with targets that are stale before their turn. Instead the bus side offers
/// each drag put here ([`Drags::offer`]): the first one for an id queues one request carrying
/// the id and a ticket, and later ones replace the waiting command in place. When the
/// request's turn comes the stepping thread takes the newest command for that ticket
/// ([`Drags::take`]).
///
/// Any other command on the same id (a `set`, a `clear`, an acknowledged `drag`, the release
/// of its client) drops the waiting drag as it is queued itself
/// ([`Drags::queue_superseding`]): the later command replaces or removes that force anyway,
/// and the stale ticket then finds nothing, so commands on one id take effect in the order
/// they were sent.
#[derive(Debug, Default)]
pub struct Drags {
    inner: Mutex<Inner>,
}

#[derive(Debug, Default)]
struct Inner {
    pending: HashMap<String, Pending>,
    next_ticket: u64,
}

#[derive(Debug)]
struct Pending {
    ticket: u64,
    cmd: ForceCmd,
}

impl Inner {
    fn supersede(&mut self, scope: Scope<'_>) {
        match scope {
            Scope::Id(id) => {
                self.pending.remove(id);
            }
            Scope::Every => self.pending.clear(),
            Scope::Client(client) => self
                .pending
                .retain(|_, waiting| waiting.cmd.client() != Some(client)),
        }
    }
}

/// The waiting drags a later command supersedes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope<'a> {
    /// The drag for one force id: a `set`, `clear` or acknowledged `drag` of that id.
    Id(&'a str),
    /// Every drag: a `clear` of every client force.
    Every,
    /// The drags tagged with a client: its release.
    Client(&'a str),
}

impl<'a> Scope<'a> {
    /// What a force command supersedes (nothing, for an impulse).
    pub fn of(cmd: &'a ForceCmd) -> Option<Scope<'a>> {
        match cmd {
            ForceCmd::Clear { id: None } => Some(Scope::Every),
            ForceCmd::Impulse { .. } => None,
            other => other.id().map(Scope::Id),
        }
    }
}

/// What became of an offered drag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offered {
    /// The first for its id: a request with this ticket was queued.
    Queued(u64),
    /// It replaced the waiting drag for its id, whose request is already queued.
    Merged,
}

impl Drags {
    /// Offers a drag put for `id`. If none is waiting for `id`, `queue` is called with a new
    /// ticket to queue the request that will apply it; if `queue` fails, the drag is not kept
    /// and its error is returned. The lock is held across `queue`, which must not block.
    pub fn offer<E>(
        &self,
        id: &str,
        cmd: ForceCmd,
        queue: impl FnOnce(u64) -> Result<(), E>,
    ) -> Result<Offered, E> {
        let mut inner = lock(&self.inner);
        if let Some(waiting) = inner.pending.get_mut(id) {
            waiting.cmd = cmd;
            return Ok(Offered::Merged);
        }
        let ticket = inner.next_ticket;
        inner.next_ticket += 1;
        queue(ticket)?;
        inner
            .pending
            .insert(id.to_string(), Pending { ticket, cmd });
        Ok(Offered::Queued(ticket))
    }

    /// The newest drag for `id` if `ticket` is still the one waiting for it; `None` if a later
    /// command superseded it.
    pub fn take(&self, id: &str, ticket: u64) -> Option<ForceCmd> {
        let mut inner = lock(&self.inner);
        match inner.pending.get(id) {
            Some(waiting) if waiting.ticket == ticket => inner.pending.remove(id).map(|p| p.cmd),
            _ => None,
        }
    }

    /// Queues a command that comes after any waiting drag put in `scope` (with `queue`, which
    /// must not block) and, once it is queued, drops those drags: they would be replaced or
    /// removed by it anyway. If `queue` fails, nothing is dropped. The lock is held
    /// throughout, so a drag put cannot slip in between and be lost.
    pub fn queue_superseding<E>(
        &self,
        scope: Scope<'_>,
        queue: impl FnOnce() -> Result<(), E>,
    ) -> Result<(), E> {
        let mut inner = lock(&self.inner);
        queue()?;
        inner.supersede(scope);
        Ok(())
    }

    /// Drops the waiting drags in `scope` now.
    pub fn supersede(&self, scope: Scope<'_>) {
        lock(&self.inner).supersede(scope);
    }

    /// How many drags are waiting.
    pub fn len(&self) -> usize {
        lock(&self.inner).pending.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drag(id: &str, x: f64, client: Option<&str>) -> ForceCmd {
        ForceCmd::Drag {
            id: id.into(),
            particle: 0,
            target: [x, 0.0, 0.0],
            stiffness: 10.0,
            damping_ratio: 1.0,
            client: client.map(Into::into),
            ttl_ms: None,
        }
    }

    fn target(cmd: &ForceCmd) -> f64 {
        match cmd {
            ForceCmd::Drag { target, .. } => target[0],
            other => panic!("not a drag: {other:?}"),
        }
    }

    #[test]
    fn the_newest_target_is_taken_and_one_request_is_queued() {
        let drags = Drags::default();
        let mut queued = Vec::new();
        for i in 0..1000 {
            drags
                .offer("m", drag("m", i as f64, None), |t| {
                    queued.push(t);
                    Ok::<_, ()>(())
                })
                .unwrap();
        }
        assert_eq!(queued.len(), 1);
        assert_eq!(drags.len(), 1);
        let taken = drags.take("m", queued[0]).expect("waiting");
        assert_eq!(target(&taken), 999.0);
        assert!(drags.is_empty());
        // The next one queues again.
        let again = drags.offer("m", drag("m", 5.0, None), |_| Ok::<_, ()>(()));
        assert!(matches!(again, Ok(Offered::Queued(t)) if t != queued[0]));
    }

    #[test]
    fn ids_are_coalesced_apart() {
        let drags = Drags::default();
        let a = drags.offer("a", drag("a", 1.0, None), |_| Ok::<_, ()>(()));
        let b = drags.offer("b", drag("b", 2.0, None), |_| Ok::<_, ()>(()));
        let (Ok(Offered::Queued(a)), Ok(Offered::Queued(b))) = (a, b) else {
            panic!("both queue");
        };
        assert_eq!(target(&drags.take("b", b).unwrap()), 2.0);
        assert_eq!(target(&drags.take("a", a).unwrap()), 1.0);
    }

    #[test]
    fn a_refused_request_keeps_nothing() {
        let drags = Drags::default();
        let full = drags.offer("m", drag("m", 1.0, None), |_| Err("full"));
        assert_eq!(full, Err("full"));
        assert!(drags.is_empty());
        let next = drags.offer("m", drag("m", 2.0, None), |_| Ok::<_, ()>(()));
        assert!(
            matches!(next, Ok(Offered::Queued(_))),
            "the next one queues"
        );
    }

    /// drag(1) put, clear, drag(2) put: the first ticket must not apply drag 2 before the
    /// clear, or the clear would remove the force its sender meant to keep.
    #[test]
    fn a_later_command_on_the_id_keeps_the_order() {
        let drags = Drags::default();
        let Ok(Offered::Queued(first)) =
            drags.offer("m", drag("m", 1.0, None), |_| Ok::<_, ()>(()))
        else {
            panic!("queues");
        };
        drags
            .queue_superseding(Scope::Id("m"), || Ok::<_, ()>(()))
            .unwrap();
        let Ok(Offered::Queued(second)) =
            drags.offer("m", drag("m", 2.0, None), |_| Ok::<_, ()>(()))
        else {
            panic!("queues again after the clear");
        };
        assert_eq!(
            drags.take("m", first),
            None,
            "the stale ticket finds nothing"
        );
        assert_eq!(target(&drags.take("m", second).unwrap()), 2.0);
    }

    #[test]
    fn clear_all_and_release_supersede() {
        let drags = Drags::default();
        for (id, client) in [("a", Some("c1")), ("b", Some("c2")), ("c", None)] {
            drags
                .offer(id, drag(id, 0.0, client), |_| Ok::<_, ()>(()))
                .unwrap();
        }
        drags.supersede(Scope::Client("c1"));
        assert_eq!(drags.len(), 2);
        let refused = drags.queue_superseding(Scope::Every, || Err("full"));
        assert_eq!(refused, Err("full"));
        assert_eq!(
            drags.len(),
            2,
            "a command that was not queued supersedes nothing"
        );
        drags
            .queue_superseding(Scope::Every, || Ok::<_, ()>(()))
            .unwrap();
        assert!(drags.is_empty());
    }

    #[test]
    fn scopes_of_force_commands() {
        let clear_all = ForceCmd::Clear { id: None };
        let impulse = ForceCmd::Impulse {
            particles: vec![0],
            force: [1.0, 0.0, 0.0],
        };
        let m = drag("m", 0.0, None);
        assert_eq!(Scope::of(&clear_all), Some(Scope::Every));
        assert_eq!(Scope::of(&impulse), None);
        assert_eq!(Scope::of(&m), Some(Scope::Id("m")));
    }
}
