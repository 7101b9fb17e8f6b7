//! No per-step tax: the baseline (`bench::baseline`) measured beside particled.
//!
//! - [`baseline_point`]: the baseline's RK4 and symplectic Euler as work-precision points, measured
//!   as particled's are (`run::particled_point`): a warm-up that checks for blow-up and
//!   measures the error, then timed repeats.
//! - [`step_cost`]: particled's step (`Simulation::step`) and the baseline's at the same h on one
//!   scene, in one run: a calibrating warm-up, then repeats that alternate the two, each a
//!   fresh start stepped for the same number of steps; ns per step (median, min, max) and the
//!   ratio particled / baseline. [`csv_text`] and [`markdown`] write them out.

use super::baseline::Baseline;
use super::measure::{Point, Reference, Samples};
use super::metrics::{self, Spread};
use super::suite::BenchScene;
use crate::sim::{Method, Simulation, Vec3};
use std::fmt::Write as _;
use std::hint::black_box;
use std::time::Instant;

/// The `library` column of the baseline's points.
pub const LIBRARY: &str = "baseline";

/// The methods the baseline has.
pub const METHODS: [Method; 2] = [Method::Rk4, Method::SymplecticEuler];

/// The baseline's name for `method` in the report ("baseline rk4").
pub fn solver_name(method: Method) -> &'static str {
    match method {
        Method::Rk4 => "baseline rk4",
        Method::SymplecticEuler => "baseline symplectic_euler",
        other => unreachable!("the baseline has no {other}"),
    }
}

/// One baseline step of `method`.
#[inline]
fn baseline_step(baseline: &mut Baseline, method: Method, h: f64) {
    match method {
        Method::Rk4 => baseline.rk4(h),
        _ => baseline.symplectic_euler(h),
    }
}

fn copy_positions(x: &[[f64; 3]], out: &mut [Vec3]) {
    for (o, c) in out.iter_mut().zip(x) {
        *o = Vec3::from(*c);
    }
}

/// Steps the baseline for `ticks` steps of `h`, copying positions into `x` (and velocities into
/// `v`, if given) every `every` steps and at step 0, as `run::drive` does.
fn drive(
    baseline: &mut Baseline,
    method: Method,
    h: f64,
    ticks: u64,
    every: u64,
    x: &mut Samples,
    mut v: Option<&mut Samples>,
) {
    copy_positions(&baseline.x, x.at_mut(0));
    if let Some(v) = v.as_deref_mut() {
        copy_positions(&baseline.v, v.at_mut(0));
    }
    for tick in 1..=ticks {
        baseline_step(baseline, method, h);
        if tick % every == 0 {
            let k = (tick / every) as usize;
            copy_positions(&baseline.x, x.at_mut(k));
            if let Some(v) = v.as_deref_mut() {
                copy_positions(&baseline.v, v.at_mut(k));
            }
        }
    }
}

/// The baseline's `method` at step `dt` as a work-precision point: a warm-up for the error and
/// the blow-up check (particled's guard at the sample times, as for the peer), then
/// `repeats` timed runs.
pub fn baseline_point(
    bs: &BenchScene,
    reference: &Reference,
    method: Method,
    dt: f64,
    repeats: usize,
) -> Point {
    let mut point = Point::skipped(bs, solver_name(method), LIBRARY, false, "dt", dt, "");
    let pristine = match Baseline::new(bs.scene.system()) {
        Ok(f) => f,
        Err(why) => {
            point.status = format!("skipped: no baseline: {why}");
            return point;
        }
    };
    let ticks = (bs.duration / dt).round() as u64;
    let every = ticks / bs.samples;
    let n = pristine.len();
    let (mut x, mut v) = (Samples::zeros(bs.samples, n), Samples::zeros(bs.samples, n));
    let mut baseline = pristine.clone();
    let started = Instant::now();
    drive(
        &mut baseline,
        method,
        dt,
        ticks,
        every,
        &mut x,
        Some(&mut v),
    );
    point.warmup = started.elapsed().as_secs_f64();
    point.deriv_evals = ticks * if method == Method::Rk4 { 4 } else { 1 };
    if let Some(b) = super::measure::blowup(bs, &x, &v) {
        point.blew_up = true;
        point.status = format!("blowup: {b}");
        return point;
    }
    let pinned = &bs.scene.system().particles.pinned;
    (point.final_error, point.series_error) = x.errors(&reference.samples, pinned);
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let mut baseline = pristine.clone();
        let started = Instant::now();
        drive(&mut baseline, method, dt, ticks, every, &mut x, None);
        times.push(started.elapsed().as_secs_f64());
    }
    point.wall = Some(metrics::spread(&times));
    point.repeats = repeats;
    point.status = "ok".into();
    point
}

