//! Cost of one step per integrator on square cloths from 10 x 10 to 100 x 100 particles, and of
//! derivEval alone, as ns per particle-step; and the baseline (`bench::baseline`: the same forces
//! as one flat loop over f64 arrays) beside particled's rk4 and symplectic Euler, on those cloths
//! (`step/baseline_rk4`, `step/baseline_symplectic_euler`) and on every scene of the bench suite at
//! its `cost_dt` (`baseline/<scene>`: `particled_<method>` against `baseline_<method>`).
//!
//! The cloth is config/scenes/cloth.toml (structural and shear springs, gravity, wind, two
//! corners pinned) with its grid resized, 0.01 apart (`particled::bench::scale::cloth`). Criterion reports each benchmark's throughput in
//! particles per second (`Throughput::Elements`): ns per particle-step = 1e9 / that figure.
//! After criterion, a plain timing pass prints the same figure directly, with derivative
//! evaluations and CG iterations per step.
//!
//! Steps: a fixed-step explicit method's cost does not depend on h, so they run at h = 1e-4,
//! small enough that every one of them keeps a sane state between resets; the implicit
//! methods run at the scene's own h = 1/60, the step an interactive user takes, with one
//! linear solve per step (`newton_max_iter = 1`): implicit Euler as the linearized
//! Baraff-Witkin step, bdf2 as its linearized BDF2 step. With the default Newton iteration
//! to 1e-6 neither converges in 10 iterates on the 32 x 32 cloth at this step, so a fully
//! converged step costs several times these figures (up to ~80 iterates for implicit Euler,
//! ~40 for bdf2 there); dopri5 and dop853 run at h = 1e-3 with their default tolerances (rtol
//! 1e-6, atol 1e-9). Every run goes back to the scene's start every [`RESET`] steps, outside
//! the timed region.

use criterion::{BenchmarkId, Criterion, Throughput};
use particled::bench::baseline::Baseline;
use particled::bench::suite::suite;
use particled::sim::{Method, Scene, Simulation, Vec3};
use std::hint::black_box;
use std::time::{Duration, Instant};

const SIDES: [usize; 4] = [10, 32, 64, 100];
/// Steps between resets to the scene's start.
const RESET: u64 = 200;

/// The shipped cloth with an n x n grid 0.01 apart, pinned at its first row's two ends: the
/// scale section's cloth (`particled bench`).
fn cloth(n: usize) -> Scene {
    particled::bench::scale::cloth(n)
}

/// The step each method is timed at (see the module comment).
fn step_for(method: Method, scene: &Scene) -> f64 {
    if method.is_implicit() {
        scene.dt
    } else if method.is_adaptive() {
        1e-3
    } else {
        1e-4
    }
}

/// The cloth stepped by `method` at its benchmark step and settings.
fn simulation(scene: &Scene, method: Method) -> Simulation {
    let mut sim = scene.build_with(Some(method), Some(step_for(method, scene)));
    if method.is_implicit() {
        sim.settings.newton_max_iter = 1;
    }
    sim
}

fn assert_sane(sim: &Simulation) {
    assert!(
        sim.x().iter().all(|x| x.iter().all(|c| c.is_finite())),
        "{} left a finite state at tick {}",
        sim.method(),
        sim.tick()
    );
}

/// Times `steps` steps, resetting every [`RESET`] steps outside the timed region.
fn time_steps(sim: &mut Simulation, steps: u64) -> Duration {
    let mut total = Duration::ZERO;
    let mut left = steps;
    while left > 0 {
        if sim.tick() >= RESET {
            assert_sane(sim);
            sim.reset();
        }
        let chunk = left.min(RESET - sim.tick());
        let start = Instant::now();
        for _ in 0..chunk {
            black_box(sim.step().expect("a step fails"));
        }
        total += start.elapsed();
        left -= chunk;
    }
    total
}

/// The baseline's methods, as particled's.
const BASELINE_METHODS: [Method; 2] = [Method::Rk4, Method::SymplecticEuler];

/// Times `steps` baseline steps of `method`, back to the start every [`RESET`] steps outside the
/// timed region (as [`time_steps`]).
fn time_baseline(baseline: &mut Baseline, method: Method, h: f64, steps: u64) -> Duration {
    let mut total = Duration::ZERO;
    let mut left = steps;
    let mut since_reset = 0;
    while left > 0 {
        if since_reset >= RESET {
            baseline.reset();
            since_reset = 0;
        }
        let chunk = left.min(RESET - since_reset);
        let start = Instant::now();
        for _ in 0..chunk {
            match method {
                Method::Rk4 => baseline.rk4(h),
                _ => baseline.symplectic_euler(h),
            }
            black_box(&baseline.x);
        }
        total += start.elapsed();
        left -= chunk;
        since_reset += chunk;
    }
    total
}

