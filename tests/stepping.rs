//! What the stepping loop does and does not do (work counters), and determinism: the same
//! system stepped the same way gives the same bits, and switching integrators mid-run
//! leaves the state untouched.

mod common;

use common::{floor, named};
use particled::sim::force::{Drag, Force, Gravity, Radial, Springs, Targets, Wind};
use particled::sim::params::Value;
use particled::sim::system::NamedPlane;
use particled::sim::{Method, ParticleSystem, Particles, Settings, Simulation, Vec3};

/// A pinned particle with a chain of three hanging from it by damped springs, gravity and
/// drag; optionally a floor (y = 0.5) below and a wall (x = 0.7) beside it.
fn chain(planes: bool) -> ParticleSystem {
    let mut p = Particles::default();
    p.push(Vec3::new(0.0, 1.0, 0.0), Vec3::zeros(), 0.1, true);
    for i in 1..4 {
        let x = Vec3::new(0.2 * i as f64, 1.0 - 0.05 * i as f64, 0.0);
        p.push(x, Vec3::new(0.0, 0.0, 0.1 * i as f64), 0.1, false);
    }
    let springs = Springs {
        ks: 200.0,
        kd: 0.05,
        pairs: vec![[0, 1], [1, 2], [2, 3]],
        rest: vec![0.2; 3],
        edge_base: 0,
    };
    let forces = vec![
        named(
            "gravity",
            Force::Gravity(Gravity {
                g: -9.81 * Vec3::y(),
            }),
        ),
        named("chain", Force::Springs(springs)),
        named(
            "drag",
            Force::Drag(Drag {
                kd: 0.01,
                targets: Targets::All,
            }),
        ),
    ];
    let planes = if planes {
        let mut wall = floor(0.5, 1e-3);
        wall.name = "wall".into();
        wall.plane.point = Vec3::new(0.7, 0.0, 0.0);
        wall.plane.normal = -Vec3::x();
        let mut ground = floor(0.8, 1e-3);
        ground.plane.point = Vec3::new(0.0, 0.5, 0.0); // within reach of the chain's end
        vec![ground, wall]
    } else {
        Vec::<NamedPlane>::new()
    };
    ParticleSystem::new(p, forces, planes)
}

const FIXED_STEP: [(Method, u64); 5] = [
    (Method::Euler, 1),
    (Method::SymplecticEuler, 1),
    (Method::Midpoint, 2),
    (Method::Rk4, 4),
    (Method::ImplicitEuler, 1),
];

/// Implicit Euler evaluates once for its linearized first direction, once at the start
/// iterate and once at every point its line search tries (one per Newton iterate when no
/// trial is rejected); with `newton_max_iter = 1` it is the linearized step alone, one
/// derivEval. The explicit methods use one per stage.
#[test]
fn derive_count_per_step_is_the_stage_count() {
    for (method, stages) in FIXED_STEP {
        for newton_max_iter in [1, Settings::default().newton_max_iter] {
            let settings = Settings {
                newton_max_iter,
                ..Settings::default()
            };
            let mut sim = Simulation::new(chain(false), method, 1e-3, settings);
            for step in 0..50 {
                let before = sim.system.counters.derive;
                let r = sim.step().unwrap();
                let used = sim.system.counters.derive - before;
                let expect = if method.is_implicit() && newton_max_iter > 1 {
                    assert!(r.newton_iters >= 1, "{method}, step {step}");
                    // The start, the start iterate, and every line-search trial point.
                    (r.newton_iters + r.line_search_backtracks) as u64 + 2
                } else {
                    stages
                };
                assert_eq!(used, expect, "{method}, step {step}");
                assert_eq!(
                    r.deriv_evals as u64, used,
                    "{method}: report disagrees with counter"
                );
                assert_eq!(r.substeps, 1);
            }
        }
    }
}

/// One Jacobian assembly per Newton iterate (its linear solve), for implicit Euler only.
#[test]
fn only_the_implicit_integrator_assembles_jacobians_once_per_newton_iterate() {
    for method in Method::ALL {
        let mut sim = Simulation::new(chain(false), method, 1e-3, Settings::default());
        let mut expect = 0;
        for step in 1..=40u64 {
            let r = sim.step().unwrap();
            if method.is_implicit() {
                expect += r.newton_iters as u64;
            }
            assert_eq!(
                sim.system.counters.jacobians, expect,
                "{method}, step {step}"
            );
        }
    }
}

#[test]
fn contact_tests_happen_only_with_planes() {
    for method in Method::ALL {
        let mut sim = Simulation::new(chain(false), method, 1e-3, Settings::default());
        common::run(&mut sim, 100);
        assert_eq!(sim.system.counters.contact_tests, 0, "{method}: no planes");
        // With two planes: every particle (pinned ones included) against each, every step.
        let mut sim = Simulation::new(chain(true), method, 1e-3, Settings::default());
        common::run(&mut sim, 100);
        assert_eq!(
            sim.system.counters.contact_tests,
            2 * 4 * 100,
            "{method}: two planes"
        );
    }
}

