//! The hand-off to the publishers: the newest tick and time, the states on their way to the
//! state publisher (`handover`), the snapshot desk, and the board of figures the stats
//! publisher reads.

use std::collections::HashSet;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use super::handover::Handover;
use super::Stepper;
use crate::daemon::clock::{QuantileWindow, RtfMeter};
use crate::daemon::intake::drags::Drags;
use crate::daemon::stepper::sync::lock;
use crate::protocol::{CgStats, ConstraintStats, Energy, NewtonStats, Stats};
use crate::sim::{Method, Simulation};

/// The tick and time of the newest good state, for what goes out between states (events).
/// Updated after every step; its lock is held for two stores or two loads, never longer.
#[derive(Debug, Default, Clone, Copy)]
pub struct Latest {
    pub tick: u64,
    pub t: f64,
}

/// What the stats publisher reads: timing windows and the latest figures.
#[derive(Debug)]
pub struct Board {
    pub step_us: QuantileWindow,
    pub late_us: QuantileWindow,
    pub rtf: RtfMeter,
    pub missed: u64,
    pub reanchored: u64,
    pub tick: u64,
    pub t: f64,
    pub paused: bool,
    pub integrator: Method,
    pub dt: f64,
    pub rtf_target: f64,
    pub deriv_evals: u64,
    pub cg: Option<CgStats>,
    pub newton: Option<NewtonStats>,
    pub constraints: Option<ConstraintStats>,
    /// Implicit steps that ended unconverged since the start.
    pub unconverged: u64,
    pub energy: Energy,
    pub particles: u32,
}

impl Board {
    /// The `Stats` message of this moment.
    pub fn stats(&mut self) -> Stats {
        Stats {
            tick: self.tick,
            t: self.t,
            paused: self.paused,
            integrator: self.integrator.name().to_string(),
            dt: self.dt,
            rtf_target: self.rtf_target,
            rtf: if self.paused {
                0.0
            } else {
                self.rtf.rtf().unwrap_or(0.0)
            },
            step_us: self.step_us.summary(),
            late_us: self.late_us.summary(),
            missed: self.missed,
            reanchored: self.reanchored,
            deriv_evals: self.deriv_evals,
            cg: self.cg,
            newton: self.newton,
            constraints: self.constraints,
            energy: self.energy,
            particles: self.particles,
            queue: None,
            states: None,
        }
    }
}

/// State shared between the stepping thread and the publishers.
#[derive(Debug)]
pub struct Shared {
    /// The tick and time of the newest good state.
    pub frame: Mutex<Latest>,
    /// The newest good states, on their way to the state publisher.
    pub states: Handover,
    pub board: Mutex<Board>,
    /// Set by the stats publisher; the stepping thread then computes the energy once.
    pub energy_wanted: AtomicBool,
    /// Drag puts waiting in the queue, newest target per id.
    pub drags: Drags,
    /// The encoded `Info` of this moment (see `Stepper::refresh_info`).
    pub info: Mutex<Vec<u8>>,
    /// The clients whose liveliness token (`P/clients/<client>`) is alive, as the bus's
    /// liveliness subscriber sees them.
    pub clients: Mutex<HashSet<String>>,
    /// States the state publisher sent (in one encoding or both).
    pub states_published: AtomicU64,
    /// States that were due and never went out: the publisher fell more than a period
    /// behind its schedule (encoding, a slow link) and started it again from now.
    pub states_skipped: AtomicU64,
    /// Where `P/snapshot` is answered from.
    pub snapshots: super::SnapshotDesk,
}

impl Stepper {
    /// Puts the simulation back to the last good state, which is only ever finite.
    pub(super) fn roll_back(&mut self) {
        let good = self.outbox.good();
        self.sim.restore(good.tick, good.t, &good.x, &good.v);
    }

    /// Keeps the state as the last good one and hands it to the state publisher if a publish
    /// is due by `at`, when the step that made it was scheduled (the pacer's deadline, or
    /// now where nothing paces it); false (and nothing kept) if it is not finite, so no NaN
    /// is ever published. No lock is held while anything is encoded, and nothing is
    /// allocated.
    pub(super) fn publish_frame(&mut self, at: Instant) -> bool {
        let (tick, t) = (self.sim.tick(), self.sim.time());
        if !self.outbox.keep(tick, t, self.sim.x(), self.sim.v()) {
            return false;
        }
        *lock(&self.shared.frame) = Latest { tick, t };
        if let Some(r) = &mut self.recorder {
            r.state_of(&self.sim);
        }
        self.outbox.offer(&self.shared.states, at);
        true
    }

    /// While paused: hands over the last good state if the publisher has not had it, asked
    /// or not, so that the state a `step` ended on goes out without waiting for another step.
    pub(super) fn offer_paused(&mut self) {
        self.outbox.offer_unasked(&self.shared.states);
    }

    /// Computes the energy if the stats publisher asked for it.
    pub(super) fn serve_energy(&mut self) {
        if self.shared.energy_wanted.swap(false, Ordering::Relaxed) {
            let e = energy(&self.sim);
            lock(&self.shared.board).energy = e;
        }
    }

    /// The loop stops stepping (a pause, the end of a `step n`, a blow-up): the stats show
    /// the state it stays at, its tick, time and energy, from now on, not the energy of
    /// whatever moment the stats publisher last asked for it.
    pub(super) fn board_at_rest(&mut self) {
        let e = energy(&self.sim);
        let mut board = lock(&self.shared.board);
        board.tick = self.sim.tick();
        board.t = self.sim.time();
        board.energy = e;
    }

    /// Refreshes what the stats show of the configuration.
    pub(super) fn refresh_board(&mut self) {
        let mut board = lock(&self.shared.board);
        board.integrator = self.sim.method();
        board.dt = self.sim.dt();
        board.rtf_target = self.rtf_target;
        board.tick = self.sim.tick();
        board.t = self.sim.time();
        board.energy = energy(&self.sim);
        drop(board);
        self.info_stale = true;
    }
}

pub(super) fn energy(sim: &Simulation) -> Energy {
    let e = sim.energy();
    Energy {
        kinetic: e.kinetic,
        potential: e.potential,
        total: e.total,
    }
}
