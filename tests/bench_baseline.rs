//! The baseline (`bench::baseline`) against particled's `rk4` and `symplectic_euler` on every
//! scene of the bench suite: bit for bit at every step where the baseline sums in particled's
//! order (every suite scene does), at the step the bench times them at (`cost_dt`, inside
//! both methods' stability limits) and at the scene's own dt (where the explicit methods
//! may blow up: then both must). Pinned particles stay where they are.

use particled::bench::baseline::Baseline;
use particled::bench::suite::{suite, BenchScene};
use particled::sim::{Method, Simulation};

/// Most steps compared per scene, method and step.
const MAX_STEPS: usize = 2000;

fn flat(sim: &Simulation) -> (Vec<f64>, Vec<f64>) {
    let f = |s: &[particled::sim::Vec3]| s.iter().flat_map(|q| [q.x, q.y, q.z]).collect();
    (f(sim.x()), f(sim.v()))
}

/// The number of components whose bits differ; both non-finite counts as agreement (an
/// explicit step past its stability limit blows up in both), one alone fails.
fn differing(ours: &[f64], theirs: &[f64]) -> usize {
    assert_eq!(ours.len(), theirs.len());
    ours.iter()
        .zip(theirs)
        .filter(|(&a, &b)| {
            if !a.is_finite() || !b.is_finite() {
                assert!(!a.is_finite() && !b.is_finite(), "one blew up: {a} vs {b}");
                return false;
            }
            a.to_bits() != b.to_bits() && a != b
        })
        .count()
}

/// Steps particled and the baseline side by side at `h`; returns whether the run stayed finite.
fn compare(bs: &BenchScene, baseline: &Baseline, method: Method, h: f64) -> bool {
    let mut sim = bs.scene.build_with(Some(method), Some(h));
    let mut fl = baseline.clone();
    let (x0, _) = flat(&sim);
    let steps = ((bs.duration / h).round() as usize).min(MAX_STEPS);
    for step in 0..steps {
        sim.step().unwrap();
        match method {
            Method::Rk4 => fl.rk4(h),
            Method::SymplecticEuler => fl.symplectic_euler(h),
            other => unreachable!("{other}"),
        }
        let (x, v) = flat(&sim);
        let bad = differing(fl.x.as_flattened(), &x) + differing(fl.v.as_flattened(), &v);
        assert_eq!(bad, 0, "{} {method} h = {h} step {step}", bs.name);
        assert_eq!(fl.t.to_bits(), sim.time().to_bits());
    }
    let finite = fl.x.iter().chain(&fl.v).flatten().all(|c| c.is_finite());
    if finite {
        for (i, _) in fl.pinned().iter().enumerate().filter(|(_, &p)| p) {
            assert_eq!(fl.x[i], x0[3 * i..3 * i + 3], "{} pinned {i}", bs.name);
            assert_eq!(fl.v[i], [0.0; 3], "{} pinned {i}", bs.name);
        }
    }
    finite
}

#[test]
fn the_baseline_is_particled_bit_for_bit_on_every_suite_scene() {
    let scenes = suite(true);
    assert_eq!(scenes.len(), 6);
    for bs in &scenes {
        let baseline = Baseline::new(bs.scene.system())
            .unwrap_or_else(|why| panic!("{}: no baseline: {why}", bs.name));
        assert!(
            baseline.bitwise(),
            "{}: the baseline's order differs",
            bs.name
        );
        assert_eq!(baseline.len(), bs.scene.system().len());
        for method in [Method::Rk4, Method::SymplecticEuler] {
            assert!(
                compare(bs, &baseline, method, bs.cost_dt),
                "{} {method} is not stable at cost_dt = {}",
                bs.name,
                bs.cost_dt
            );
            compare(bs, &baseline, method, bs.scene.dt);
        }
    }
}

#[test]
fn the_baseline_bounces_off_the_planes_as_particled() {
    let bs = suite(true)
        .into_iter()
        .find(|s| s.name == "bouncing")
        .unwrap();
    let mut baseline = Baseline::new(bs.scene.system()).unwrap();
    let h = bs.cost_dt;
    // Falling from 1 m, the first particle reaches the baseline at t = 0.45 s: after that its
    // vertical velocity must have turned upward at least once.
    let mut rose = false;
    let mut below = false;
    for _ in 0..(bs.duration / h) as usize {
        let vy = baseline.v[0][1];
        baseline.symplectic_euler(h);
        rose |= vy < 0.0 && baseline.v[0][1] > 0.0;
        below |= baseline.x[0][1] < -1e-6;
    }
    assert!(rose, "particle 0 never bounced");
    assert!(!below, "particle 0 went through the baseline");
    baseline.reset();
    assert_eq!(baseline.t, 0.0);
    assert_eq!(baseline.x[0], [0.0, 1.0, 0.0]);
}

#[test]
fn the_baseline_refuses_what_it_does_not_model() {
    let text = r#"
        name = "radial"
        [run]
        integrator = "rk4"
        dt = 0.001
        [[particles]]
        x = [1.0, 0.0, 0.0]
        mass = 1.0
        [forces.well]
        type = "radial"
        center = [0.0, 0.0, 0.0]
        attract = 1.0
    "#;
    let scene = particled::sim::Scene::parse(text, "radial.toml").unwrap();
    let why = Baseline::new(scene.system()).unwrap_err();
    assert!(why.contains("radial"), "{why}");
}
