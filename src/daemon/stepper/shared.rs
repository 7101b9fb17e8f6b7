//! The hand-off to the publishers: the latest-value slot the stepping thread fills after every
//! step, and the board of figures the stats publisher reads.

use std::collections::HashSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use serde::Serialize;

use super::Stepper;
use crate::daemon::clock::{QuantileWindow, RtfMeter};
use crate::daemon::drags::Drags;
use crate::daemon::protocol::{Cg, Energy, Newton, Stats, Vec3};
use crate::daemon::sync::lock;
use crate::sim::{Method, Simulation};

/// The newest state, copied in after every step.
#[derive(Debug, Default)]
pub struct Frame {
    /// Bumped on every change, so a publisher can skip a state it already sent.
    pub version: u64,
    pub tick: u64,
    pub t: f64,
    pub x: Vec<Vec3>,
    pub v: Vec<Vec3>,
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
    pub fn view(&self, velocities: bool) -> StateView<'_> {
        StateView {
            tick: self.tick,
            t: self.t,
            x: &self.x,
            v: velocities.then_some(&self.v[..]),
        }
    }
}

/// What the stats publisher reads: timing windows and the latest figures.
#[derive(Debug)]
pub struct Board {
    pub step_us: QuantileWindow,
    pub late_us: QuantileWindow,
    pub rtf: RtfMeter,
    pub missed: u64,
    pub tick: u64,
    pub t: f64,
    pub paused: bool,
    pub integrator: Method,
    pub dt: f64,
    pub rtf_target: f64,
    pub deriv_evals: u64,
    pub cg: Option<Cg>,
    pub newton: Option<Newton>,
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
            deriv_evals: self.deriv_evals,
            cg: self.cg,
            newton: self.newton,
            energy: self.energy,
            particles: self.particles,
        }
    }
}

/// State shared between the stepping thread and the publishers.
#[derive(Debug)]
pub struct Shared {
    pub frame: Mutex<Frame>,
    pub board: Mutex<Board>,
    /// Set by the stats publisher; the stepping thread then computes the energy once.
    pub energy_wanted: AtomicBool,
    /// Signalled after every new frame, so the state publisher sends it without polling.
    pub frame_ready: tokio::sync::Notify,
    /// Drag puts waiting in the queue, newest target per id.
    pub drags: Drags,
    /// The encoded `Info` of this moment (see `Stepper::refresh_info`).
    pub info: Mutex<Vec<u8>>,
    /// The clients whose liveliness token (`P/clients/<client>`) is alive, as the bus's
    /// liveliness subscriber sees them.
    pub clients: Mutex<HashSet<String>>,
}

impl Stepper {
    /// Puts the simulation back to the state in the latest-value slot, which only ever
    /// holds finite states.
    pub(super) fn roll_back(&mut self) {
        let frame = lock(&self.shared.frame);
        self.sim.restore(frame.tick, frame.t, &frame.x, &frame.v);
    }

    /// Copies the state into the latest-value slot; false (and nothing copied) if it is
    /// not finite, so no NaN is ever published.
    pub(super) fn publish_frame(&mut self) -> bool {
        let (x, v) = (self.sim.x(), self.sim.v());
        let finite = x
            .iter()
            .chain(v)
            .all(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite());
        if !finite {
            return false;
        }
        let mut frame = lock(&self.shared.frame);
        for (dst, src) in frame.x.iter_mut().zip(x) {
            *dst = [src.x, src.y, src.z];
        }
        for (dst, src) in frame.v.iter_mut().zip(v) {
            *dst = [src.x, src.y, src.z];
        }
        frame.tick = self.sim.tick();
        frame.t = self.sim.time();
        frame.version += 1;
        drop(frame);
        if let Some(r) = &mut self.recorder {
            r.state_of(&self.sim);
        }
        self.shared.frame_ready.notify_one();
        true
    }

    /// Computes the energy if the stats publisher asked for it.
    pub(super) fn serve_energy(&mut self) {
        if self.shared.energy_wanted.swap(false, Ordering::Relaxed) {
            let e = energy(&self.sim);
            lock(&self.shared.board).energy = e;
        }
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
        self.refresh_info();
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
