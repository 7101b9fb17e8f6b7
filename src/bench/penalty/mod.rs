//! The penalty experiment on particle-on-line: the stiffness a drift bound needs, the step
//! that stiffness allows each integrator, and what one simulated second then costs.
//!
//! A particle of mass m rests on the x axis, held there by the scene's penalty force
//! [0, -k y] (config/scenes/particle_on_line.toml, with its penalty damping kd and air drag),
//! and is pulled off it by a steady force f_max along y. It settles at y = f_max / k, so to
//! drift at most eps it needs k = f_max / eps; the constraint direction then oscillates at
//! w = sqrt(k / m) and explicit integrators need h below a constant over w.
//!
//! A step h **holds** when a run of one second (ceil(1/h) steps) never trips the blow-up guard
//! (energy factor [`GUARD_FACTOR`]), has no failed step, and keeps |y| within
//! [`DRIFT_BOUND`] f_max / k throughout. The exact motion from rest peaks below 2 f_max / k;
//! the bound is loose so that it tells a stable step from an unstable one, not an accurate
//! one from a coarse one (the display-rate table shows the drift actually held).
//! The largest h that holds comes from a bisection on log h between 1e-3 / w and [`H_CAP`].

use crate::sim::guard::Guard;
use crate::sim::params::Value;
use crate::sim::{Method, Scene, SceneError, Simulation};
use anyhow::Context;
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the driver asks for.
pub struct Options {
    /// Fewer cases and a coarser bisection, for a run of a few seconds.
    pub quick: bool,
}

/// The files written and the section for the index.
pub struct Summary {
    pub files: Vec<PathBuf>,
    pub markdown: String,
}

/// The scene the experiment runs, as shipped.
const SCENE: &str = include_str!("../../../config/scenes/particle_on_line.toml");

/// Allowed |y| over the run, in multiples of f_max / k: loose on purpose, so that it
/// catches a particle torn off its line, not the overshoot of a stable but coarse step.
pub const DRIFT_BOUND: f64 = 10.0;
pub use super::measure::GUARD_FACTOR;
/// The largest step tried (s); a method that holds there is reported as "at least" it.
pub const H_CAP: f64 = 0.5;
/// Wall-time repeats per cost figure (the median is reported).
const REPEATS: usize = 5;
/// The display rates at which every method is also run.
const DISPLAY_STEPS: [(f64, &str); 2] = [(1.0 / 60.0, "1/60"), (1.0 / 30.0, "1/30")];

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

    fn show(self, w: f64) -> String {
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

/// The cases run: every pair of drift and pull.
pub fn cases(opts: &Options) -> Vec<Case> {
    let (eps, pulls): (&[f64], &[f64]) = if opts.quick {
        (&[1e-2, 1e-3], &[1.0, 10.0])
    } else {
        (&[1e-2, 1e-3, 1e-4], &[1.0, 10.0, 100.0])
    };
    eps.iter()
        .flat_map(|&eps| pulls.iter().map(move |&f_max| Case { eps, f_max }))
        .collect()
}

/// Progress increments [`write`] makes: one per case and method.
pub fn runs(opts: &Options) -> u64 {
    (cases(opts).len() * Method::ALL.len()) as u64
}

/// Everything measured for one case and method.
struct Row {
    /// None for adaptive methods, whose h is only the output interval.
    bound: Option<Bound>,
    /// The step the cost was measured at.
    cost_step: Option<f64>,
    cost: Option<Second>,
    wall: Option<(f64, f64, f64)>,
    display: Vec<Second>,
}

/// Writes `penalty.md` and `penalty.svg` into `out` and returns the index section.
pub fn write(out: &Path, opts: &Options, progress: &ProgressBar) -> anyhow::Result<Summary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let exp = Experiment::new()?;
    let rel = if opts.quick { 1e-2 } else { 1e-3 };
    let cases = cases(opts);
    let mut table = Vec::new();
    for &case in &cases {
        let (k, f) = (case.k(), case.f_max);
        let mut rows = Vec::new();
        for method in Method::ALL {
            progress.set_message(format!("penalty k = {k:.0e} {method}"));
            let bound = if method.is_adaptive() {
                None
            } else {
                Some(exp.largest_step(method, k, f, Damping::Scene, rel)?)
            };
            let cost_step = match bound {
                Some(b) => b.step(),
                None => Some(DISPLAY_STEPS[0].0),
            };
            let (cost, wall) = match cost_step {
                Some(h) => (
                    Some(exp.second(method, h, k, f, Damping::Scene)?),
                    Some(exp.wall_time(method, h, k, f)?),
                ),
                None => (None, None),
            };
            let display = DISPLAY_STEPS
                .iter()
                .map(|&(h, _)| exp.second(method, h, k, f, Damping::Scene))
                .collect::<anyhow::Result<Vec<_>>>()?;
            rows.push(Row {
                bound,
                cost_step,
                cost,
                wall,
                display,
            });
            progress.inc(1);
        }
        table.push((case, rows));
    }
    let md_path = out.join("penalty.md");
    let svg_path = out.join("penalty.svg");
    std::fs::write(&md_path, report::report(&exp, &table))
        .with_context(|| format!("writing {}", md_path.display()))?;
    plot::draw(&svg_path, &exp, &table)
        .with_context(|| format!("drawing {}", svg_path.display()))?;
    Ok(Summary {
        files: vec![md_path, svg_path],
        markdown: report::index_section(&exp, &table),
    })
}

