//! The hand-over of states from the stepping thread to the state publisher, with no lock the
//! stepping thread could wait on while a state is encoded: a triple buffer.
//!
//! Three preallocated [`Frame`] slots. At any moment the stepping thread owns one (its
//! [`Outbox`] writes it), the publisher owns one (its [`Inbox`] encodes from it), and the third
//! is in the middle. Handing over swaps the writer's slot with the middle one in one atomic
//! exchange; taking swaps the reader's slot with the middle one when the middle holds a frame
//! the reader has not seen. A slot is only ever locked by the side that owns it, so its mutex
//! is never contended: it is there to keep the code free of `unsafe`, not to make anyone wait.
//!
//! The stepping thread copies a state into a slot only when a publish is due: the publisher
//! says when its next state is due ([`Inbox::next`]; nobody listening means nothing is due)
//! and the first step scheduled at or after that hands its state over as it ends, so what
//! goes out is at most one step old and the publisher's timer plays no part. A step is
//! placed by the instant the pacer scheduled it for, not by when it happened to end, so
//! which step answers a round does not depend on a few microseconds of jitter: on a fixed
//! schedule of steps and states, every round is answered by the same step of its period. A
//! pausing loop also hands over, once, a state the publisher has not had. Every step the
//! stepping thread keeps the last finite state in its own [`Outbox::good`] copy, which is
//! what a roll-back restores and what is handed over, so no NaN is ever published.
//!
//! Only the reader sets or clears what it asks for: as it takes the state that answers a
//! round it asks for the next one, so no request is ever lost to a race and a publisher still
//! encoding the last state does not make the next one miss its step. The writer answers each
//! round once, with the first step scheduled at or after its due time; a state that answers
//! a round the reader no longer asks for is recognised by its tag and dropped.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::Instant;

use serde::Serialize;

use crate::daemon::stepper::sync::lock;
use crate::protocol::Vec3;

/// One state: what a slot holds and what the stepping thread keeps as its last good state.
#[derive(Debug, Default, Clone)]
pub struct Frame {
    /// Bumped on every new good state, so a state is never sent twice.
    pub version: u64,
    pub tick: u64,
    pub t: f64,
    pub x: Vec<Vec3>,
    pub v: Vec<Vec3>,
    /// In a slot: the due time (see [`Handover`]) this frame was handed over for, or
    /// [`UNASKED`].
    answers: u64,
}

/// A `State` message borrowed from a [`Frame`], encoded without copying the arrays.
#[derive(Serialize)]
pub struct StateView<'a> {
    pub tick: u64,
    pub t: f64,
    pub x: &'a [Vec3],
    #[serde(skip_serializing_if = "Option::is_none")]
    pub v: Option<&'a [Vec3]>,
}

impl Frame {
    /// A frame for `n` particles, all at the origin, at rest.
    pub fn new(n: usize) -> Self {
        Frame {
            x: vec![[0.0; 3]; n],
            v: vec![[0.0; 3]; n],
            ..Frame::default()
        }
    }

    pub fn view(&self, velocities: bool) -> StateView<'_> {
        StateView {
            tick: self.tick,
            t: self.t,
            x: &self.x,
            v: velocities.then_some(&self.v[..]),
        }
    }

    /// Copies `other` in, without allocating while the particle count stays the same.
    fn copy_from(&mut self, other: &Frame) {
        self.version = other.version;
        self.tick = other.tick;
        self.t = other.t;
        copy_into(&mut self.x, &other.x);
        copy_into(&mut self.v, &other.v);
    }
}

fn copy_into(dst: &mut Vec<Vec3>, src: &[Vec3]) {
    if dst.len() != src.len() {
        dst.resize(src.len(), [0.0; 3]);
    }
    dst.copy_from_slice(src);
}

/// [`Handover::due`] when no state is due.
const NEVER: u64 = u64::MAX;
/// [`Frame::answers`] of a frame handed over unasked.
const UNASKED: u64 = u64::MAX - 1;

/// Set in [`Handover::middle`] while the middle slot holds a frame the reader has not taken.
const FRESH: usize = 4;
/// The slot index in [`Handover::middle`].
const INDEX: usize = 3;

/// The three slots and the exchange between the two sides.
#[derive(Debug)]
pub struct Handover {
    slots: [Mutex<Frame>; 3],
    /// The index of the middle slot, with [`FRESH`] set when it holds an untaken frame.
    middle: AtomicUsize,
    /// When the reader wants the next good state, in nanoseconds after `epoch` ([`NEVER`]
    /// while it wants none). Set and cleared by the reader only.
    due: AtomicU64,
    epoch: Instant,
    /// Signalled after every hand-over, so the reader waits without polling.
    ready: tokio::sync::Notify,
}

impl Handover {
    /// Slots for `n` particles. The writer starts with slot 0, the reader with slot 2.
    pub fn new(n: usize) -> Self {
        Handover {
            slots: [Frame::new(n), Frame::new(n), Frame::new(n)].map(Mutex::new),
            middle: AtomicUsize::new(1),
            due: AtomicU64::new(NEVER),
            epoch: Instant::now(),
            ready: tokio::sync::Notify::new(),
        }
    }

    /// `at` in nanoseconds after the epoch (0 before it, never [`NEVER`] or [`UNASKED`]).
    fn nanos(&self, at: Instant) -> u64 {
        let nanos = at.saturating_duration_since(self.epoch).as_nanos();
        nanos.min(u128::from(UNASKED - 1)) as u64
    }

    /// The due time asked for, if a step scheduled at `at` answers it.
    fn due_by(&self, at: Instant) -> Option<u64> {
        let due = self.due.load(Ordering::Acquire);
        (due != NEVER && self.nanos(at) >= due).then_some(due)
    }
}

