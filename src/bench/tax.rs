//! No per-step tax: the floor (`bench::floor`) measured beside particled.
//!
//! - [`floor_point`]: the floor's RK4 and symplectic Euler as work-precision points, measured
//!   as particled's are (`run::particled_point`): a warm-up that checks for blow-up and
//!   measures the error, then timed repeats.
//! - [`step_cost`]: particled's step (`Simulation::step`) and the floor's at the same h on one
//!   scene, in one run: a calibrating warm-up, then repeats that alternate the two, each a
//!   fresh start stepped for the same number of steps; ns per step (median, min, max) and the
//!   ratio particled / floor. [`csv_text`] and [`markdown`] write them out.

use super::floor::Floor;
use super::measure::{Point, Reference, Samples};
use super::metrics::{self, Spread};
use super::suite::BenchScene;
use crate::sim::{Method, Simulation, Vec3};
use std::fmt::Write as _;
use std::hint::black_box;
use std::time::Instant;

/// The `library` column of the floor's points.
pub const LIBRARY: &str = "floor";

/// The methods the floor has.
pub const METHODS: [Method; 2] = [Method::Rk4, Method::SymplecticEuler];

/// The floor's name for `method` in the report ("floor rk4").
pub fn solver_name(method: Method) -> &'static str {
    match method {
        Method::Rk4 => "floor rk4",
        Method::SymplecticEuler => "floor symplectic_euler",
        other => unreachable!("the floor has no {other}"),
    }
}

/// One floor step of `method`.
#[inline]
fn floor_step(floor: &mut Floor, method: Method, h: f64) {
    match method {
        Method::Rk4 => floor.rk4(h),
        _ => floor.symplectic_euler(h),
    }
}

fn copy_positions(x: &[[f64; 3]], out: &mut [Vec3]) {
    for (o, c) in out.iter_mut().zip(x) {
        *o = Vec3::from(*c);
    }
}

/// Steps the floor for `ticks` steps of `h`, copying positions into `x` (and velocities into
/// `v`, if given) every `every` steps and at step 0, as `run::drive` does.
fn drive(
    floor: &mut Floor,
    method: Method,
    h: f64,
    ticks: u64,
    every: u64,
    x: &mut Samples,
    mut v: Option<&mut Samples>,
) {
    copy_positions(&floor.x, x.at_mut(0));
    if let Some(v) = v.as_deref_mut() {
        copy_positions(&floor.v, v.at_mut(0));
    }
    for tick in 1..=ticks {
        floor_step(floor, method, h);
        if tick % every == 0 {
            let k = (tick / every) as usize;
            copy_positions(&floor.x, x.at_mut(k));
            if let Some(v) = v.as_deref_mut() {
                copy_positions(&floor.v, v.at_mut(k));
            }
        }
    }
}

/// The floor's `method` at step `dt` as a work-precision point: a warm-up for the error and
/// the blow-up check (particled's guard at the sample times, as for the peer), then
/// `repeats` timed runs.
pub fn floor_point(
    bs: &BenchScene,
    reference: &Reference,
    method: Method,
    dt: f64,
    repeats: usize,
) -> Point {
    let mut point = Point::skipped(bs, solver_name(method), LIBRARY, false, "dt", dt, "");
    let pristine = match Floor::new(bs.scene.system()) {
        Ok(f) => f,
        Err(why) => {
            point.status = format!("skipped: no floor: {why}");
            return point;
        }
    };
    let ticks = (bs.duration / dt).round() as u64;
    let every = ticks / bs.samples;
    let n = pristine.len();
    let (mut x, mut v) = (Samples::zeros(bs.samples, n), Samples::zeros(bs.samples, n));
    let mut floor = pristine.clone();
    let started = Instant::now();
    drive(&mut floor, method, dt, ticks, every, &mut x, Some(&mut v));
    point.warmup = started.elapsed().as_secs_f64();
    point.deriv_evals = ticks * if method == Method::Rk4 { 4 } else { 1 };
    if let Some(b) = super::run::blowup(bs, &x, &v) {
        point.blew_up = true;
        point.status = format!("blowup: {b}");
        return point;
    }
    let pinned = &bs.scene.system().particles.pinned;
    (point.final_error, point.series_error) = x.errors(&reference.samples, pinned);
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let mut floor = pristine.clone();
        let started = Instant::now();
        drive(&mut floor, method, dt, ticks, every, &mut x, None);
        times.push(started.elapsed().as_secs_f64());
    }
    point.wall = Some(metrics::spread(&times));
    point.repeats = repeats;
    point.status = "ok".into();
    point
}

