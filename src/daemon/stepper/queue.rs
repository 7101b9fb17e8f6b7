//! The queue into the stepping thread: one first-in first-out channel, so that commands apply
//! in the order they arrived (puts and gets alike), with a place budget per lane, so that a
//! flood of force and parameter commands cannot keep run control out of it.
//!
//! Force, parameter and drag commands share the `commands` lane (`commands.queue_capacity`
//! places); run control (pause, resume, reset, step, run_until) has a lane of its own
//! (`commands.control_capacity`). The channel holds both budgets and a little more for what
//! the daemon sends itself (a client's release, shutdown), which waits for room rather than
//! being refused. What the two lanes have sent and what the stepping thread has applied are
//! counted, so that a snapshot can wait for the commands that arrived before it. While a control command waits, the stepping thread applies everything
//! ahead of it at the next boundary, past `commands.max_per_step`: a pause is reached at the
//! next boundary however deep a flood has filled the queue ahead of it.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

use super::Command;
use crate::protocol::QueueStats;

/// Places for the daemon's own requests beyond the two lanes' budgets.
const INTERNAL: usize = 64;

/// Which budget a command takes a place from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lane {
    /// Forces, drags and parameters.
    Commands,
    /// Run control.
    Control,
    /// The daemon's own requests (a client's release, shutdown): no budget, only the
    /// channel's room.
    Internal,
}

impl Lane {
    pub fn of(command: &Command) -> Lane {
        match command {
            Command::Force(_) | Command::Param(_) | Command::Drag { .. } => Lane::Commands,
            Command::Control(_) => Lane::Control,
            Command::Release { .. } | Command::Wake | Command::Shutdown | Command::Panic(_) => {
                Lane::Internal
            }
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Lane::Commands => "command",
            Lane::Control => "control",
            Lane::Internal => "internal",
        }
    }
}

/// The two lanes' budgets and what each has queued; shared by the bus side, which takes a
/// place before it sends, and the stepping thread, which gives it back as it receives.
#[derive(Debug)]
pub struct Admission {
    capacity: [usize; 2],
    queued: [AtomicUsize; 2],
    /// Refused for a full lane, per lane, since the start.
    refused: [AtomicU64; 2],
    /// Shed for a rate limit, since the start.
    shed: AtomicU64,
    /// Requests of the two lanes sent into the channel, and applied by the stepping thread.
    sent: AtomicU64,
    handled: AtomicU64,
}

impl Admission {
    pub fn new(commands: usize, control: usize) -> Admission {
        Admission {
            capacity: [commands, control],
            queued: Default::default(),
            refused: Default::default(),
            shed: AtomicU64::new(0),
            sent: AtomicU64::new(0),
            handled: AtomicU64::new(0),
        }
    }

    /// Counts a request of `lane` sent into the channel (after the send, not before).
    pub fn count_sent(&self, lane: Lane) {
        if lane != Lane::Internal {
            self.sent.fetch_add(1, Ordering::SeqCst);
        }
    }

    /// Counts a request of `lane` applied (or answered) by the stepping thread.
    pub fn count_handled(&self, lane: Lane) {
        if lane != Lane::Internal {
            self.handled.fetch_add(1, Ordering::SeqCst);
        }
    }

    /// Requests of the two lanes sent into the channel since the start.
    pub fn sent(&self) -> u64 {
        self.sent.load(Ordering::SeqCst)
    }

    /// Requests of the two lanes the stepping thread has applied since the start.
    pub fn handled(&self) -> u64 {
        self.handled.load(Ordering::SeqCst)
    }

    /// Counts a command shed for a rate limit.
    pub fn count_shed(&self) {
        self.shed.fetch_add(1, Ordering::Relaxed);
    }

    /// The channel's capacity: both budgets and the daemon's own places.
    pub fn channel_capacity(&self) -> usize {
        self.capacity[0] + self.capacity[1] + INTERNAL
    }

    fn slot(lane: Lane) -> Option<usize> {
        match lane {
            Lane::Commands => Some(0),
            Lane::Control => Some(1),
            Lane::Internal => None,
        }
    }

    /// Takes a place in `lane`; false (and counted) when the lane is full.
    pub fn admit(&self, lane: Lane) -> bool {
        let Some(i) = Self::slot(lane) else {
            return true;
        };
        let taken = self.queued[i].fetch_add(1, Ordering::AcqRel);
        if taken >= self.capacity[i] {
            self.queued[i].fetch_sub(1, Ordering::AcqRel);
            self.refused[i].fetch_add(1, Ordering::Relaxed);
            return false;
        }
        true
    }

    /// Gives a place back: the request was received, or its send failed.
    pub fn release(&self, lane: Lane) {
        if let Some(i) = Self::slot(lane) {
            // Never below zero: a request sent without a place (a test's) gives none back.
            let _ = self.queued[i]
                .fetch_update(Ordering::AcqRel, Ordering::Acquire, |q| q.checked_sub(1));
        }
    }

    /// Whether a control command waits in the queue.
    pub fn control_waiting(&self) -> bool {
        self.queued[1].load(Ordering::Acquire) > 0
    }

    /// What waits and what was refused, as `stats.queue` shows it.
    pub fn figures(&self) -> QueueStats {
        let (refused_commands, refused_control) = self.refused();
        QueueStats {
            commands: self.queued[0].load(Ordering::Relaxed) as u64,
            control: self.queued[1].load(Ordering::Relaxed) as u64,
            refused_commands,
            refused_control,
            shed: self.shed.load(Ordering::Relaxed),
        }
    }

    /// Commands refused for a full lane since the start: (commands, control).
    pub fn refused(&self) -> (u64, u64) {
        (
            self.refused[0].load(Ordering::Relaxed),
            self.refused[1].load(Ordering::Relaxed),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_command_lane_leaves_the_control_lane_its_places() {
        let a = Admission::new(3, 2);
        assert_eq!(a.channel_capacity(), 3 + 2 + INTERNAL);
        assert!((0..3).all(|_| a.admit(Lane::Commands)));
        assert!(!a.admit(Lane::Commands));
        assert!(!a.control_waiting());
        assert!(a.admit(Lane::Control) && a.admit(Lane::Control));
        assert!(!a.admit(Lane::Control));
        assert!(a.control_waiting());
        assert!(a.admit(Lane::Internal));
        assert_eq!(a.refused(), (1, 1));
        a.release(Lane::Commands);
        assert!(a.admit(Lane::Commands));
        a.release(Lane::Control);
        a.release(Lane::Control);
        assert!(!a.control_waiting());
    }
}
