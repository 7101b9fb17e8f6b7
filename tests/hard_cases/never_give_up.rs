//! Implicit steps that never give up: every hard case at default settings, each step
//! completed, the blow-up guard never flagging, the energy never rising without external
//! work, and what the solver did, printed as one row per case.

use particled::headless::load_scene;
use particled::sim::force::{MAX_MOUSE_STIFFNESS, MAX_STIFFNESS};
use particled::sim::guard::Guard;
use particled::sim::integrate::BDF2_ENERGY_SLACK;
use particled::sim::params::Value;
use particled::sim::{Method, Simulation};
use std::path::Path;
use std::time::Instant;

/// The guard's default factor in the daemon.
const FACTOR: f64 = 100.0;
const IMPLICIT: [Method; 2] = [Method::ImplicitEuler, Method::Bdf2];

/// A scene of config/hard/ (or config/scenes/) with the given integrator and step.
pub fn hard(name: &str, method: Method, h: f64) -> Simulation {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let path = ["config/hard", "config/scenes"]
        .iter()
        .map(|d| root.join(d).join(format!("{name}.toml")))
        .find(|p| p.exists())
        .unwrap_or_else(|| panic!("no scene {name}"));
    load_scene(&path).unwrap().build_with(Some(method), Some(h))
}

/// What the solver did over a run.
#[derive(Debug, Default)]
pub struct Run {
    pub steps: usize,
    pub marked: usize,
    pub restarts: usize,
    pub newton: u64,
    pub newton_max: u32,
    pub cg: u64,
    pub backtracks: u64,
    pub e0: f64,
    pub e_end: f64,
    pub e_high: f64,
    pub seconds: f64,
}

impl std::fmt::Display for Run {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.steps.max(1) as f64;
        write!(
            f,
            "{} steps, {} marked, {} as backward Euler, Newton {:.1}/step (max {}), \
             CG {:.0}/step, {} backtracks, E {:.4e} -> {:.4e} J (highest {:.4e}), {:.2} ms/step",
            self.steps,
            self.marked,
            self.restarts,
            self.newton as f64 / n,
            self.newton_max,
            self.cg as f64 / n,
            self.backtracks,
            self.e0,
            self.e_end,
            self.e_high,
            1e3 * self.seconds / n
        )
    }
}

/// Steps `sim` under the guard; panics on a failed step or a flagged one. `each` sees the
/// simulation after every step.
pub fn run(
    what: &str,
    sim: &mut Simulation,
    steps: usize,
    mut each: impl FnMut(usize, &Simulation),
) -> Run {
    let mut guard = Guard::new(sim, FACTOR);
    let e0 = sim.energy().total;
    let mut out = Run {
        e0,
        e_high: e0,
        ..Run::default()
    };
    for n in 1..=steps {
        let started = Instant::now();
        let r = sim
            .step()
            .unwrap_or_else(|e| panic!("{what}: step {n} failed: {e}"));
        out.seconds += started.elapsed().as_secs_f64();
        if let Err(b) = guard.check(sim, sim.dt()) {
            panic!("{what}: the guard flagged step {n}: {b}");
        }
        out.steps += 1;
        out.marked += usize::from(!r.converged);
        out.restarts += usize::from(r.backward_euler);
        out.newton += u64::from(r.newton_iters);
        out.newton_max = out.newton_max.max(r.newton_iters);
        out.cg += u64::from(r.cg_iters);
        out.backtracks += u64::from(r.line_search_backtracks);
        let e = sim.energy().total;
        out.e_high = out.e_high.max(e);
        each(n, sim);
    }
    out.e_end = sim.energy().total;
    out
}

