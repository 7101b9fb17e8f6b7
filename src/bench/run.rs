//! One work-precision point: a warm-up run that checks for blow-up and measures the error,
//! then timed repeats; and the reference trajectories the errors are measured against.

use super::metrics;
use super::suite::{BenchScene, ReferenceKind};
use crate::sim::guard::{Blowup, Guard};
use crate::sim::{Method, Simulation, StepError};
use std::time::Instant;

pub use super::measure::{Point, Reference, Samples, GUARD_FACTOR};

/// Why a run stopped early.
#[derive(Clone, Debug)]
pub enum Stop {
    Blowup(Blowup),
    Failed(StepError),
}

/// Work counters of one run.
#[derive(Clone, Copy, Debug, Default)]
pub struct Counts {
    pub deriv_evals: u64,
    pub cg_iters: u64,
}

/// Steps `sim` for `ticks` ticks, copying positions into `out` every `every` ticks (and at
/// tick 0). The timed loop: it allocates nothing.
pub fn drive(
    sim: &mut Simulation,
    ticks: u64,
    every: u64,
    out: &mut Samples,
    mut guard: Option<&mut Guard>,
) -> (Counts, Option<Stop>) {
    let mut counts = Counts::default();
    out.at_mut(0).copy_from_slice(sim.x());
    for tick in 1..=ticks {
        match sim.step() {
            Ok(report) => {
                counts.deriv_evals += report.deriv_evals as u64;
                counts.cg_iters += report.cg_iters as u64;
            }
            Err(e) => return (counts, Some(Stop::Failed(e))),
        }
        if let Some(g) = guard.as_deref_mut() {
            if let Err(b) = g.check(sim, sim.dt()) {
                return (counts, Some(Stop::Blowup(b)));
            }
        }
        if tick % every == 0 {
            out.at_mut((tick / every) as usize).copy_from_slice(sim.x());
        }
    }
    (counts, None)
}

/// A simulation of `bs` with `method` at a fixed step `dt` (or, adaptive, at tolerance
/// `value` over the scene's adaptive ticks); returns it with its tick count.
pub fn build(bs: &BenchScene, method: Method, value: f64) -> (Simulation, u64) {
    if method.is_adaptive() {
        let ticks = bs.adaptive_ticks;
        let mut sim = bs
            .scene
            .build_with(Some(method), Some(bs.duration / ticks as f64));
        sim.settings.rtol = value;
        sim.settings.atol = value;
        (sim, ticks)
    } else {
        let ticks = (bs.duration / value).round() as u64;
        (bs.scene.build_with(Some(method), Some(value)), ticks)
    }
}

/// Measures particled's `method` at one sweep value: a guarded warm-up for the error and
/// counts, then `repeats` timed runs of the stepping alone.
pub fn particled_point(
    bs: &BenchScene,
    reference: &Reference,
    method: Method,
    value: f64,
    repeats: usize,
) -> Point {
    let param = if method.is_adaptive() { "tol" } else { "dt" };
    let mut point = Point::skipped(
        bs,
        method.name(),
        "particled",
        method.is_implicit(),
        param,
        value,
        "",
    );
    let (mut sim, ticks) = build(bs, method, value);
    let every = ticks / bs.samples;
    let mut out = Samples::zeros(bs.samples, sim.system.len());
    let mut guard = Guard::new(&sim, GUARD_FACTOR);
    let started = Instant::now();
    let (counts, stop) = drive(&mut sim, ticks, every, &mut out, Some(&mut guard));
    point.warmup = started.elapsed().as_secs_f64();
    point.deriv_evals = counts.deriv_evals;
    point.cg_iters = counts.cg_iters;
    match stop {
        Some(Stop::Blowup(b)) => {
            point.blew_up = true;
            point.status = format!("blowup: {b}");
            return point;
        }
        Some(Stop::Failed(e)) => {
            point.status = format!("failed: {e}");
            return point;
        }
        None => {}
    }
    let pinned = &bs.scene.system().particles.pinned;
    (point.final_error, point.series_error) = out.errors(&reference.samples, pinned);
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let (mut sim, _) = build(bs, method, value);
        let started = Instant::now();
        let _ = drive(&mut sim, ticks, every, &mut out, None);
        times.push(started.elapsed().as_secs_f64());
    }
    point.wall = Some(metrics::spread(&times));
    point.repeats = repeats;
    point.status = "ok".into();
    point
}