/// particled's rk4 and symplectic Euler against the baseline on every bench-suite scene.
fn baseline_cost(c: &mut Criterion) {
    for bs in suite(true) {
        let mut group = c.benchmark_group(format!("baseline/{}", bs.name));
        group
            .sample_size(10)
            .warm_up_time(Duration::from_millis(300))
            .measurement_time(Duration::from_secs(1));
        let h = bs.cost_dt;
        for method in BASELINE_METHODS {
            let mut sim = bs.scene.build_with(Some(method), Some(h));
            group.bench_function(format!("particled_{method}"), |b| {
                b.iter_custom(|iters| time_steps(&mut sim, iters))
            });
            let mut baseline =
                Baseline::new(bs.scene.system()).expect("every suite scene has a baseline");
            group.bench_function(format!("baseline_{method}"), |b| {
                b.iter_custom(|iters| time_baseline(&mut baseline, method, h, iters))
            });
        }
        group.finish();
    }
}

fn step_cost(c: &mut Criterion) {
    for method in Method::ALL {
        let mut group = c.benchmark_group(format!("step/{method}"));
        group
            .sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(2));
        for n in SIDES {
            let scene = cloth(n);
            let particles = scene.system().len() as u64;
            group.throughput(Throughput::Elements(particles));
            let mut sim = simulation(&scene, method);
            group.bench_function(BenchmarkId::from_parameter(format!("{n}x{n}")), |b| {
                b.iter_custom(|iters| time_steps(&mut sim, iters))
            });
        }
        group.finish();
    }
    for method in BASELINE_METHODS {
        let mut group = c.benchmark_group(format!("step/baseline_{method}"));
        group
            .sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(2));
        for n in SIDES {
            let scene = cloth(n);
            group.throughput(Throughput::Elements(scene.system().len() as u64));
            let h = step_for(method, &scene);
            let mut baseline = Baseline::new(scene.system()).expect("the cloth has a baseline");
            group.bench_function(BenchmarkId::from_parameter(format!("{n}x{n}")), |b| {
                b.iter_custom(|iters| time_baseline(&mut baseline, method, h, iters))
            });
        }
        group.finish();
    }
    let mut group = c.benchmark_group("derive");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(1));
    for n in SIDES {
        let scene = cloth(n);
        let mut system = scene.system().clone();
        let mut a = vec![Vec3::zeros(); system.len()];
        group.throughput(Throughput::Elements(system.len() as u64));
        group.bench_function(BenchmarkId::from_parameter(format!("{n}x{n}")), |b| {
            b.iter(|| {
                system.derive_current(&mut a);
                black_box(&a);
            })
        });
    }
    group.finish();
}

/// A plain pass: each case for about `budget`, ns per particle-step printed as a table.
fn summary(budget: Duration) {
    println!("\nns per particle-step (plain timing, about {budget:?} per case):\n");
    println!("| case | grid | particles | h (s) | ns/step | ns/particle-step | derivEvals/step | CG iters/step |");
    println!("|---|---|---|---|---|---|---|---|");
    for method in Method::ALL {
        for n in SIDES {
            let scene = cloth(n);
            let h = step_for(method, &scene);
            let mut sim = simulation(&scene, method);
            time_steps(&mut sim, 3); // warm-up
            sim.reset();
            let derive_before = sim.system.counters.derive;
            let (mut steps, mut cg, mut elapsed) = (0u64, 0u64, Duration::ZERO);
            while elapsed < budget || steps < 5 {
                if sim.tick() >= RESET {
                    sim.reset();
                }
                let start = Instant::now();
                let report = sim.step().expect("a step fails");
                elapsed += start.elapsed();
                cg += u64::from(report.cg_iters);
                steps += 1;
            }
            let derives = sim.system.counters.derive - derive_before;
            let per_step = elapsed.as_secs_f64() * 1e9 / steps as f64;
            let particles = sim.system.len();
            println!(
                "| {method} | {n}x{n} | {particles} | {h:.3e} | {per_step:.0} | {:.1} | {:.2} | {:.1} |",
                per_step / particles as f64,
                derives as f64 / steps as f64,
                cg as f64 / steps as f64
            );
        }
    }
    for n in SIDES {
        let scene = cloth(n);
        let mut system = scene.system().clone();
        let mut a = vec![Vec3::zeros(); system.len()];
        let (mut calls, start) = (0u64, Instant::now());
        while start.elapsed() < budget {
            for _ in 0..10 {
                system.derive_current(&mut a);
                black_box(&a);
            }
            calls += 10;
        }
        let per_call = start.elapsed().as_secs_f64() * 1e9 / calls as f64;
        println!(
            "| derive | {n}x{n} | {} | - | {per_call:.0} | {:.1} | 1 | - |",
            system.len(),
            per_call / system.len() as f64
        );
    }
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    step_cost(&mut c);
    baseline_cost(&mut c);
    c.final_summary();
    // Only under `cargo bench` (criterion's test mode runs each case once and stops).
    if std::env::args().any(|a| a == "--bench") {
        summary(Duration::from_millis(300));
    }
}
