//! Blow-up detection: a non-finite state, energy growth that no external work explains, or
//! hard constraints that have come apart.
//!
//! Explicit integrators past their step limit do not fail: they multiply the energy by a
//! fixed factor every step until the numbers overflow. The guard catches that long before:
//! after every step it compares the mechanical energy with its value at the last reference
//! point (the start, a reset, a command) plus the work the external forces have done since,
//! and calls it a blow-up when the excess passes `factor` times the scene's energy scale.
//!
//! Constraint forces are not external: on a constraint they do no work (Q_hat . q_dot = 0
//! when C_dot = 0), and the work they do off it is drift, what a constrained blow-up is made
//! of. Only a moving target's work (Q_hat . p_dot) is counted. A hard constraint whose
//! violation after the step passes [`DRIFT_LIMIT`] of its length is a blow-up too.
//!
//! Impulses (forces for one step) are gone by the time a step has run: a caller that allows
//! them calls [`Guard::before_step`] before every step, so that their work is counted too.

use super::force::Force;
use super::simulation::Simulation;
use super::Vec3;

/// Energies recorded for the diagnostics of a blow-up.
pub const HISTORY: usize = 16;

/// Why the guard stopped a run.
#[derive(Clone, Debug, PartialEq)]
pub enum Blowup {
    /// A position or velocity is NaN or infinite.
    NonFinite { tick: u64 },
    /// The energy rose past what the reference and the external work allow.
    EnergyGrowth {
        tick: u64,
        energy: f64,
        reference: f64,
        external_work: f64,
        /// The allowed excess: `factor` times the energy scale (or the external work, when
        /// that is larger).
        allowed: f64,
    },
    /// A hard constraint is violated after the step by more than the limit: |C| (m), and
    /// relative to the constraint's length.
    Drift {
        tick: u64,
        drift: f64,
        relative: f64,
        limit: f64,
    },
}

impl std::fmt::Display for Blowup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Blowup::NonFinite { tick } => write!(f, "non-finite state at tick {tick}"),
            Blowup::EnergyGrowth {
                tick,
                energy,
                reference,
                external_work,
                allowed,
            } => write!(
                f,
                "energy {energy:.6e} J at tick {tick} exceeds the reference {reference:.6e} J \
                 plus external work {external_work:.6e} J by more than {allowed:.6e} J"
            ),
            Blowup::Drift {
                tick,
                drift,
                relative,
                limit,
            } => write!(
                f,
                "constraint drift {drift:.6e} m at tick {tick} is {relative:.3e} of the \
                 constraint's length, past the limit {limit}"
            ),
        }
    }
}

/// The largest violation of a hard constraint after a step, as a fraction of its length
/// (a rod's length, a circle's radius, 1 m for a line, a plane or a target), that is not a
/// blow-up: a rod stretched by half its length has come apart. With the projection after
/// the step a held constraint is within 1e-9 of it; without, Witkin's feedback holds drift
/// to the integrator's error (2.4e-3 of the bead's radius under symplectic Euler at 60 Hz,
/// 0.28 of a rod chain's links under backward Euler).
pub const DRIFT_LIMIT: f64 = 1.0;

/// Watches one simulation's energy and constraints. All memory is allocated in
/// [`Guard::new`].
#[derive(Clone, Debug)]
pub struct Guard {
    /// Allowed energy excess, as a multiple of the energy scale; 0 turns the energy and
    /// drift checks off (non-finite states are still caught).
    pub factor: f64,
    /// The hard constraints' largest violation after a step, relative to their lengths,
    /// that is not a blow-up ([`DRIFT_LIMIT`] by default).
    pub drift_limit: f64,
    reference: f64,
    scale: f64,
    external_work: f64,
    /// The sizes of the external work's terms, summed: the scale of its own error.
    work_scale: f64,
    scratch: Vec<Vec3>,
    /// Positions at the last check, for the work done over each step.
    x_prev: Vec<Vec3>,
    /// The impulses of the coming step, per particle (see [`Guard::before_step`]).
    impulses: Vec<Vec3>,
    has_impulses: bool,
    history: [(u64, f64); HISTORY],
    recorded: usize,
}

/// Smallest energy scale (J), for scenes that start with no energy at all.
const FLOOR: f64 = 1e-9;

impl Guard {
    pub fn new(sim: &Simulation, factor: f64) -> Self {
        let mut guard = Guard {
            factor,
            drift_limit: DRIFT_LIMIT,
            reference: 0.0,
            scale: FLOOR,
            external_work: 0.0,
            work_scale: 0.0,
            scratch: vec![Vec3::zeros(); sim.system.len()],
            x_prev: sim.x().to_vec(),
            impulses: vec![Vec3::zeros(); sim.system.len()],
            has_impulses: false,
            history: [(0, 0.0); HISTORY],
            recorded: 0,
        };
        guard.rebase(sim);
        guard
    }