/// Dormand-Prince at rtol = atol = `tol` over `ticks` ticks.
fn adaptive_solve(bs: &BenchScene, tol: f64, ticks: u64) -> Result<Samples, String> {
    let mut sim = bs
        .scene
        .build_with(Some(Method::Dopri5), Some(bs.duration / ticks as f64));
    sim.settings.rtol = tol;
    sim.settings.atol = tol;
    sim.settings.max_substeps = 10_000_000;
    let mut out = Samples::zeros(bs.samples, sim.system.len());
    match drive(&mut sim, ticks, ticks / bs.samples, &mut out, None) {
        (_, None) => Ok(out),
        (_, Some(Stop::Failed(e))) => Err(e.to_string()),
        (_, Some(Stop::Blowup(b))) => Err(b.to_string()),
    }
}

/// Computes the scene's reference and estimates its error.
pub fn reference(bs: &BenchScene) -> anyhow::Result<Reference> {
    let started = Instant::now();
    let n = bs.scene.system().len();
    let pinned = &bs.scene.system().particles.pinned;
    match bs.reference {
        ReferenceKind::Analytic(exact) => {
            let mut samples = Samples::zeros(bs.samples, n);
            for k in 0..=bs.samples as usize {
                let t = bs.duration * k as f64 / bs.samples as f64;
                exact(t, samples.at_mut(k));
            }
            Ok(Reference {
                samples,
                method: "closed form".into(),
                check: "exact (rounding only)".into(),
                error: (0.0, 0.0),
                wall: started.elapsed().as_secs_f64(),
            })
        }
        ReferenceKind::Adaptive {
            ticks,
            tol,
            check_tol,
        } => {
            let samples = adaptive_solve(bs, tol, ticks)
                .map_err(|e| anyhow::anyhow!("{}: reference solve failed: {e}", bs.name))?;
            let (check, second) = if !bs.scene.system().planes.is_empty() {
                (
                    format!(
                        "the same solve with ticks of {:.0e} s (contact timing)",
                        bs.duration / (2 * ticks) as f64
                    ),
                    adaptive_solve(bs, tol, 2 * ticks),
                )
            } else {
                cross_check(bs, check_tol, ticks)
            };
            let second =
                second.map_err(|e| anyhow::anyhow!("{}: reference check failed: {e}", bs.name))?;
            let error = second.errors(&samples, pinned);
            Ok(Reference {
                samples,
                method: format!(
                    "particled dopri5, rtol = atol = {tol:.0e}, ticks of {:.0e} s",
                    bs.duration / ticks as f64
                ),
                check,
                error,
                wall: started.elapsed().as_secs_f64(),
            })
        }
    }
}

#[cfg(feature = "peer")]
fn cross_check(bs: &BenchScene, tol: f64, _ticks: u64) -> (String, Result<Samples, String>) {
    (
        format!("ode_solvers Dop853 at rtol = atol = {tol:.0e}"),
        super::peer::solve(bs, super::peer::Solver::Dop853, tol).map(|(s, _)| s),
    )
}

#[cfg(not(feature = "peer"))]
fn cross_check(bs: &BenchScene, _tol: f64, ticks: u64) -> (String, Result<Samples, String>) {
    (
        "particled dopri5 at 1e-10 (built without the peer feature: a weaker check)".into(),
        adaptive_solve(bs, 1e-10, ticks),
    )
}