/// A hard case: scene, step, steps, and parameters set on top of the scene's.
type Case = (&'static str, f64, usize, &'static [(&'static str, f64)]);

/// Every hard case of config/hard/, at steps up to the largest dt (1 s), the shipped cloth at
/// ks = 1e5, and the chains and cloths at the stiffness limits, with both implicit
/// integrators at their default settings: every step completes and the guard (at the
/// daemon's factor) never flags. The 100 x 100 cloth runs 30 steps (it stopped at step 26
/// when a step could fail for a solver statistic).
#[test]
fn every_hard_case_completes_every_step_at_default_settings() {
    let cases: &[Case] = &[
        ("stiff_chain", 0.1, 40, &[]),
        ("stiff_chain", 1.0 / 16.0, 64, &[]),
        ("stiff_chain", 0.5, 20, &[]),
        ("stiff_chain", 1.0, 10, &[]),
        ("stiff_cloth", 1.0 / 60.0, 180, &[]),
        ("stiff_cloth", 0.1, 30, &[]),
        ("stiff_cloth", 1.0, 5, &[]),
        ("dragged_cloth_on_floor", 1.0, 5, &[]),
        ("dragged_cloth", 1.0 / 60.0, 180, &[]),
        ("cloth", 1.0 / 60.0, 120, &[("cloth.ks", 1e5)]),
        ("dragged_cloth_on_floor", 1.0 / 60.0, 180, &[]),
        ("cloth_on_floor", 1.0 / 60.0, 60, &[]),
        ("mass_ratio_chain", 1.0 / 60.0, 120, &[]),
        ("mass_ratio_chain", 0.1, 30, &[]),
        ("vortex", 1.0 / 60.0, 120, &[]),
        ("vortex", 0.1, 30, &[]),
        ("large_cloth", 1.0 / 60.0, 30, &[]),
        // Every stiffness at the largest value a parameter accepts.
        ("stiff_chain", 1.0, 10, &[("chain.ks", MAX_STIFFNESS)]),
        (
            "stiff_chain",
            1.0 / 60.0,
            60,
            &[("chain.ks", MAX_STIFFNESS)],
        ),
        ("cloth", 1.0 / 60.0, 60, &[("cloth.ks", MAX_STIFFNESS)]),
        (
            "dragged_cloth",
            1.0 / 60.0,
            60,
            &[("mouse.stiffness", MAX_MOUSE_STIFFNESS), ("cloth.ks", 1e5)],
        ),
        ("mass_ratio_chain", 1.0, 10, &[("chain.ks", MAX_STIFFNESS)]),
    ];
    for &(name, h, steps, params) in cases {
        for method in IMPLICIT {
            let mut sim = hard(name, method, h);
            let values: Vec<(String, Value)> = params
                .iter()
                .map(|&(k, v)| (k.to_string(), Value::Float(v)))
                .collect();
            sim.set_params(&values).unwrap();
            let what = format!("{name} h = {h:.4} {method}");
            let r = run(&what, &mut sim, steps, |_, _| {});
            println!("{what}: {r}");
            assert_eq!(r.steps, steps);
        }
    }
}

/// No energy from nowhere: on the stiff chain and the stiff cloth (gravity, springs and their
/// damping; no wind, no user force, so no external work) at h = 1/60 and h = 0.1, no step of
/// backward Euler raises the mechanical energy (kinetic + spring + gravity), to 1e-9 of the
/// scene's m g L, and none of BDF2 by more than `BDF2_ENERGY_SLACK` of the energy's scale
/// (the rise past which it retakes a step as backward Euler); the energy never exceeds its
/// start.
#[test]
fn implicit_steps_never_raise_the_energy_of_the_stiff_chain_and_cloth() {
    for (name, length) in [("stiff_chain", 0.95), ("stiff_cloth", 23.0 * 0.04)] {
        for h in [1.0 / 60.0, 0.1] {
            for method in IMPLICIT {
                let mut sim = hard(name, method, h);
                let p = &sim.system.particles;
                let mass: f64 = p.mass.iter().sum();
                let rounding = 1e-9 * mass * 9.81 * length;
                // BDF2 may rise by its slack of the energy scale before it is retaken.
                let slack = if method == Method::Bdf2 {
                    BDF2_ENERGY_SLACK
                } else {
                    0.0
                };
                let e0 = sim.energy().total;
                let mut prev = e0;
                let mut scale = sim.system.energy_magnitude();
                let (mut worst, mut allowed_sum) = (f64::NEG_INFINITY, 0.0);
                let steps = (3.0 / h).round() as usize;
                let what = format!("{name} h = {h:.4} {method}");
                let r = run(&what, &mut sim, steps, |n, sim| {
                    let e = sim.energy().total;
                    let allowed = rounding + slack * scale;
                    worst = worst.max(e - prev);
                    allowed_sum += allowed;
                    assert!(
                        e <= prev + allowed,
                        "{name} h = {h} {method}, step {n}: energy rose {prev} -> {e} J"
                    );
                    prev = e;
                    scale = sim.system.energy_magnitude();
                });
                println!(
                    "{what}: largest rise in a step {worst:.3e} J (rounding {rounding:.1e}); {r}"
                );
                assert!(r.e_high <= e0 + rounding.max(slack * allowed_sum));
            }
        }
    }
}