    /// Takes the current energy as the new reference: after a reset, a parameter change or
    /// a force command, which change the energy legitimately.
    pub fn rebase(&mut self, sim: &Simulation) {
        let system = &sim.system;
        self.reference = system.energy().total;
        // The scale: the sizes of the energy's parts now, and what gravity could trade
        // over the scene's extent (a chain released from rest has no energy yet).
        let p = &system.particles;
        let (lo, hi) = p.x.iter().fold(
            (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY)),
            |(lo, hi), x| (lo.inf(x), hi.sup(x)),
        );
        let extent = (hi - lo).norm().max(1.0);
        let g: f64 = system
            .forces
            .iter()
            .map(|f| match &f.force {
                Force::Gravity(g) => g.g.norm(),
                _ => 0.0,
            })
            .sum();
        let mass: f64 = p.mass.iter().sum();
        self.scale = system.energy_magnitude().max(mass * g * extent).max(FLOOR);
        self.external_work = 0.0;
        self.work_scale = 0.0;
        self.x_prev.copy_from_slice(sim.x());
        self.recorded = 0;
    }

    /// Notes the impulses queued for the coming step: the simulation drops them as the step
    /// ends, so [`Guard::check`] would not see their work. Call it before every step where
    /// impulses may be queued (it costs nothing when none are).
    pub fn before_step(&mut self, sim: &Simulation) {
        if self.has_impulses {
            self.impulses.fill(Vec3::zeros());
            self.has_impulses = false;
        }
        let pinned = &sim.system.particles.pinned;
        for c in sim.system.user.impulses() {
            for &i in &c.particles {
                let i = i as usize;
                if !pinned[i] {
                    self.impulses[i] += c.force;
                    self.has_impulses = true;
                }
            }
        }
    }

    /// Checks the state after a step of `dt` (taken by `sim.step()`, whose report carries
    /// the constraints' drift). On `Err` the caller should roll back.
    pub fn check(&mut self, sim: &Simulation, dt: f64) -> Result<(), Blowup> {
        let tick = sim.tick();
        let finite = sim
            .x()
            .iter()
            .chain(sim.v())
            .all(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite());
        if !finite || self.factor == 0.0 {
            if std::mem::take(&mut self.has_impulses) {
                self.impulses.fill(Vec3::zeros());
            }
            return if finite {
                Ok(())
            } else {
                Err(Blowup::NonFinite { tick })
            };
        }
        let drift = sim.last_report().drift;
        if drift.relative.is_nan() || drift.relative > self.drift_limit {
            if std::mem::take(&mut self.has_impulses) {
                self.impulses.fill(Vec3::zeros());
            }
            return Err(Blowup::Drift {
                tick,
                drift: drift.max,
                relative: drift.relative,
                limit: self.drift_limit,
            });
        }
        let energy = sim.system.energy().total;
        self.history[self.recorded % HISTORY] = (tick, energy);
        self.recorded += 1;
        // Work over the step: the external forces at its end, over its displacement (exact
        // for constant forces, whatever the step size).
        // An integrator's energy bookkeeping need not match it to better than O(h) (explicit
        // Euler gains kinetic energy in a first step that moves nothing), so the work's
        // allowance also counts |f . v| h.
        sim.system.external_forces(&mut self.scratch);
        if std::mem::take(&mut self.has_impulses) {
            // Constant over the step they act in, so f . dx is their work exactly.
            for (f, j) in self.scratch.iter_mut().zip(&mut self.impulses) {
                *f += *j;
                *j = Vec3::zeros();
            }
        }
        for ((f, (x1, x0)), v) in self
            .scratch
            .iter()
            .zip(sim.x().iter().zip(&self.x_prev))
            .zip(sim.v())
        {
            let work = f.dot(&(x1 - x0));
            self.external_work += work;
            self.work_scale += work.abs() + f.dot(v).abs() * dt;
        }
        self.x_prev.copy_from_slice(sim.x());
        let constraints = sim.system.constraints();
        if constraints.has_moving() {
            let work = constraints.target_work(dt);
            self.external_work += work;
            self.work_scale += work.abs();
        }
        let allowed = self.factor * self.scale.max(self.work_scale);
        let excess = energy - self.reference - self.external_work;
        if !energy.is_finite() || excess > allowed {
            return Err(Blowup::EnergyGrowth {
                tick,
                energy,
                reference: self.reference,
                external_work: self.external_work,
                allowed,
            });
        }
        Ok(())
    }

    /// The most recent (tick, energy) pairs, oldest first.
    pub fn history(&self) -> Vec<(u64, f64)> {
        let n = self.recorded.min(HISTORY);
        (0..n)
            .map(|k| self.history[(self.recorded - n + k) % HISTORY])
            .collect()
    }

    /// The external forces' work since the last reference point, as the guard counts it.
    pub fn external_work(&self) -> f64 {
        self.external_work
    }

    pub fn reference(&self) -> f64 {
        self.reference
    }

    pub fn scale(&self) -> f64 {
        self.scale
    }
}
