//! The projection onto the constraints after every step: every constrained scene of
//! config/scenes holds its hard constraints to 1e-6 m under every integrator at its own step,
//! unless its `run.cannot_hold` names that integrator (and then the guard stops the run); a
//! 2 m pendulum rod keeps its length under every integrator; the projection's moves are
//! the known ones (along a bead's radius, mass-weighted along a rod), never leave a
//! redundant set worse, and add no energy to a passive scene.

use crate::{parse, shipped};
use particled::headless::load_scene;
use particled::sim::constraint::{Constraint, Distance, NamedConstraint, OnCircle};
use particled::sim::guard::Guard;
use particled::sim::params::Value;
use particled::sim::{Method, ParticleSystem, Particles, Scene, Simulation, Vec3};
use std::path::Path;

/// Every scene of config/scenes with constraints.
fn constrained_scenes() -> Vec<Scene> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes");
    let mut paths: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    paths.sort();
    paths
        .iter()
        .map(|p| load_scene(p).unwrap_or_else(|e| panic!("{e}")))
        .filter(|s| !s.system().constraints().is_empty())
        .collect()
}

/// How long a scene is run: the bead's explicit Euler takes 13 s to be stopped; the cloth's
/// implicit and adaptive steps are the dearest.
fn horizon(scene: &Scene) -> f64 {
    match scene.name.as_str() {
        "bead_on_wire" => 20.0,
        "cloth_xpbd" => 2.0,
        _ => 5.0,
    }
}

/// The scene under `method` at its own step, pulled where it has a pull to pull with.
fn build(scene: &Scene, method: Method) -> Simulation {
    let mut sim = scene.build_with(Some(method), None);
    if sim.get_param("pull.force").is_ok() {
        sim.set_params(&[("pull.force".into(), Value::Vec3([60.0, 80.0, 0.0]))])
            .unwrap();
    }
    sim
}

#[test]
fn every_constrained_scene_holds_under_every_integrator_it_does_not_flag() {
    let scenes = constrained_scenes();
    let names: Vec<&str> = scenes.iter().map(|s| s.name.as_str()).collect();
    for expected in [
        "bead_on_wire",
        "cloth_xpbd",
        "particle_on_line_constrained",
        "particle_on_line_xpbd",
        "rod_chain",
    ] {
        assert!(names.contains(&expected), "{expected} in {names:?}");
    }
    for scene in &scenes {
        let steps = (horizon(scene) / scene.dt).round() as u64;
        for method in Method::EVERY {
            let mut sim = build(scene, method);
            let flagged = scene.cannot_hold.iter().any(|(m, _)| *m == method);
            assert_eq!(
                sim.warning().is_some(),
                flagged,
                "{} with {method}: {:?}",
                scene.name,
                sim.warning()
            );
            if flagged {
                // The guard as the daemon and `simulate` run it stops the run.
                let mut guard = Guard::new(&sim, 100.0);
                let caught = (0..steps).find_map(|_| {
                    sim.step().unwrap();
                    guard.check(&sim, sim.dt()).err().map(|b| (sim.tick(), b))
                });
                let (tick, blowup) = caught.unwrap_or_else(|| {
                    panic!(
                        "{} lists {method} in run.cannot_hold, but it ran {steps} steps",
                        scene.name
                    )
                });
                println!(
                    "{} with {method} (flagged): stopped at tick {tick}: {blowup}",
                    scene.name
                );
                continue;
            }
            // A guard that a correct passive run never trips.
            let mut guard = Guard::new(&sim, 2.0);
            let mut worst = 0.0f64;
            let mut unprojected = 0.0f64;
            for i in 0..steps {
                let report = sim
                    .step()
                    .unwrap_or_else(|e| panic!("{} {method} step {i}: {e}", scene.name));
                if let Err(b) = guard.check(&sim, sim.dt()) {
                    panic!("{} with {method}: step {i}: {b}", scene.name);
                }
                assert!(
                    !report.drift.short,
                    "{} with {method}: step {i}: the projection fell short: {:?}",
                    scene.name, report.drift
                );
                worst = worst.max(report.drift.max);
                unprojected = unprojected.max(report.drift.unprojected);
            }
            println!(
                "{} with {method}: largest |C| {worst:.2e} m ({unprojected:.2e} m before the \
                 projection) over {steps} steps",
                scene.name
            );
            assert!(
                worst <= 1e-6,
                "{} with {method}: |C| reached {worst:e} m",
                scene.name
            );
        }
    }
}

