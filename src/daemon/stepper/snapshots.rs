//! The snapshot desk: `P/snapshot` is answered from a copy of the run that the stepping thread
//! makes at a step boundary when one is asked for, never through the command queue, and
//! still after every command that arrived before the query.
//!
//! A query takes a [`Ticket`] where it arrives (the bus callback): the stepping thread's
//! change count then, and how many queued commands had been sent. A copy answers it once it
//! is at least that new and has those commands applied. While a query waits, the stepping
//! thread applies everything queued ahead of it at the next boundary (as for run control),
//! and makes one copy at the end of that boundary for every query waiting. The copy is
//! encoded once, by the first query it answers, off the stepping thread. While nothing
//! changes (a paused loop), every query is answered from the copy there is.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use tokio::sync::{watch, OnceCell};

use super::queue::Admission;
use crate::protocol::{self, Error, Snapshot};

/// A copy of the run at one boundary, and what it can answer.
#[derive(Debug, Default)]
pub struct Copy {
    /// The stepping thread's change count when the copy was made.
    epoch: u64,
    /// Queued commands applied when the copy was made.
    handled: u64,
    /// None only before the first copy.
    snapshot: Option<Snapshot>,
    encoded: OnceCell<Vec<u8>>,
}

impl Copy {
    fn answers(&self, ticket: Ticket) -> bool {
        self.snapshot.is_some() && self.epoch >= ticket.epoch && self.handled >= ticket.sent
    }

    /// The copy encoded, once, on a blocking thread: a large state takes milliseconds, which
    /// the runtime's workers (the publishers') must not wait for. Queries that find it being
    /// encoded wait for that one encoding without holding a thread.
    async fn encoded(self: Arc<Self>) -> Result<Vec<u8>, Error> {
        let copy = self.clone();
        let encode = || async move {
            tokio::task::spawn_blocking(move || {
                copy.snapshot
                    .as_ref()
                    .map(protocol::encode)
                    .unwrap_or_default()
            })
            .await
            .map_err(|e| Error::internal(format!("the snapshot was not encoded: {e}")))
        };
        self.encoded.get_or_try_init(encode).await.cloned()
    }
}

/// Where a query stands: what had changed, and what had been queued, when it arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ticket {
    epoch: u64,
    sent: u64,
}

/// The asking side, shared with the bus.
#[derive(Debug)]
pub struct SnapshotDesk {
    latest: watch::Receiver<Arc<Copy>>,
    /// The stepping thread's change count: one more after every step, applied command and
    /// released drag.
    epoch: AtomicU64,
    /// A query waits for a new copy.
    wanted: AtomicBool,
    /// The queued commands the waiting queries need applied first (the most of them).
    through: AtomicU64,
    /// The stepping thread is paused: it makes a copy only when woken.
    paused: AtomicBool,
    /// A wake is on its way to the paused loop: no second one is sent until it has looked.
    rung: AtomicBool,
}

/// The stepping thread's side. Dropped with the thread (a panic too), which tells every
/// waiting query that no copy will come.
#[derive(Debug)]
pub struct SnapshotWriter {
    tx: watch::Sender<Arc<Copy>>,
    epoch: u64,
}

impl SnapshotDesk {
    /// The desk and the stepping thread's side of it, with no copy yet.
    pub fn new() -> (SnapshotDesk, SnapshotWriter) {
        let (tx, latest) = watch::channel(Arc::new(Copy::default()));
        let desk = SnapshotDesk {
            latest,
            epoch: AtomicU64::new(0),
            wanted: AtomicBool::new(false),
            through: AtomicU64::new(0),
            paused: AtomicBool::new(false),
            rung: AtomicBool::new(false),
        };
        (desk, SnapshotWriter { tx, epoch: 0 })
    }

    /// Takes a query's ticket where it arrives. When the copy there is cannot answer it and
    /// the stepping thread is paused, `wake` is called to wake it (an empty request on its
    /// queue; the copy is still not made through the queue).
    pub fn ask(&self, admission: &Admission, wake: impl FnOnce()) -> Ticket {
        let ticket = Ticket {
            epoch: self.epoch.load(Ordering::SeqCst),
            sent: admission.sent(),
        };
        if !self.latest.borrow().answers(ticket) {
            self.want(ticket);
            if self.paused.load(Ordering::SeqCst) && !self.rung.swap(true, Ordering::SeqCst) {
                wake();
            }
        }
        ticket
    }

    fn want(&self, ticket: Ticket) {
        self.through.fetch_max(ticket.sent, Ordering::SeqCst);
        self.wanted.store(true, Ordering::SeqCst);
    }

    /// The encoded snapshot for `ticket`: from the copy there is if it answers, else from
    /// the next one that does.
    pub async fn answer(&self, ticket: Ticket) -> Result<Vec<u8>, Error> {
        let mut latest = self.latest.clone();
        loop {
            let copy = latest.borrow_and_update().clone();
            if copy.answers(ticket) {
                return copy.encoded().await;
            }
            self.want(ticket);
            if latest.changed().await.is_err() {
                return Err(Error::internal("the daemon stopped before answering"));
            }
        }
    }

    /// Whether a waiting query needs more queued commands applied than `handled`.
    pub fn waits_for_commands(&self, handled: u64) -> bool {
        handled < self.through.load(Ordering::SeqCst)
    }
}

impl SnapshotWriter {
    /// Counts a change of the run (a step, an applied command, a released drag).
    pub fn touch(&mut self, desk: &SnapshotDesk) {
        self.epoch += 1;
        desk.epoch.store(self.epoch, Ordering::SeqCst);
    }

