//! The experiment itself: the scene, the cases, and what one run at one step measures
//! (the second it simulates, the largest step that holds, the wall time).

use crate::bench::measure::GUARD_FACTOR;
use crate::sim::guard::Guard;
use crate::sim::params::Value;
use crate::sim::{Method, Scene, SceneError, Simulation};
use anyhow::Context;
use std::time::Instant;

/// The scene the experiment runs, as shipped.
const SCENE: &str = include_str!("../../../config/scenes/particle_on_line.toml");

/// Allowed |y| over the run, in multiples of f_max / k: loose on purpose, so that it
/// catches a particle torn off its line, not the overshoot of a stable but coarse step.
pub const DRIFT_BOUND: f64 = 10.0;
/// The largest step tried (s); a method that holds there is reported as "at least" it.
pub const H_CAP: f64 = 0.5;
/// Wall-time repeats per cost figure (the median is reported).
pub(super) const REPEATS: usize = 5;
/// The display rates at which every method is also run.
pub(super) const DISPLAY_STEPS: [(f64, &str); 2] = [(1.0 / 60.0, "1/60"), (1.0 / 30.0, "1/30")];

/// One point of the experiment: an allowed drift and a pull.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Case {
    /// Allowed drift off the line (m).
    pub eps: f64,
    /// The steady pull (N).
    pub f_max: f64,
}

impl Case {
    /// The stiffness that holds the drift to eps against the pull.
    pub fn k(self) -> f64 {
        self.f_max / self.eps
    }
}

/// Whether the penalty and the air keep their damping.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Damping {
    /// The scene's penalty damping and air drag.
    Scene,
    /// Both set to zero: a pure oscillation at w.
    Undamped,
}

/// One second of simulated time at one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Second {
    pub holds: bool,
    pub guard_fired: bool,
    pub step_failed: bool,
    /// Largest |y| over the run (m).
    pub max_drift: f64,
    /// |y| at the end (m).
    pub final_drift: f64,
    pub steps: u64,
    pub deriv_evals: u64,
    pub substeps: u64,
    pub cg_iters: u64,
}

/// What a bisection found for the largest step that holds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bound {
    At(f64),
    /// Not even the smallest step tried holds.
    Below(f64),
    /// The cap holds.
    AtLeast(f64),
}

impl Bound {
    /// The step to measure the cost at, if one holds.
    pub fn step(self) -> Option<f64> {
        match self {
            Bound::At(h) | Bound::AtLeast(h) => Some(h),
            Bound::Below(_) => None,
        }
    }

    pub(super) fn show(self, w: f64) -> String {
        match self {
            Bound::At(h) => format!("{h:.3e} ({:.3})", h * w),
            Bound::AtLeast(h) => format!(">= {h} ({:.0})", h * w),
            Bound::Below(h) => format!("< {h:.1e}"),
        }
    }
}

/// The scene, parsed once.
pub struct Experiment {
    scene: Scene,
    /// The particle's mass (kg).
    pub mass: f64,
}

impl Experiment {
    pub fn new() -> Result<Self, SceneError> {
        let scene = Scene::parse(SCENE, "particle_on_line.toml")?;
        let mass = scene.system().particles.mass[0];
        Ok(Experiment { scene, mass })
    }

    /// w = sqrt(k / m).
    pub fn rate(&self, k: f64) -> f64 {
        (k / self.mass).sqrt()
    }

    /// The scene with penalty stiffness k, pull f along y, and step h.
    pub fn simulation(
        &self,
        method: Method,
        h: f64,
        k: f64,
        f: f64,
        damping: Damping,
    ) -> anyhow::Result<Simulation> {
        let mut sim = self.scene.build_with(Some(method), Some(h));
        let mut values = vec![
            ("penalty.k".to_string(), Value::Float(k)),
            ("pull.force".to_string(), Value::Vec3([0.0, f, 0.0])),
        ];
        if damping == Damping::Undamped {
            values.push(("penalty.kd".to_string(), Value::Float(0.0)));
            values.push(("air.kd".to_string(), Value::Float(0.0)));
        }
        sim.set_params(&values)
            .context("setting particle_on_line's parameters")?;
        Ok(sim)
    }