#[test]
fn choosing_a_flagged_integrator_warns_with_what_goes_wrong_and_what_holds() {
    let scene = shipped("rod_chain");
    let mut sim = scene.build();
    assert_eq!(sim.method(), Method::Dopri5);
    assert_eq!(sim.warning(), None);
    sim.set_params(&[("integrator".into(), Value::Str("rk4".into()))])
        .unwrap();
    let warning = sim.warning().expect("rk4 is flagged");
    println!("{warning}");
    assert!(warning.starts_with("rk4 cannot hold this scene at dt = 0.01666"));
    assert!(warning.contains("it blows up as the free end whips round"));
    assert!(
        warning.contains("symplectic_euler, dopri5, dop853, implicit_euler, bdf2, xpbd hold it")
    );
    // The scene measured its own step: at a shorter one nothing is claimed.
    sim.set_dt(1e-3).unwrap();
    assert_eq!(sim.warning(), None);
    // What the scene file may say is checked.
    let base = "name = \"s\"\n[run]\nintegrator = \"rk4\"\n[run.cannot_hold]\n";
    for (entry, field, reason) in [
        (
            "leapfrog = \"x\"",
            "run.cannot_hold.leapfrog",
            "unknown integrator",
        ),
        (
            "rk4 = \"x\"",
            "run.cannot_hold.rk4",
            "the scene's own integrator",
        ),
        (
            "euler = \" \"",
            "run.cannot_hold.euler",
            "must say what goes wrong",
        ),
    ] {
        let text = format!("{base}{entry}\n[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\n");
        let err = Scene::parse(&text, "s.toml").expect_err(entry);
        assert_eq!(err.field, field, "{err}");
        assert!(err.reason.contains(reason), "{err}");
    }
    let text = "name = \"s\"\n[run]\nconstraints = { project_tol = 0.5 }\n\
                [[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\n";
    let err = Scene::parse(text, "s.toml").expect_err("a tolerance of one half");
    assert_eq!(err.field, "run.constraints.project_tol", "{err}");
}

/// A pendulum: a pinned pivot and a 1 kg bob on a 2 m rod, released 1 rad from the bottom,
/// at 60 Hz, with the projection `project`.
fn pendulum(method: Method, project: bool) -> Simulation {
    let (s, c) = 1.0f64.sin_cos();
    parse(&format!(
        "name = \"pendulum\"\n[run]\nintegrator = \"{method}\"\ndt = 0.016666666666666666\n\
         constraints = {{ project = {project} }}\n\
         [[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\npinned = true\n\
         [[particles]]\nx = [{}, {}, 0.0]\nmass = 1.0\n\
         [constraints.rod]\ntype = \"distance\"\nparticles = [0, 1]\nlength = 2.0\n\
         [forces.gravity]\ntype = \"gravity\"\ng = [0.0, -9.81, 0.0]\n",
        2.0 * s,
        -2.0 * c
    ))
    .build()
}

/// The largest |length - 2| over `seconds` of the pendulum, and its energies after every
/// step.
fn swing(sim: &mut Simulation, seconds: f64) -> (f64, Vec<f64>) {
    let mut worst = 0.0f64;
    let mut energy = Vec::new();
    for _ in 0..(seconds / sim.dt()).round() as usize {
        sim.step().unwrap();
        let x = sim.x();
        worst = worst.max(((x[1] - x[0]).norm() - 2.0).abs());
        energy.push(sim.energy().total);
    }
    (worst, energy)
}

#[test]
fn a_2_m_pendulum_rod_keeps_its_length_under_every_integrator() {
    // Witkin's feedback alone, measured: symplectic Euler 7.6e-3 m, rk4 4.3e-6 m over 10 s.
    for (method, at_least) in [(Method::SymplecticEuler, 1e-3), (Method::Rk4, 1e-6)] {
        let (off, _) = swing(&mut pendulum(method, false), 10.0);
        println!("{method} without the projection: the rod is off by up to {off:.2e} m");
        assert!(off > at_least, "{method}: {off:e}");
    }
    // With it: within the tolerance, 1e-9 of the length, whatever the integrator (explicit
    // Euler gains energy all the while, but its rod holds).
    for method in Method::EVERY {
        let mut sim = pendulum(method, true);
        let (off, _) = swing(&mut sim, 10.0);
        println!("{method}: the rod is off by up to {off:.2e} m");
        assert!(off <= 2e-9 * (1.0 + 1e-6), "{method}: {off:e} m");
        assert_eq!(sim.x()[0], Vec3::zeros(), "{method}: the pivot moved");
    }
}

