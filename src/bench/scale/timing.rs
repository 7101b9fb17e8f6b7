//! One scale case timed: a warm-up, then time-boxed repeats of consecutive steps, with the
//! machine-independent counts per step.

use super::{Case, REPEATS, RESET};
use crate::bench::metrics::{spread, Spread};
use crate::sim::{Scene, Simulation};
use std::hint::black_box;
use std::time::Instant;

/// Most steps in one repeat (and in the warm-up).
const MAX_STEPS: u64 = 100_000;

/// A timed case: wall seconds per step and counts per step.
#[derive(Clone, Debug)]
pub struct Timing {
    pub case: Case,
    pub springs: usize,
    /// Seconds per step over each repeat: median, min, max. None when a step failed.
    pub per_step: Option<Spread>,
    pub repeats: usize,
    pub steps_per_repeat: u64,
    pub warmup_steps: u64,
    /// Means over the timed steps.
    pub deriv_evals: f64,
    pub cg_iters: f64,
    pub newton_iters: f64,
    /// Timed steps that did not meet their tolerances (implicit: Newton stopped above it).
    pub unconverged: u64,
    /// "ok", or "failed: why".
    pub status: String,
}

impl Timing {
    /// The steps this case took, for another to take the same.
    pub fn plan(&self) -> Plan {
        Plan {
            warmup_steps: self.warmup_steps,
            steps_per_repeat: self.steps_per_repeat,
        }
    }

    pub fn is_ok(&self) -> bool {
        self.status == "ok"
    }

    /// Median nanoseconds per step.
    pub fn ns_per_step(&self) -> Option<f64> {
        self.per_step.map(|s| s.median * 1e9)
    }

    /// Median nanoseconds per particle-step.
    pub fn ns_per_particle_step(&self) -> Option<f64> {
        self.ns_per_step()
            .map(|ns| ns / self.case.particles() as f64)
    }

    /// Median steps per second.
    pub fn steps_per_second(&self) -> Option<f64> {
        self.per_step.map(|s| 1.0 / s.median)
    }
}

/// Counts summed over timed steps.
#[derive(Default)]
struct Counts {
    steps: u64,
    derive: u64,
    cg: u64,
    newton: u64,
    unconverged: u64,
}

/// Steps `steps` ticks and returns the wall seconds of the steps alone: the run goes back to
/// the scene's start whenever it reaches [`RESET`] ticks, outside the timed region.
fn run(sim: &mut Simulation, steps: u64, counts: &mut Counts) -> Result<f64, String> {
    let mut wall = 0.0;
    let mut left = steps;
    while left > 0 {
        if sim.tick() >= RESET {
            check_finite(sim)?;
            sim.reset();
        }
        let chunk = left.min(RESET - sim.tick());
        let start = Instant::now();
        for _ in 0..chunk {
            let report = sim.step().map_err(|e| e.to_string())?;
            black_box(&report);
            counts.steps += 1;
            counts.derive += u64::from(report.deriv_evals);
            counts.cg += u64::from(report.cg_iters);
            counts.newton += u64::from(report.newton_iters);
            counts.unconverged += u64::from(!report.converged);
        }
        wall += start.elapsed().as_secs_f64();
        left -= chunk;
    }
    check_finite(sim)?;
    Ok(wall)
}

fn check_finite(sim: &Simulation) -> Result<(), String> {
    if sim
        .x()
        .iter()
        .chain(sim.v())
        .all(|x| x.iter().all(|c| c.is_finite()))
    {
        Ok(())
    } else {
        Err(format!("non-finite state at tick {}", sim.tick()))
    }
}

/// How many steps a case warms up with and takes per repeat.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plan {
    pub warmup_steps: u64,
    pub steps_per_repeat: u64,
}

/// Times `case` on `scene` (the cloth of its side). With a `plan`, its steps; without, a
/// warm-up of steps until about `repeat_seconds` have passed (at least one step), then
/// [`REPEATS`] repeats of the number of steps the warm-up predicts to last `repeat_seconds`
/// (at least one). A case run on the plan of another steps through the same ticks.
pub fn time_case(scene: &Scene, case: Case, repeat_seconds: f64, plan: Option<Plan>) -> Timing {
    let mut sim = Simulation::new(
        scene.system().clone(),
        case.method,
        case.h(),
        case.settings(),
    );
    let mut timing = Timing {
        case,
        springs: scene.system().forces().edges().len(),
        per_step: None,
        repeats: 0,
        steps_per_repeat: 0,
        warmup_steps: 0,
        deriv_evals: f64::NAN,
        cg_iters: f64::NAN,
        newton_iters: f64::NAN,
        unconverged: 0,
        status: "ok".into(),
    };
    let mut warm = Counts::default();
    let mut warm_wall = 0.0;
    let warm_enough = |steps: u64, wall: f64| match plan {
        Some(p) => steps >= p.warmup_steps,
        None => steps > 0 && (wall >= repeat_seconds || steps >= MAX_STEPS),
    };
    while !warm_enough(timing.warmup_steps, warm_wall) {
        // Doubling chunks: few clock reads on a small cloth, one step on a large one.
        let mut chunk = timing.warmup_steps.clamp(1, RESET);
        if let Some(p) = plan {
            chunk = chunk.min(p.warmup_steps - timing.warmup_steps);
        }
        match run(&mut sim, chunk, &mut warm) {
            Ok(w) => warm_wall += w,
            Err(e) => {
                timing.status = format!("failed: {e}");
                return timing;
            }
        }
        timing.warmup_steps += chunk;
    }
    let per = warm_wall / timing.warmup_steps as f64;
    let steps = match plan {
        Some(p) => p.steps_per_repeat,
        None => ((repeat_seconds / per.max(1e-12)).round() as u64).clamp(1, MAX_STEPS),
    };
    timing.steps_per_repeat = steps;
    let mut counts = Counts::default();
    let mut walls = Vec::with_capacity(REPEATS);
    for _ in 0..REPEATS {
        match run(&mut sim, steps, &mut counts) {
            Ok(w) => walls.push(w / steps as f64),
            Err(e) => {
                timing.status = format!("failed: {e}");
                return timing;
            }
        }
    }
    let n = counts.steps as f64;
    timing.repeats = walls.len();
    timing.per_step = Some(spread(&walls));
    timing.deriv_evals = counts.derive as f64 / n;
    timing.cg_iters = counts.cg as f64 / n;
    timing.newton_iters = counts.newton as f64 / n;
    timing.unconverged = counts.unconverged;
    timing
}