/// particled's step against the floor's on one scene and method, at one h.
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
    /// ns per step of the floor.
    pub floor: Spread,
    /// Whether the last runs of the two ended in the same state, bit for bit.
    pub same_bits: bool,
    /// ok, or why there is no figure.
    pub status: String,
}

impl StepCost {
    /// particled's median over the floor's.
    pub fn ratio(&self) -> f64 {
        self.particled.median / self.floor.median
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

/// `steps` steps of the floor; out of line as [`run_particled`].
#[inline(never)]
fn run_floor(floor: &mut Floor, method: Method, h: f64, steps: u64) -> f64 {
    let started = Instant::now();
    for _ in 0..steps {
        floor_step(floor, method, h);
        black_box(&floor.x);
    }
    started.elapsed().as_secs_f64()
}

fn bits(x: &[Vec3]) -> Vec<u64> {
    x.iter()
        .flat_map(|p| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()])
        .collect()
}

/// Times particled's `method` and the floor's at the scene's `cost_dt`: a warm-up that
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
        floor: nan,
        same_bits: false,
        status: String::new(),
    };
    let pristine = match Floor::new(bs.scene.system()) {
        Ok(f) => f,
        Err(why) => {
            cost.status = format!("no floor: {why}");
            return cost;
        }
    };
    let build = || bs.scene.build_with(Some(method), Some(h));
    let mut steps = 16u64;
    loop {
        // The faster of two runs: a run the machine interrupted would stop the doubling
        // early.
        let elapsed = run_particled(&mut build(), steps).min(run_particled(&mut build(), steps));
        // The floor as often, so that both get the same warm-up (and a profile of the whole
        // run sees both step the same number of times).
        for _ in 0..2 {
            run_floor(&mut pristine.clone(), method, h, steps);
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
        let (mut sim, mut floor) = (build(), pristine.clone());
        let per_step = |seconds: f64| seconds * 1e9 / steps as f64;
        if r % 2 == 0 {
            ours.push(per_step(run_particled(&mut sim, steps)));
            theirs.push(per_step(run_floor(&mut floor, method, h, steps)));
        } else {
            theirs.push(per_step(run_floor(&mut floor, method, h, steps)));
            ours.push(per_step(run_particled(&mut sim, steps)));
        }
        last = Some((sim, floor));
    }
    let (sim, floor) = last.expect("at least one round");
    let mut fx = vec![Vec3::zeros(); floor.len()];
    let mut fv = fx.clone();
    copy_positions(&floor.x, &mut fx);
    copy_positions(&floor.v, &mut fv);
    cost.same_bits = bits(sim.x()) == bits(&fx) && bits(sim.v()) == bits(&fv);
    cost.steps = steps;
    cost.repeats = ours.len();
    cost.particled = metrics::spread(&ours);
    cost.floor = metrics::spread(&theirs);
    cost.status = if sim.x().iter().all(|p| p.iter().all(|c| c.is_finite())) {
        "ok".into()
    } else {
        "non-finite state: cost_dt is past a stability limit".into()
    };
    cost
}

/// The header of step_cost.csv.
pub const CSV_HEADER: &str = "scene,method,h,particles,steps,repeats,particled_ns_median,\
particled_ns_min,particled_ns_max,floor_ns_median,floor_ns_min,floor_ns_max,ratio,same_bits,\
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
        let (p, f) = (&c.particled, &c.floor);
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
    let mut s = String::from("## Per-step cost against the floor\n\n");
    let _ = writeln!(
        s,
        "particled's step (`Simulation::step`) against the floor (`bench::floor`: the same \
         forces and contacts as one flat loop over f64 arrays, RK4 and symplectic Euler \
         written as particled's) at the same h, in the same run: a calibrating warm-up, then \
         rounds of one run of each from the scene's start (order alternating), every run the \
         same number of steps; ns per step, median (min to max). The ratio is particled's \
         median over the floor's; `same bits` says whether the two runs ended in the same \
         state bit for bit.\n"
    );
    let _ = writeln!(
        s,
        "| scene | particles | method | h (s) | steps/run | particled ns/step | floor ns/step \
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
            ns(&c.floor),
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