#[test]
fn dopri5_reuses_its_last_stage_between_steps() {
    let mut sim = Simulation::new(chain(false), Method::Dopri5, 0.01, Settings::default());
    for step in 0..30 {
        let before = sim.system.counters.derive;
        let r = sim.step().unwrap();
        let used = sim.system.counters.derive - before;
        assert_eq!(
            r.deriv_evals as u64, used,
            "step {step}: report disagrees with counter"
        );
        assert_eq!(sim.system.counters.jacobians, 0);
        // Six stages per attempted substep; the first step adds the initial derivative and
        // the starting-step estimate, later ones start from the last stage of the one before.
        let tries = (r.substeps + r.rejected) as u64;
        let extra = if step == 0 { 2 } else { 0 };
        assert_eq!(used, 6 * tries + extra, "step {step}: {r:?}");
    }
    // A parameter change restarts the controller: the first stage is evaluated again.
    sim.set_params(&[("drag.kd".into(), Value::Float(0.02))])
        .unwrap();
    let before = sim.system.counters.derive;
    let r = sim.step().unwrap();
    let used = sim.system.counters.derive - before;
    assert_eq!(used, 6 * (r.substeps + r.rejected) as u64 + 1, "{r:?}");
}

/// Everything at once: springs, drag, a time-dependent wind, a vortex, planes and a mouse
/// spring, so that every code path a step can take is in the comparison.
fn busy() -> Simulation {
    let mut sys = chain(true);
    sys.add_force(named(
        "wind",
        Force::Wind(Wind {
            k: 0.02,
            velocity: Vec3::new(1.0, 0.0, 0.5),
            gust: Vec3::new(0.5, 0.2, 0.0),
            frequency: 1.3,
            targets: Targets::All,
        }),
    ));
    sys.add_force(named(
        "vortex",
        Force::Radial(Radial {
            center: Vec3::new(0.3, 0.5, 0.0),
            axis: Vec3::y(),
            attract: 0.1,
            swirl: 0.3,
            softening: 0.1,
            targets: Targets::Some(vec![2, 3]),
        }),
    ));
    let mut sim = Simulation::new(sys, Method::Euler, 2e-3, Settings::default());
    sim.set_drag("hand", 3, [0.5, 0.3, 0.2], 50.0, 0.7, Some("client"))
        .unwrap();
    sim
}

fn bits(sim: &Simulation) -> Vec<u64> {
    sim.x()
        .iter()
        .chain(sim.v())
        .flat_map(|p| p.iter().map(|c| c.to_bits()).collect::<Vec<_>>())
        .collect()
}

#[test]
fn identical_simulations_give_identical_bits() {
    for method in Method::ALL {
        let (mut a, mut b) = (busy(), busy());
        a.set_method(method);
        b.set_method(method);
        let mut contacts = 0;
        for step in 0..500 {
            contacts += a.step().unwrap().contacts;
            b.step().unwrap();
            assert_eq!(bits(&a), bits(&b), "{method}: diverged at step {step}");
        }
        assert!(contacts > 0, "{method}: the run never touched a plane");
        assert_eq!(a.time().to_bits(), b.time().to_bits());
        assert_ne!(bits(&a), bits(&busy()), "{method}: nothing moved");
        // A clone taken mid-run continues exactly as the original does.
        let mut c = a.clone();
        for _ in 0..200 {
            a.step().unwrap();
            c.step().unwrap();
        }
        assert_eq!(bits(&a), bits(&c), "{method}: clone diverged");
    }
}

#[test]
fn switching_integrator_mid_run_keeps_the_state() {
    for from in Method::ALL {
        for to in Method::ALL {
            let mut sim = busy();
            sim.set_method(from);
            common::run(&mut sim, 150);
            let (state, t) = (bits(&sim), sim.time());
            sim.set_method(to);
            assert_eq!(sim.method(), to);
            assert_eq!(
                bits(&sim),
                state,
                "{from} -> {to}: the switch moved the state"
            );
            assert_eq!(sim.time(), t);
            if from == to {
                continue; // a no-op: Dopri5 keeps its step size and last stage
            }
            // From here on it is exactly a fresh run of `to` from the same state, on the
            // same clock (the fresh one's would count its ticks from t, not from 0).
            let mut fresh = Simulation::new(sim.system.clone(), to, sim.dt(), sim.settings);
            let v3 = |s: &[Vec3]| s.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>();
            fresh.restore_clock(sim.clock(), &v3(sim.x()), &v3(sim.v()));
            for step in 0..100 {
                sim.step().unwrap();
                fresh.step().unwrap();
                assert_eq!(
                    bits(&sim),
                    bits(&fresh),
                    "{from} -> {to}: step {step} after"
                );
            }
        }
    }
}
