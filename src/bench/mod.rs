//! `particled bench`: the work-precision report. Runs every integrator of `Method::ALL` (and
//! ode_solvers' as a peer) over the suite's step sizes and tolerances, measures error
//! against a reference and cost, and writes the CSV, the plots and index.md.
//!
//! - [`suite`]: the scenes and their sweeps.
//! - [`measure`]: what a measurement is: samples, references, points, the guard factor.
//! - [`run`]: one measured point, and the references.
//! - [`peer`]: ode_solvers on the same problems (feature `peer`).
//! - [`baseline`]: a hand-written flat-array step, the baseline particled's step cost is held to.
//! - [`tax`]: the baseline's work-precision points, and particled's step cost against it.
//! - [`metrics`]: errors, quantiles, the cost of reaching an error level, ratios.
//! - [`plot`]: SVG plots; [`plot_style`]: each integrator's colour and marker in all of them.
//! - [`report`]: the CSV, the tables and index.md.
//! - [`stability`], [`penalty`]: stability maps and the penalty-stiffness report.
//! - [`scale`]: step cost against system size, and steps per second of large cloths.
//! - [`encode`]: bytes and encode time per message of the plain and the packed state.

pub mod baseline;
pub mod encode;
pub mod measure;
pub mod metrics;
#[cfg(feature = "peer")]
pub mod peer;
pub mod penalty;
pub mod plot;
pub mod plot_style;
pub mod report;
pub mod run;
pub mod scale;
pub mod stability;
pub mod suite;
pub mod tax;

use crate::sim::Method;
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use measure::{Point, Reference};
use std::path::PathBuf;
use std::time::Instant;
use suite::BenchScene;

pub use measure::GUARD_FACTOR;
pub use report::{
    crossover, csv_text, fastest, summary_text, utc_date, SceneReport, CSV_HEADER, FASTEST_LEVELS,
    RATIO_LEVELS,
};

/// What `particled bench` runs and where it writes.
#[derive(Clone, Debug)]
pub struct Options {
    /// Output folder (created if missing).
    pub out: PathBuf,
    /// Fewer, coarser points: a smoke run.
    pub quick: bool,
    /// Timed repeats per point after the warm-up.
    pub repeats: usize,
    /// Only these scenes (all when None).
    pub scenes: Option<Vec<String>>,
    /// The command line, for index.md.
    pub command_line: String,
    /// Only the per-step cost against the baseline (step_cost.csv and index.md's table).
    pub step_cost_only: bool,
    /// Only the scale section (no work-precision sweep, stability maps or penalty report).
    pub scale_only: bool,
    /// Only the penalty report (penalty.md and penalty.svg; no index.md).
    pub penalty_only: bool,
}

/// The ratio particled's step may be of the baseline's: the step's own tax over the arithmetic.
pub const TAX_LIMIT: f64 = 1.2;

/// Seconds each timed run of the step-cost comparison aims at.
fn step_cost_target(quick: bool) -> f64 {
    if quick {
        0.005
    } else {
        0.02
    }
}

/// Seconds a point's warm-up may be predicted to take before the sweep stops refining.
fn budget(quick: bool) -> f64 {
    if quick {
        0.02
    } else {
        0.8
    }
}

/// The scenes chosen by `opts.scenes`, in suite order.
pub fn chosen_scenes(opts: &Options) -> Result<Vec<BenchScene>> {
    let all = suite::suite(opts.quick);
    let Some(names) = &opts.scenes else {
        return Ok(all);
    };
    for n in names {
        if !all.iter().any(|s| s.name == n) {
            let known: Vec<&str> = all.iter().map(|s| s.name).collect();
            bail!("unknown bench scene '{n}' (known: {})", known.join(", "));
        }
    }
    Ok(all
        .into_iter()
        .filter(|s| names.iter().any(|n| n == s.name))
        .collect())
}