    /// Runs one second at step h with the guard watching.
    pub fn second(
        &self,
        method: Method,
        h: f64,
        k: f64,
        f: f64,
        damping: Damping,
    ) -> anyhow::Result<Second> {
        let mut sim = self.simulation(method, h, k, f, damping)?;
        let mut guard = Guard::new(&sim, GUARD_FACTOR);
        let steps = (1.0 / h - 1e-9).ceil() as u64;
        let mut out = Second {
            holds: false,
            guard_fired: false,
            step_failed: false,
            max_drift: 0.0,
            final_drift: 0.0,
            steps: 0,
            deriv_evals: 0,
            substeps: 0,
            cg_iters: 0,
        };
        let bound = DRIFT_BOUND * f / k;
        for _ in 0..steps {
            match sim.step() {
                Ok(report) => {
                    out.steps += 1;
                    out.deriv_evals += u64::from(report.deriv_evals);
                    out.substeps += u64::from(report.substeps);
                    out.cg_iters += u64::from(report.cg_iters);
                }
                Err(_) => {
                    out.step_failed = true;
                    return Ok(out);
                }
            }
            if guard.check(&sim, h).is_err() {
                out.guard_fired = true;
                return Ok(out);
            }
            let y = sim.x()[0].y.abs();
            out.final_drift = y;
            out.max_drift = out.max_drift.max(y);
            if y.is_nan() || y > bound {
                return Ok(out);
            }
        }
        out.holds = true;
        Ok(out)
    }

    /// The largest step that holds for one second, to a relative width `rel`.
    pub fn largest_step(
        &self,
        method: Method,
        k: f64,
        f: f64,
        damping: Damping,
        rel: f64,
    ) -> anyhow::Result<Bound> {
        let holds = |h: f64| self.second(method, h, k, f, damping).map(|s| s.holds);
        let (mut lo, mut hi) = (1e-3 / self.rate(k), H_CAP);
        if holds(hi)? {
            return Ok(Bound::AtLeast(hi));
        }
        if !holds(lo)? {
            return Ok(Bound::Below(lo));
        }
        while hi / lo > 1.0 + rel {
            let mid = (lo * hi).sqrt();
            if holds(mid)? {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(Bound::At(lo))
    }

    /// Wall time of one simulated second at step h, without the guard: the median and the
    /// extremes of [`REPEATS`] runs after one warm-up, in seconds.
    pub fn wall_time(
        &self,
        method: Method,
        h: f64,
        k: f64,
        f: f64,
    ) -> anyhow::Result<(f64, f64, f64)> {
        let steps = (1.0 / h - 1e-9).ceil() as u64;
        let mut times = Vec::with_capacity(REPEATS);
        for repeat in 0..=REPEATS {
            let mut sim = self.simulation(method, h, k, f, Damping::Scene)?;
            let start = Instant::now();
            for _ in 0..steps {
                sim.step()
                    .context("a step that held under the guard failed")?;
            }
            let elapsed = start.elapsed().as_secs_f64();
            if repeat > 0 {
                times.push(elapsed);
            }
        }
        times.sort_by(f64::total_cmp);
        Ok((times[times.len() / 2], times[0], times[times.len() - 1]))
    }
}

/// Everything measured for one case and method.
pub(super) struct Row {
    /// None for adaptive methods, whose h is only the output interval.
    pub(super) bound: Option<Bound>,
    /// The step the cost was measured at.
    pub(super) cost_step: Option<f64>,
    pub(super) cost: Option<Second>,
    pub(super) wall: Option<(f64, f64, f64)>,
    pub(super) display: Vec<Second>,
}
