//! What a run of the constrained scenes costs: the work its step reports count, and the wall
//! time of repeated runs without any measuring in the loop.

use crate::sim::integrate::StepReport;
use crate::sim::Simulation;
use anyhow::Context;
use std::time::Instant;

/// The work of a run, summed over its steps.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Work {
    pub steps: u64,
    pub deriv_evals: u64,
    /// XPBD substeps (and the adaptive methods' accepted substeps).
    pub substeps: u64,
    /// CG iterations of the constraint solves (Witkin's constraint force).
    pub constraint_iters: u64,
    /// CG iterations of the implicit methods' Newton solves.
    pub cg_iters: u64,
    /// Steps whose constraint solve fell short.
    pub degraded: u64,
}

impl Work {
    pub fn add(&mut self, report: &StepReport) {
        self.steps += 1;
        self.deriv_evals += u64::from(report.deriv_evals);
        self.substeps += u64::from(report.substeps);
        self.constraint_iters += u64::from(report.constraint_iters);
        self.cg_iters += u64::from(report.cg_iters);
        self.degraded += u64::from(report.constraint_degraded);
    }

    /// The counts per simulated second of a run of `seconds`.
    pub fn per_second(self, seconds: f64) -> PerSecond {
        let per = |n: u64| n as f64 / seconds;
        PerSecond {
            steps: per(self.steps),
            deriv_evals: per(self.deriv_evals),
            constraint_iters: per(self.constraint_iters),
            cg_iters: per(self.cg_iters),
        }
    }
}

/// Work per simulated second.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PerSecond {
    pub steps: f64,
    pub deriv_evals: f64,
    pub constraint_iters: f64,
    pub cg_iters: f64,
}

/// Wall time of one simulated second: the median and extremes of the repeats (s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wall {
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

/// Times `repeats` runs of `steps` steps of fresh simulations from `build`, after one
/// warm-up, and scales them to one simulated second of `seconds` simulated.
pub fn wall_time(
    build: impl Fn() -> anyhow::Result<Simulation>,
    steps: u64,
    seconds: f64,
    repeats: usize,
) -> anyhow::Result<Wall> {
    let mut times = Vec::with_capacity(repeats);
    for repeat in 0..=repeats {
        let mut sim = build()?;
        let start = Instant::now();
        for _ in 0..steps {
            sim.step()
                .context("a step that held when measured failed")?;
        }
        let elapsed = start.elapsed().as_secs_f64() / seconds;
        if repeat > 0 {
            times.push(elapsed);
        }
    }
    times.sort_by(f64::total_cmp);
    Ok(Wall {
        median: times[times.len() / 2],
        min: times[0],
        max: times[times.len() - 1],
    })
}

/// "steps / evaluations / constraint CG [/ Newton CG] / wall median (min-max) us", per
/// simulated second.
pub fn show(work: PerSecond, wall: Wall) -> String {
    let newton = if work.cg_iters > 0.0 {
        format!(" / {:.0}", work.cg_iters)
    } else {
        String::new()
    };
    format!(
        "{:.0} / {:.0} / {:.0}{newton} / {:.1} ({:.1}-{:.1})",
        work.steps,
        work.deriv_evals,
        work.constraint_iters,
        wall.median * 1e6,
        wall.min * 1e6,
        wall.max * 1e6
    )
}
