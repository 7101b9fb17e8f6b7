//! The run state: running, paused, a `step n` or a `run_until` in progress, as one value, and
//! the loop's moves between them.

use super::{Reply, Stepper};
use crate::daemon::stepper::sync::lock;
use crate::protocol::{self, ControlCmd, Error, EventKind};
use crate::sim::Simulation;

/// What the loop is doing between commands: exactly one of these at a time.
#[derive(Debug)]
pub(super) enum RunState {
    /// Stepping on the pacer's schedule.
    Running,
    /// Applying commands, taking no steps.
    Paused,
    /// `step n` from a pause: steps back to back until `remaining` is spent, then paused.
    Stepping { remaining: u64, run: Run },
    /// `run_until t`: running on the schedule until the simulated time reaches `t`, then
    /// paused.
    Until { t: f64, run: Run },
}

/// The command that started a `step n` or `run_until`, and where its answer goes.
#[derive(Debug)]
pub(super) struct Run {
    pub(super) reply: Option<Reply>,
    pub(super) key: String,
    pub(super) cmd: ControlCmd,
}

impl RunState {
    /// Whether the stats say paused: no steps on the schedule (`step n` runs from a pause).
    pub(super) fn is_paused(&self) -> bool {
        matches!(self, RunState::Paused | RunState::Stepping { .. })
    }

    /// Whether the step just taken is the last of a `step n` or reached a `run_until`'s
    /// time: the loop pauses at this boundary.
    pub(super) fn stops_after(&self, sim: &Simulation) -> bool {
        match self {
            RunState::Stepping { remaining, .. } => *remaining <= 1,
            RunState::Until { t, .. } => until_reached(sim, *t),
            RunState::Running | RunState::Paused => false,
        }
    }

    /// The `step n` or `run_until` this state is in the middle of, if any.
    pub(super) fn into_run(self) -> Option<Run> {
        match self {
            RunState::Stepping { run, .. } | RunState::Until { run, .. } => Some(run),
            RunState::Running | RunState::Paused => None,
        }
    }

    /// Ends a `step n` or `run_until` without changing whether the loop runs: `step n`
    /// returns to the pause it started from, `run_until` goes on running.
    pub(super) fn interrupt(&mut self) -> Option<Run> {
        let next = match self {
            RunState::Stepping { .. } => RunState::Paused,
            RunState::Until { .. } => RunState::Running,
            RunState::Running | RunState::Paused => return None,
        };
        std::mem::replace(self, next).into_run()
    }
}

impl Stepper {
    /// Finishes `step n` and `run_until` when their time comes.
    pub(super) fn after_step(&mut self) {
        let done = match &mut self.state {
            RunState::Stepping { remaining, .. } => {
                *remaining -= 1;
                *remaining == 0
            }
            RunState::Until { t, .. } => until_reached(&self.sim, *t),
            RunState::Running | RunState::Paused => false,
        };
        if !done {
            return;
        }
        match std::mem::replace(&mut self.state, RunState::Paused) {
            RunState::Stepping { run, .. } => {
                // Paused here: the stats show this state's energy from now on.
                self.board_at_rest();
                // Whoever sent the step as a put learns here that the steps are done.
                let done = self
                    .event(EventKind::Paused, &run.key, &run.cmd)
                    .with_reason("step finished");
                self.emit(done);
                let event = self.event(EventKind::Applied, &run.key, &run.cmd);
                self.hold_reply(run.reply, Ok(protocol::encode(&event)));
            }
            RunState::Until { run, .. } => self.finish_until(run),
            RunState::Running | RunState::Paused => {}
        }
    }

    /// Pauses at the end of a `run_until` and answers it.
    pub(super) fn finish_until(&mut self, run: Run) {
        self.enter(RunState::Paused);
        let event = self
            .event(EventKind::Paused, &run.key, &run.cmd)
            .with_reason("run_until reached its time");
        self.emit(event.clone());
        self.hold_reply(run.reply, Ok(protocol::encode(&event)));
    }

    /// Pauses, and answers a `step` or `run_until` in progress with `message`, code
    /// `blowup`: the simulation's verdict on a step that blew up or failed.
    pub(super) fn stop_runs(&mut self, message: String) {
        let previous = std::mem::replace(&mut self.state, RunState::Paused);
        self.enter(RunState::Paused);
        if let Some(run) = previous.into_run() {
            self.hold_reply(run.reply, Err(Error::blowup(message)));
        }
    }

    /// Moves to a new run state from outside a `step n`: the stats show it, and the rate
    /// measurement and the schedule start again.
    pub(super) fn enter(&mut self, state: RunState) {
        self.state = state;
        let mut board = lock(&self.shared.board);
        board.paused = self.state.is_paused();
        board.rtf.clear();
        drop(board);
        if matches!(self.state, RunState::Paused) {
            self.board_at_rest();
        }
        self.pacer.restart();
    }
}

/// Whether the simulation is at the first tick at or past a `run_until`'s time `t`, allowing
/// for the rounding of t += dt.
pub(super) fn until_reached(sim: &Simulation, t: f64) -> bool {
    sim.time() >= t - 1e-9 * sim.dt()
}