/// particled's step against the baseline's on one scene and method, at one h.
#[derive(Clone, Debug)]
pub struct StepCost {
    pub scene: String,
    pub method: Method,
    pub h: f64,
    pub particles: usize,
    /// Steps in each timed run.
    pub steps: u64,
    pub repeats: usize,
    /// ns per step of `Simulation::step`.
    pub particled: Spread,
    /// ns per step of the baseline.
    pub baseline: Spread,
    /// Whether the last runs of the two ended in the same state, bit for bit.
    pub same_bits: bool,
    /// ok, or why there is no figure.
    pub status: String,
}

impl StepCost {
    /// particled's median over the baseline's.
    pub fn ratio(&self) -> f64 {
        self.particled.median / self.baseline.median
    }
}

/// `steps` steps of particled; kept out of line so that profiles (callgrind) see one
/// call per run.
#[inline(never)]
fn run_particled(sim: &mut Simulation, steps: u64) -> f64 {
    let started = Instant::now();
    for _ in 0..steps {
        black_box(sim.step().expect("an explicit step does not fail"));
    }
    started.elapsed().as_secs_f64()
}

/// `steps` steps of the baseline; out of line as [`run_particled`].
#[inline(never)]
fn run_baseline(baseline: &mut Baseline, method: Method, h: f64, steps: u64) -> f64 {
    let started = Instant::now();
    for _ in 0..steps {
        baseline_step(baseline, method, h);
        black_box(&baseline.x);
    }
    started.elapsed().as_secs_f64()
}

fn bits(x: &[Vec3]) -> Vec<u64> {
    x.iter()
        .flat_map(|p| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()])
        .collect()
}

/// Times particled's `method` and the baseline's at the scene's `cost_dt`: a warm-up that
/// doubles the run until the faster of two takes `target` / 8 seconds (then the runs are scaled to about
/// `target`), then `repeats` rounds of one run of each, their order alternating.
pub fn step_cost(bs: &BenchScene, method: Method, repeats: usize, target: f64) -> StepCost {
    let h = bs.cost_dt;
    let nan = metrics::spread(&[]);
    let mut cost = StepCost {
        scene: bs.name.to_string(),
        method,
        h,
        particles: bs.scene.system().len(),
        steps: 0,
        repeats: 0,
        particled: nan,
        baseline: nan,
        same_bits: false,
        status: String::new(),
    };
    let pristine = match Baseline::new(bs.scene.system()) {
        Ok(f) => f,
        Err(why) => {
            cost.status = format!("no baseline: {why}");
            return cost;
        }
    };
    let build = || bs.scene.build_with(Some(method), Some(h));
    let mut steps = 16u64;
    loop {
        // The faster of two runs: a run the machine interrupted would stop the doubling
        // early.
        let elapsed = run_particled(&mut build(), steps).min(run_particled(&mut build(), steps));
        // The baseline as often, so that both get the same warm-up (and a profile of the whole
        // run sees both step the same number of times).
        for _ in 0..2 {
            run_baseline(&mut pristine.clone(), method, h, steps);
        }
        if elapsed >= target / 8.0 || steps >= 1 << 24 {
            steps = ((steps as f64 * target / elapsed.max(1e-9)) as u64).clamp(16, 1 << 27);
            break;
        }
        steps *= 2;
    }
    let (mut ours, mut theirs) = (Vec::new(), Vec::new());
    let mut last = None;
    for r in 0..repeats.max(1) {
        let (mut sim, mut baseline) = (build(), pristine.clone());
        let per_step = |seconds: f64| seconds * 1e9 / steps as f64;
        if r % 2 == 0 {
            ours.push(per_step(run_particled(&mut sim, steps)));
            theirs.push(per_step(run_baseline(&mut baseline, method, h, steps)));
        } else {
            theirs.push(per_step(run_baseline(&mut baseline, method, h, steps)));
            ours.push(per_step(run_particled(&mut sim, steps)));
        }
        last = Some((sim, baseline));
    }
    let (sim, baseline) = last.expect("at least one round");
    let mut fx = vec![Vec3::zeros(); baseline.len()];
    let mut fv = fx.clone();
    copy_positions(&baseline.x, &mut fx);
    copy_positions(&baseline.v, &mut fv);
    cost.same_bits = bits(sim.x()) == bits(&fx) && bits(sim.v()) == bits(&fv);
    cost.steps = steps;
    cost.repeats = ours.len();
    cost.particled = metrics::spread(&ours);
    cost.baseline = metrics::spread(&theirs);
    cost.status = if sim.x().iter().all(|p| p.iter().all(|c| c.is_finite())) {
        "ok".into()
    } else {
        "non-finite state: cost_dt is past a stability limit".into()
    };
    cost
}