mod plot;
mod report;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn explicit_euler_on_an_undamped_penalty_mode_has_no_step_limit_over_w() {
        // Euler multiplies the mode's energy by 1 + h^2 w^2 every step: unstable at every h.
        // Over one second that is a factor of about exp(h w^2), so what still holds is a step
        // far below any c / w, shrinking like 1 / w^2 as k grows.
        let exp = Experiment::new().unwrap();
        let hw = |k: f64| match exp
            .largest_step(Method::Euler, k, 10.0, Damping::Undamped, 1e-2)
            .unwrap()
        {
            Bound::At(h) => h * exp.rate(k),
            Bound::Below(_) => 0.0,
            other => panic!("k {k}: {other:?}"),
        };
        let (at_1e4, at_1e6) = (hw(1e4), hw(1e6));
        assert!(at_1e4 < 0.2, "h w = {at_1e4} at k = 1e4");
        assert!(
            at_1e6 < 0.3 * at_1e4,
            "h w = {at_1e6} at k = 1e6, {at_1e4} at 1e4"
        );
    }

    #[test]
    fn rk4_on_an_undamped_penalty_mode_holds_up_to_2_83_over_w() {
        let exp = Experiment::new().unwrap();
        let k = 1e4;
        let w = exp.rate(k);
        match exp
            .largest_step(Method::Rk4, k, 10.0, Damping::Undamped, 1e-3)
            .unwrap()
        {
            Bound::At(h) => {
                let hw = h * w;
                assert!((hw - 2.8284).abs() < 0.02 * 2.8284, "h w = {hw}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn implicit_euler_holds_the_drift_at_display_rates() {
        let exp = Experiment::new().unwrap();
        let (k, f) = (1e6, 100.0);
        for (h, _) in DISPLAY_STEPS {
            let s = exp
                .second(Method::ImplicitEuler, h, k, f, Damping::Scene)
                .unwrap();
            assert!(s.holds, "h = {h}: {s:?}");
            // Settled by the end of the second: within 1% of f / k.
            assert!((s.final_drift - f / k).abs() < 0.01 * f / k, "{s:?}");
        }
    }

    #[test]
    fn the_largest_step_scales_as_one_over_w() {
        // Symplectic Euler on the undamped mode: h w = 2 whatever k.
        let exp = Experiment::new().unwrap();
        for k in [1e2, 1e4] {
            let w = exp.rate(k);
            match exp
                .largest_step(Method::SymplecticEuler, k, 1.0, Damping::Undamped, 1e-3)
                .unwrap()
            {
                Bound::At(h) => assert!((h * w - 2.0).abs() < 0.05, "k {k}: h w = {}", h * w),
                other => panic!("k {k}: {other:?}"),
            }
        }
    }
}