#[test]
fn with_the_projection_passive_constrained_scenes_gain_no_energy() {
    // The swing's energy: m g L (1 - cos 1).
    let swing_energy = 9.81 * 2.0 * (1.0 - 1.0f64.cos());
    for method in [
        Method::SymplecticEuler,
        Method::Rk4,
        Method::Dopri5,
        Method::ImplicitEuler,
        Method::Bdf2,
        Method::Xpbd,
    ] {
        let mut sim = pendulum(method, true);
        let e0 = sim.energy().total;
        let (_, energy) = swing(&mut sim, 60.0);
        let rise = |part: &[f64]| part.iter().fold(f64::NEG_INFINITY, |m, e| m.max(e - e0));
        let third = energy.len() / 3;
        let (first, last) = (rise(&energy[..third]), rise(&energy[2 * third..]));
        println!(
            "{method}: largest E - E0 over the first 20 s {:.2e}, the last 20 s {:.2e} of the \
             swing's energy",
            first / swing_energy,
            last / swing_energy
        );
        match method {
            // Dissipative: never above the start (to rounding).
            Method::ImplicitEuler | Method::Bdf2 | Method::Xpbd => {
                assert!(
                    first.max(last) <= 1e-12 * e0.abs(),
                    "{method}: {first:e} {last:e}"
                )
            }
            // Symplectic with the projection (RATTLE): an error that oscillates and does not
            // grow (measured 1.8 % of the swing's energy, 1.3 % without growth between the
            // first and last thirds; 5 % and growing without the projection).
            Method::SymplecticEuler => {
                assert!(last <= 0.03 * swing_energy, "{last:e}");
                assert!(
                    last <= 1.1 * first.max(0.0) + 1e-3 * swing_energy,
                    "{first:e} {last:e}"
                );
            }
            // High order: the integrator's own error.
            _ => assert!(last <= 1e-4 * swing_energy, "{method}: {last:e}"),
        }
    }
    // The rod chain released from horizontal under the integrators that hold it: its
    // energy (0 at the start) never rises above the start by more than the adaptive
    // integrators' tolerance.
    let scene = shipped("rod_chain");
    for (method, slack) in [
        (Method::SymplecticEuler, 0.0),
        (Method::ImplicitEuler, 0.0),
        (Method::Bdf2, 0.0),
        (Method::Xpbd, 0.0),
        (Method::Dopri5, 1e-8),
    ] {
        let mut sim = scene.build_with(Some(method), None);
        let mut highest = f64::NEG_INFINITY;
        for _ in 0..300 {
            sim.step().unwrap();
            highest = highest.max(sim.energy().total);
        }
        println!("rod_chain {method}: highest energy over 5 s {highest:.2e} J");
        assert!(highest <= slack, "{method}: {highest:e} J");
    }
}

/// One particle of mass 0.5 on a circle of radius 1 about the origin in the x-y plane.
fn bead_system(x: Vec3, v: Vec3) -> ParticleSystem {
    let mut p = Particles::default();
    p.push(x, v, 0.5, false);
    let mut sys = ParticleSystem::new(p, vec![], vec![]);
    sys.set_constraints(vec![NamedConstraint::hard(
        "wire",
        Constraint::OnCircle(OnCircle {
            particle: 0,
            center: Vec3::zeros(),
            normal: Vec3::z(),
            radius: 1.0,
        }),
    )])
    .unwrap();
    sys
}