/// The header of step_cost.csv.
pub const CSV_HEADER: &str = "scene,method,h,particles,steps,repeats,particled_ns_median,\
particled_ns_min,particled_ns_max,baseline_ns_median,baseline_ns_min,baseline_ns_max,ratio,same_bits,\
status";

/// step_cost.csv: one row per scene and method.
pub fn csv_text(costs: &[StepCost]) -> String {
    let mut out = String::from(CSV_HEADER);
    out.push('\n');
    let num = |x: f64| {
        if x.is_nan() {
            String::new()
        } else {
            format!("{x:e}")
        }
    };
    for c in costs {
        let (p, f) = (&c.particled, &c.baseline);
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},\"{}\"",
            c.scene,
            c.method,
            num(c.h),
            c.particles,
            c.steps,
            c.repeats,
            num(p.median),
            num(p.min),
            num(p.max),
            num(f.median),
            num(f.min),
            num(f.max),
            num(c.ratio()),
            c.same_bits,
            c.status.replace('"', "'"),
        );
    }
    out
}

fn ns(s: &Spread) -> String {
    if s.median.is_nan() {
        "-".into()
    } else {
        format!("{:.0} ({:.0} to {:.0})", s.median, s.min, s.max)
    }
}

/// The index.md section: the table and the worst ratio.
pub fn markdown(costs: &[StepCost], limit: f64) -> String {
    let mut s = String::from("## Per-step cost against the baseline\n\n");
    let _ = writeln!(
        s,
        "particled's step (`Simulation::step`) against the baseline (`bench::baseline`: the same \
         forces and contacts as one flat loop over f64 arrays, RK4 and symplectic Euler \
         written as particled's) at the same h, in the same run: a calibrating warm-up, then \
         rounds of one run of each from the scene's start (order alternating), every run the \
         same number of steps; ns per step, median (min to max). The ratio is particled's \
         median over the baseline's; `same bits` says whether the two runs ended in the same \
         state bit for bit.\n"
    );
    let _ = writeln!(
        s,
        "| scene | particles | method | h (s) | steps/run | particled ns/step | baseline ns/step \
         | ratio | same bits |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for c in costs {
        if c.status != "ok" {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:e} | - | - | - | {} | - |",
                c.scene, c.particles, c.method, c.h, c.status
            );
            continue;
        }
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:e} | {} | {} | {} | {:.2} | {} |",
            c.scene,
            c.particles,
            c.method,
            c.h,
            c.steps,
            ns(&c.particled),
            ns(&c.baseline),
            c.ratio(),
            if c.same_bits { "yes" } else { "no" }
        );
    }
    let measured: Vec<&StepCost> = costs.iter().filter(|c| c.status == "ok").collect();
    if let Some(worst) = measured
        .iter()
        .max_by(|a, b| a.ratio().total_cmp(&b.ratio()))
    {
        let over = measured.iter().filter(|c| c.ratio() > limit).count();
        let _ = writeln!(
            s,
            "\nWorst ratio {:.2} ({} {}); {over} of {} cases above {limit}. Wall-clock \
             ratios move by several percent between runs on a shared machine.",
            worst.ratio(),
            worst.scene,
            worst.method,
            measured.len()
        );
    }
    s
}
