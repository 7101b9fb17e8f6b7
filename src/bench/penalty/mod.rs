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
//!
//! Beside it, from the same run: the same particle held by a constraint instead
//! ([`constrained`]), the bead on its wire ([`wire`]), and a chain of rods against a chain of
//! stiff springs ([`chain`]).

pub mod chain;
pub mod constrained;
pub mod cost;
mod experiment;
mod plot;
mod report;
pub mod wire;

use crate::sim::Method;
use anyhow::Context;
use chain::{ChainRun, Chains};
use constrained::{Line, LineRun};
use experiment::{Row, DISPLAY_STEPS, REPEATS};
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};
use wire::BeadRun;

pub use super::measure::GUARD_FACTOR;
pub use experiment::{Bound, Case, Damping, Experiment, Second, DRIFT_BOUND, H_CAP};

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

/// The cases run: every pair of drift and pull.
pub fn cases(opts: &Options) -> Vec<Case> {
    let (eps, pulls): (&[f64], &[f64]) = if opts.quick {
        (&[1e-2, 1e-4], &[1.0, 100.0])
    } else {
        (&[1e-2, 1e-3, 1e-4], &[1.0, 10.0, 100.0])
    };
    eps.iter()
        .flat_map(|&eps| pulls.iter().map(move |&f_max| Case { eps, f_max }))
        .collect()
}

/// Progress increments [`write`] makes: one per case and method, and one per constrained run.
pub fn runs(opts: &Options) -> u64 {
    let cases = cases(opts);
    (cases.len() * Method::ALL.len()) as u64
        + constrained::runs(&cases)
        + wire::runs()
        + chain::runs()
}

/// Wall-time repeats of the constrained runs.
fn repeats(opts: &Options) -> usize {
    if opts.quick {
        3
    } else {
        REPEATS
    }
}

/// Everything the report is written from.
pub struct Measured {
    exp: Experiment,
    table: Vec<(Case, Vec<Row>)>,
    line: Line,
    /// The constrained line's runs.
    pub line_runs: Vec<LineRun>,
    /// The bead's runs, one per integrator.
    pub bead_runs: Vec<BeadRun>,
    chains: Chains,
    /// The rod chain's and the spring chain's runs.
    pub chain_runs: Vec<ChainRun>,
    repeats: usize,
}

impl Measured {
    /// The penalty's largest step that holds for one case and method (None for adaptive
    /// methods and cases not run).
    pub fn largest_step(&self, eps: f64, f_max: f64, method: Method) -> Option<Bound> {
        let i = Method::ALL.iter().position(|&m| m == method)?;
        self.table
            .iter()
            .find(|(c, _)| c.eps == eps && c.f_max == f_max)
            .and_then(|(_, rows)| rows[i].bound)
    }

    /// The constrained line's run of `method` at step h under pull f_max.
    pub fn line_run(&self, method: Method, h: f64, f_max: f64) -> Option<&LineRun> {
        constrained::find(&self.line_runs, method, h, f_max)
    }
}

/// Measures, then writes `penalty.md` and `penalty.svg` into `out`; returns the index
/// section.
pub fn write(out: &Path, opts: &Options, progress: &ProgressBar) -> anyhow::Result<Summary> {
    let measured = measure(opts, progress)?;
    write_measured(out, &measured)
}

/// Runs every case, and the constrained scenes beside them.
pub fn measure(opts: &Options, progress: &ProgressBar) -> anyhow::Result<Measured> {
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
    let repeats = repeats(opts);
    let tick = |msg: &str| {
        progress.set_message(msg.to_string());
        progress.inc(1);
    };
    let (line, line_runs) = constrained::measure(&cases, repeats, tick)?;
    let bead_runs = wire::measure(repeats, tick)?;
    let (chains, chain_runs) = chain::measure(opts.quick, repeats, tick)?;
    Ok(Measured {
        exp,
        table,
        line,
        line_runs,
        bead_runs,
        chains,
        chain_runs,
        repeats,
    })
}

/// Writes `penalty.md` and `penalty.svg` into `out` from what was measured.
pub fn write_measured(out: &Path, m: &Measured) -> anyhow::Result<Summary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let md_path = out.join("penalty.md");
    let svg_path = out.join("penalty.svg");
    let mut text = report::report(&m.exp, &m.table);
    text.push('\n');
    text.push_str(&constrained::markdown(
        &m.exp,
        &m.table,
        &m.line,
        &m.line_runs,
        m.repeats,
    ));
    text.push('\n');
    text.push_str(&wire::markdown(&m.bead_runs, m.repeats));
    text.push('\n');
    text.push_str(&chain::markdown(&m.chains, &m.chain_runs, m.repeats));
    std::fs::write(&md_path, text).with_context(|| format!("writing {}", md_path.display()))?;
    plot::draw(&svg_path, &m.exp, &m.table)
        .with_context(|| format!("drawing {}", svg_path.display()))?;
    Ok(Summary {
        files: vec![md_path, svg_path],
        markdown: report::index_section(&m.exp, &m.table),
    })
}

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