    /// Says whether the loop is paused, and whether a query waits for a copy (then the
    /// caller makes one and hands it to [`SnapshotWriter::publish`]).
    pub fn wanted(&self, desk: &SnapshotDesk, paused: bool) -> bool {
        desk.paused.store(paused, Ordering::SeqCst);
        desk.rung.store(false, Ordering::SeqCst);
        desk.wanted.swap(false, Ordering::SeqCst)
    }

    /// Hands the waiting queries a copy, made with `handled` queued commands applied.
    pub fn publish(&mut self, handled: u64, snapshot: Snapshot) {
        let copy = Copy {
            epoch: self.epoch,
            handled,
            snapshot: Some(snapshot),
            encoded: OnceCell::new(),
        };
        self.tx.send_replace(Arc::new(copy));
    }

    #[cfg(test)]
    fn serve(
        &mut self,
        desk: &SnapshotDesk,
        paused: bool,
        handled: u64,
        make: impl FnOnce() -> Snapshot,
    ) {
        if self.wanted(desk, paused) {
            self.publish(handled, make());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::stepper::Lane;

    fn snapshot(tick: u64) -> Snapshot {
        Snapshot {
            tick,
            t: tick as f64,
            x: vec![[tick as f64, 0.0, 0.0]],
            v: vec![[0.0; 3]],
            params: Default::default(),
            forces: Vec::new(),
        }
    }

    fn tick_of(bytes: &[u8]) -> u64 {
        protocol::decode::<Snapshot>(bytes)
            .expect("a Snapshot")
            .tick
    }

    #[tokio::test]
    async fn a_query_is_answered_by_the_first_copy_made_after_its_commands_and_changes() {
        let (desk, mut writer) = SnapshotDesk::new();
        let admission = Admission::new(8, 8);
        // Two commands were queued before the query, one of them applied since.
        for _ in 0..2 {
            assert!(admission.admit(Lane::Commands));
            admission.count_sent(Lane::Commands);
        }
        admission.count_handled(Lane::Commands);
        writer.touch(&desk);
        let mut woken = false;
        let ticket = desk.ask(&admission, || woken = true);
        assert!(
            !woken,
            "the loop is running: it serves at its next boundary"
        );
        let waiting = desk.answer(ticket);
        tokio::pin!(waiting);
        // A copy without the second command does not answer.
        writer.serve(&desk, false, admission.handled(), || snapshot(1));
        assert!(futures_poll(&mut waiting).is_none());
        assert!(desk.waits_for_commands(admission.handled()));
        admission.count_handled(Lane::Commands);
        assert!(!desk.waits_for_commands(admission.handled()));
        writer.touch(&desk);
        writer.serve(&desk, false, admission.handled(), || snapshot(2));
        let bytes = waiting.await.expect("answered");
        assert_eq!(tick_of(&bytes), 2);
        // Nothing asked: no copy is made.
        writer.touch(&desk);
        writer.serve(&desk, false, admission.handled(), || panic!("not asked"));
    }

    #[tokio::test]
    async fn a_paused_loop_answers_from_its_copy_and_is_woken_only_when_it_is_behind() {
        let (desk, mut writer) = SnapshotDesk::new();
        let admission = Admission::new(8, 8);
        writer.touch(&desk);
        let mut woken = 0;
        let first = desk.ask(&admission, || woken += 1);
        writer.serve(&desk, true, 0, || snapshot(7));
        assert_eq!(tick_of(&desk.answer(first).await.expect("answered")), 7);
        // Nothing changed since: answered at once, without waking the loop.
        let again = desk.ask(&admission, || woken += 1);
        assert_eq!(woken, 0);
        assert_eq!(tick_of(&desk.answer(again).await.expect("answered")), 7);
        // A change while paused (a `step`): the copy is behind, and the loop is woken.
        writer.touch(&desk);
        let behind = desk.ask(&admission, || woken += 1);
        assert_eq!(woken, 1);
        // A second query before the loop has looked: one wake is on its way already.
        let also = desk.ask(&admission, || woken += 1);
        assert_eq!(woken, 1, "one wake a look");
        writer.serve(&desk, true, 0, || snapshot(8));
        assert_eq!(tick_of(&desk.answer(behind).await.expect("answered")), 8);
        assert_eq!(tick_of(&desk.answer(also).await.expect("answered")), 8);
        // Once it has looked, the next change and query wake it again.
        writer.touch(&desk);
        let later = desk.ask(&admission, || woken += 1);
        assert_eq!(woken, 2);
        writer.serve(&desk, true, 0, || snapshot(9));
        assert_eq!(tick_of(&desk.answer(later).await.expect("answered")), 9);
    }

    #[tokio::test]
    async fn a_query_waiting_when_the_stepping_thread_ends_is_told_so() {
        let (desk, writer) = SnapshotDesk::new();
        let admission = Admission::new(8, 8);
        let ticket = desk.ask(&admission, || {});
        drop(writer);
        let e = desk.answer(ticket).await.expect_err("no copy will come");
        assert!(e.message.contains("stopped"), "{e}");
    }

    /// Polls a future once.
    fn futures_poll<F: std::future::Future + Unpin>(f: &mut F) -> Option<F::Output> {
        let waker = std::task::Waker::noop();
        let mut cx = std::task::Context::from_waker(waker);
        match std::pin::Pin::new(f).poll(&mut cx) {
            std::task::Poll::Ready(out) => Some(out),
            std::task::Poll::Pending => None,
        }
    }
}