/// Runs the report and writes it into `opts.out`; returns the files written.
pub fn run(opts: &Options) -> Result<Vec<PathBuf>> {
    let started = Instant::now();
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("cannot create {}", opts.out.display()))?;
    if opts.penalty_only {
        return penalty_only(opts);
    }
    let scenes = if opts.scale_only {
        Vec::new()
    } else {
        chosen_scenes(opts)?
    };
    let stab_opts = stability::Options { quick: opts.quick };
    let pen_opts = penalty::Options { quick: opts.quick };
    let scale_opts = scale::Options::new(opts.quick);
    // Per scene: the step costs against the baseline, the reference and the points.
    let costs_per_scene = tax::METHODS.len() as u64;
    let total: u64 = if opts.step_cost_only {
        scenes.len() as u64 * costs_per_scene
    } else {
        let own: u64 = scenes
            .iter()
            .map(|s| costs_per_scene + 1 + s.points() as u64)
            .sum();
        let others = if opts.scale_only {
            0
        } else {
            stability::runs(&stab_opts) + penalty::runs(&pen_opts)
        };
        own + others + scale::runs(&scale_opts)
    };
    let progress = ProgressBar::new(total);
    progress.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    let mut files = Vec::new();
    let mut reports = Vec::new();
    let mut costs = Vec::new();
    for bs in scenes {
        for method in tax::METHODS {
            progress.set_message(format!("{}: {method} against the baseline", bs.name));
            let target = step_cost_target(opts.quick);
            costs.push(tax::step_cost(&bs, method, opts.repeats.max(5), target));
            progress.inc(1);
        }
        if opts.step_cost_only {
            continue;
        }
        let scene_started = Instant::now();
        progress.set_message(format!("{}: reference", bs.name));
        let reference = run::reference(&bs)?;
        progress.inc(1);
        let points = sweep_scene(&bs, &reference, opts, &progress);
        let svg = opts.out.join(format!("work_precision_{}.svg", bs.name));
        plot::work_precision(&svg, bs.name, &points)?;
        files.push(svg);
        reports.push(SceneReport {
            scene: bs,
            reference,
            points,
            seconds: scene_started.elapsed().as_secs_f64(),
        });
    }
    let cost_text = if opts.scale_only {
        None
    } else {
        let cost_csv = opts.out.join("step_cost.csv");
        std::fs::write(&cost_csv, tax::csv_text(&costs))
            .with_context(|| format!("cannot write {}", cost_csv.display()))?;
        files.push(cost_csv);
        Some(tax::markdown(&costs, TAX_LIMIT))
    };
    if opts.step_cost_only {
        progress.finish_and_clear();
        let index = opts.out.join("index.md");
        let elapsed = started.elapsed().as_secs_f64();
        let text = report::index_text(
            &opts.command_line,
            opts.repeats,
            &[],
            &[cost_text.as_deref().unwrap_or("")],
            report::Seconds {
                work_precision: elapsed,
                scale: 0.0,
                total: elapsed,
            },
        );
        std::fs::write(&index, text)
            .with_context(|| format!("cannot write {}", index.display()))?;
        files.push(index);
        return Ok(files);
    }
    if !opts.scale_only {
        let csv = opts.out.join("work_precision.csv");
        std::fs::write(&csv, report::csv_text(&reports))
            .with_context(|| format!("cannot write {}", csv.display()))?;
        files.push(csv);
    }
    let own_seconds = started.elapsed().as_secs_f64();
    let mut sections = Vec::new();
    if let Some(text) = cost_text {
        sections.push(text);
    }
    if !opts.scale_only {
        let stab = stability::write(&opts.out, &stab_opts, &progress)?;
        let pen = penalty::write(&opts.out, &pen_opts, &progress)?;
        files.extend(stab.files);
        files.extend(pen.files);
        sections.push(stab.markdown);
        sections.push(pen.markdown);
    }
    let scale_started = Instant::now();
    let sc = scale::write(&opts.out, &scale_opts, &progress)?;
    let scale_seconds = scale_started.elapsed().as_secs_f64();
    progress.finish_and_clear();
    files.extend(sc.files);
    sections.push(sc.markdown);
    let index = opts.out.join("index.md");
    let section_refs: Vec<&str> = sections.iter().map(String::as_str).collect();
    let text = report::index_text(
        &opts.command_line,
        opts.repeats,
        &reports,
        &section_refs,
        report::Seconds {
            work_precision: own_seconds,
            scale: scale_seconds,
            total: started.elapsed().as_secs_f64(),
        },
    );
    std::fs::write(&index, text).with_context(|| format!("cannot write {}", index.display()))?;
    files.push(index);
    Ok(files)
}