#[test]
fn a_bead_is_moved_back_along_its_radius_with_a_tangent_velocity() {
    // 1.2 m out and 0.1 m off the plane, moving partly outwards: the projection from a step
    // that started at the same point puts it on the circle along the radius
    // (x / |P x|, z = 0), and its velocity is the tangential part alone.
    let x = Vec3::new(0.96, 0.72, 0.1);
    let v = Vec3::new(1.0, 2.0, -0.3);
    let mut sys = bead_system(x, v);
    let h = 1.0 / 60.0;
    let (mut xs, mut vs) = (vec![x], vec![v]);
    let w = sys.particles.inv_mass.clone();
    let drift = sys
        .constraints_mut()
        .stabilize(0.0, h, &[x], &mut xs, &mut vs, &w);
    let radial = Vec3::new(0.8, 0.6, 0.0);
    println!("{drift:?}");
    assert!((xs[0] - radial).norm() < 1e-12, "{:?}", xs[0]);
    // Tangent: (-0.6, 0.8, 0); v's part along it is 1.0, the rest goes.
    let tangent = Vec3::new(-0.6, 0.8, 0.0);
    assert!(
        (vs[0] - tangent * v.dot(&tangent)).norm() < 1e-12,
        "{:?}",
        vs[0]
    );
    assert!((drift.unprojected - 0.2).abs() < 1e-12, "{drift:?}");
    assert!(
        drift.max <= 1e-9 && drift.moved && !drift.short,
        "{drift:?}"
    );
    assert!(drift.passes >= 1 && drift.cg_iters >= 2, "{drift:?}");
    // Already on the circle and moving along it: nothing to do, nothing moved.
    let mut sys = bead_system(radial, tangent);
    let (mut xs, mut vs) = (vec![radial], vec![tangent]);
    let drift = sys
        .constraints_mut()
        .stabilize(0.0, h, &[radial], &mut xs, &mut vs, &w);
    assert_eq!((xs[0], vs[0]), (radial, tangent));
    assert!(
        !drift.moved && drift.passes == 0 && drift.cg_iters == 0,
        "{drift:?}"
    );
}

#[test]
fn a_rod_is_projected_in_proportion_to_the_inverse_masses() {
    // Masses 1 and 3 kg, 1.3 m apart on a 1 m rod, at rest: the projection moves them
    // towards each other by w_a / (w_a + w_b) * 0.3 = 0.225 m and 0.075 m, along the rod,
    // keeping the centre of mass; their velocities stay zero.
    let mut p = Particles::default();
    p.push(Vec3::new(0.0, 0.0, 0.0), Vec3::zeros(), 1.0, false);
    p.push(Vec3::new(1.2, 0.5, 0.0), Vec3::zeros(), 3.0, false);
    let mut sys = ParticleSystem::new(p, vec![], vec![]);
    sys.set_constraints(vec![NamedConstraint::hard(
        "rod",
        Constraint::Distance(Distance {
            particles: [0, 1],
            length: 1.0,
        }),
    )])
    .unwrap();
    let x0 = sys.particles.x.clone();
    let (mut x, mut v) = (x0.clone(), vec![Vec3::zeros(); 2]);
    let w = sys.particles.inv_mass.clone();
    let drift = sys
        .constraints_mut()
        .stabilize(0.0, 1.0 / 60.0, &x0, &mut x, &mut v, &w);
    let u = Vec3::new(1.2, 0.5, 0.0) / 1.3;
    assert!((x[0] - 0.225 * u).norm() < 1e-12, "{:?}", x[0]);
    assert!((x[1] - (x0[1] - 0.075 * u)).norm() < 1e-12, "{:?}", x[1]);
    let com = |x: &[Vec3]| (x[0] + 3.0 * x[1]) / 4.0;
    assert!((com(&x) - com(&x0)).norm() < 1e-12);
    // The move came with the velocity that makes it (SHAKE), and that velocity is along
    // the rod, so the velocity projection takes it away again.
    assert!(v[0].norm() < 1e-12 && v[1].norm() < 1e-12, "{v:?}");
    assert!(drift.max < 1e-12, "{drift:?}");
}

#[test]
fn the_projection_never_leaves_a_redundant_cloth_worse() {
    // cloth_xpbd.toml with hard rods: with its shear links a 16 x 16 grid has 930 rods on
    // 762 degrees of freedom, so J W J^T is singular and the projection's solve cannot
    // converge. The projection then leaves the state as XPBD made it, marks the step, and
    // never moves it further from the constraints; the run goes on untroubled.
    let text = include_str!("../../config/scenes/cloth_xpbd.toml")
        .replace("alpha = 0.002 ", "alpha = 0.0 ");
    let mut sim = parse(&text).build();
    let rods = &sim.system.constraints().list()[0];
    assert_eq!((rods.constraint.rows(), rods.alpha), (930, 0.0));
    let mut guard = Guard::new(&sim, 2.0);
    let mut short = 0;
    for i in 0..60 {
        let report = sim.step().unwrap();
        guard
            .check(&sim, sim.dt())
            .unwrap_or_else(|b| panic!("step {i}: {b}"));
        let d = report.drift;
        assert!(d.max <= d.unprojected, "step {i}: {d:?}");
        short += u32::from(d.short);
        assert_eq!(report.constraint_degraded, d.short);
    }
    println!("hard cloth: {short} of 60 steps left short by the projection");
    assert!(short > 0);
}