/// The stepping thread's side: its last good state and the slot it writes next.
#[derive(Debug)]
pub struct Outbox {
    good: Frame,
    back: usize,
    /// The version of the last frame handed over.
    handed: u64,
    /// The due time the last asked-for frame answered: a round is answered once, by the
    /// first step scheduled at or after its due time.
    answered: u64,
}

impl Outbox {
    pub fn new(n: usize) -> Self {
        Outbox {
            good: Frame::new(n),
            back: 0,
            handed: 0,
            answered: NEVER,
        }
    }

    /// The last finite state kept.
    pub fn good(&self) -> &Frame {
        &self.good
    }

    /// Keeps `x`, `v` at `tick`, `t` as the last good state if every component is finite;
    /// false (and nothing kept) otherwise. One copy, no lock, no allocation.
    pub fn keep(
        &mut self,
        tick: u64,
        t: f64,
        x: &[crate::sim::Vec3],
        v: &[crate::sim::Vec3],
    ) -> bool {
        let (x, v): (&[Vec3], &[Vec3]) = (bytemuck::cast_slice(x), bytemuck::cast_slice(v));
        let finite = |a: &[Vec3]| {
            bytemuck::cast_slice::<Vec3, f64>(a)
                .iter()
                .all(|c| c.is_finite())
        };
        if !(finite(x) && finite(v)) {
            return false;
        }
        copy_into(&mut self.good.x, x);
        copy_into(&mut self.good.v, v);
        self.good.tick = tick;
        self.good.t = t;
        self.good.version += 1;
        true
    }

    /// Hands the last good state, of a step scheduled at `at`, over if the reader asked for
    /// a state due at or before `at` and no earlier step answered that round: copies it
    /// into the writer's slot and swaps that slot into the middle. True if it did.
    pub fn offer(&mut self, to: &Handover, at: Instant) -> bool {
        match to.due_by(at) {
            Some(due) if due != self.answered && self.hand(to, due) => {
                self.answered = due;
                true
            }
            _ => false,
        }
    }

    /// Hands the last good state over unasked (a pausing loop's), if the reader has not had
    /// it. True if it did.
    pub fn offer_unasked(&mut self, to: &Handover) -> bool {
        self.hand(to, UNASKED)
    }

    fn hand(&mut self, to: &Handover, answers: u64) -> bool {
        if self.good.version == self.handed {
            return false;
        }
        {
            let mut slot = lock(&to.slots[self.back]);
            slot.copy_from(&self.good);
            slot.answers = answers;
        }
        let previous = to.middle.swap(self.back | FRESH, Ordering::AcqRel);
        self.back = previous & INDEX;
        self.handed = self.good.version;
        to.ready.notify_one();
        true
    }
}

/// The state publisher's side: the slot it reads. There is one reader.
#[derive(Debug)]
pub struct Inbox {
    front: usize,
    /// The slot holds a frame taken but kept back by [`Inbox::next`], not yet returned.
    held: bool,
}

impl Default for Inbox {
    fn default() -> Self {
        Inbox {
            front: 2,
            held: false,
        }
    }
}

impl Inbox {
    /// Asks for nothing (nobody listens): the stepping thread copies no state.
    pub fn withdraw(&mut self, from: &Handover) {
        from.due.store(NEVER, Ordering::Release);
    }

    /// The frame handed over since the last take, if there is one. The guard locks the
    /// reader's own slot, which the writer never touches.
    pub fn take<'h>(&mut self, from: &'h Handover) -> Option<MutexGuard<'h, Frame>> {
        if from.middle.load(Ordering::Acquire) & FRESH == 0 {
            return None;
        }
        // Only the writer changes the middle besides us, and it never clears FRESH.
        let previous = from.middle.swap(self.front, Ordering::AcqRel);
        self.front = previous & INDEX;
        Some(lock(&from.slots[self.front]))
    }

    /// Asks the stepping thread for the first good state of a step scheduled at or after
    /// `due`, and waits until it is handed over. While the simulation does not move (a
    /// paused loop), this waits until it does. As soon as it has the state, it asks for the
    /// round due at `then` (if any), so that the step that answers that round hands its
    /// state over even if it ends while this one is still being encoded and sent.
    ///
    /// A state handed over unasked (the loop paused on it) is kept back: it goes out at
    /// `due` if no step that answers this round ends first, so states never go out faster
    /// than asked for, even when a client steps a paused daemon one step at a time. A state
    /// that answers a round the reader no longer asks for (it withdrew, or started its
    /// schedule again after falling behind) is dropped: it may be many steps old.
    pub async fn next<'h>(
        &mut self,
        from: &'h Handover,
        due: tokio::time::Instant,
        then: Option<tokio::time::Instant>,
    ) -> MutexGuard<'h, Frame> {
        let then = then.map_or(NEVER, |then| from.nanos(then.into_std()));
        let asked = from.nanos(due.into_std());
        from.due.store(asked, Ordering::Release);
        loop {
            if let Some(frame) = self.take(from) {
                if frame.answers == asked {
                    from.due.store(then, Ordering::Release);
                    self.held = false;
                    return frame;
                }
                self.held = frame.answers == UNASKED;
                continue;
            }
            // A hand-over between the take and here leaves a permit: no wake-up is lost.
            if !self.held {
                from.ready.notified().await;
                continue;
            }
            tokio::select! {
                // A state that answers this round wins over the held one when both are ready.
                biased;
                _ = from.ready.notified() => {}
                _ = tokio::time::sleep_until(due) => {
                    from.due.store(then, Ordering::Release);
                    self.held = false;
                    return lock(&from.slots[self.front]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