/// The penalty report alone: its files, without index.md.
fn penalty_only(opts: &Options) -> Result<Vec<PathBuf>> {
    let pen_opts = penalty::Options { quick: opts.quick };
    let progress = ProgressBar::new(penalty::runs(&pen_opts));
    progress.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    let pen = penalty::write(&opts.out, &pen_opts, &progress)?;
    progress.finish_and_clear();
    Ok(pen.files)
}

/// Every solver's sweep on one scene, coarse to fine. A sweep stops refining (the rest of
/// its points are written as skipped) once the next run is predicted to exceed the budget,
/// or once its error is below the reference's own.
fn sweep_scene(
    bs: &BenchScene,
    reference: &Reference,
    opts: &Options,
    progress: &ProgressBar,
) -> Vec<Point> {
    let stop_below = 1e-11f64.max(reference.error.0);
    let mut points = Vec::new();
    for method in Method::ALL {
        progress.set_message(format!("{}: {}", bs.name, method.name()));
        let mut stop: Option<&str> = None;
        for value in bs.sweep(method) {
            let point = match stop {
                Some(why) => Point::skipped(
                    bs,
                    method.name(),
                    "particled",
                    method.is_implicit(),
                    if method.is_adaptive() { "tol" } else { "dt" },
                    value,
                    why,
                ),
                None => run::particled_point(bs, reference, method, value, opts.repeats),
            };
            stop = stop.or_else(|| next_stop(&point, stop_below, budget(opts.quick)));
            points.push(point);
            progress.inc(1);
        }
    }
    #[cfg(feature = "peer")]
    if bs.peer {
        for solver in peer::Solver::ALL {
            progress.set_message(format!("{}: {}", bs.name, solver.name()));
            let values = if solver.is_adaptive() {
                bs.tolerances.clone()
            } else {
                bs.sweep(Method::Rk4)
            };
            let mut stop: Option<&str> = None;
            let dim = bs.scene.system().particles.dim() as f64;
            for value in values {
                // Rk4 keeps every step's state: bound that memory.
                let stored = dim * 8.0 * bs.duration / value;
                let why = stop.or((!solver.is_adaptive() && stored > 2e8)
                    .then_some("ode_solvers::Rk4 would store over 200 MB of states"));
                let point = match why {
                    Some(why) => Point::skipped(
                        bs,
                        solver.name(),
                        "ode_solvers",
                        false,
                        if solver.is_adaptive() { "tol" } else { "dt" },
                        value,
                        why,
                    ),
                    None => peer::point(bs, reference, solver, value, opts.repeats),
                };
                stop = stop.or_else(|| next_stop(&point, stop_below, budget(opts.quick)));
                points.push(point);
                progress.inc(1);
            }
        }
    }
    for method in tax::METHODS {
        progress.set_message(format!("{}: {}", bs.name, tax::solver_name(method)));
        let mut stop: Option<&str> = None;
        for value in bs.sweep(method) {
            let point = match stop {
                Some(why) => Point::skipped(
                    bs,
                    tax::solver_name(method),
                    tax::LIBRARY,
                    false,
                    "dt",
                    value,
                    why,
                ),
                None => tax::baseline_point(bs, reference, method, value, opts.repeats),
            };
            stop = stop.or_else(|| next_stop(&point, stop_below, budget(opts.quick)));
            points.push(point);
            progress.inc(1);
        }
    }
    points
}

/// Whether a sweep stops after `point`, and why.
fn next_stop(point: &Point, stop_below: f64, budget: f64) -> Option<&'static str> {
    if point.is_ok() && point.final_error <= stop_below {
        Some("error already below the reference's own")
    } else if point.warmup * 2.0 > budget {
        Some("over the time budget")
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bench_guard_is_the_daemon_default() {
        let daemon = crate::daemon::config::GuardSettings::default().energy_factor;
        assert_eq!(GUARD_FACTOR, daemon);
    }
}
