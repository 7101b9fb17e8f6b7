//! A step that cannot be taken is reported, and leaves the state exactly as it was.

use particled::headless::load_scene;
use particled::sim::guard::Guard;
use particled::sim::params::Value;
use particled::sim::{Method, StepError};
use std::path::Path;

fn scene(name: &str) -> particled::sim::Scene {
    load_scene(&Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenes/{name}.toml")))
        .unwrap()
}

/// An implicit step never fails for a solver statistic: with CG capped at 2 iterations per
/// solve (against the hundreds a cloth step needs) every step still completes, marked
/// unconverged, with a finite state the blow-up guard does not flag; with the cap lifted the
/// next step converges again.
#[test]
fn a_cg_cap_degrades_the_step_but_never_fails_it() {
    let mut sim = scene("cloth").build();
    for _ in 0..5 {
        sim.step().unwrap();
    }
    sim.set_params(&[
        ("integrator.cg_max_iter".into(), Value::Int(2)),
        ("integrator.cg_tol".into(), Value::Float(1e-14)),
    ])
    .unwrap();
    let mut guard = Guard::new(&sim, 100.0);
    let tick = sim.tick();
    for n in 1..=30 {
        let r = sim
            .step()
            .unwrap_or_else(|e| panic!("step {n} failed: {e}"));
        assert!(
            !r.converged,
            "step {n}: converged with 2 CG iterations a solve"
        );
        assert!(r.cg_iters <= 2 * r.newton_iters, "step {n}: {r:?}");
        if let Err(b) = guard.check(&sim, sim.dt()) {
            panic!("step {n}: flagged: {b}");
        }
    }
    assert_eq!(sim.tick(), tick + 30);
    // With the cap lifted the iteration converges again.
    sim.set_params(&[("integrator.cg_max_iter".into(), Value::Int(1000))])
        .unwrap();
    let r = sim.step().unwrap();
    assert!(r.converged, "{r:?}");
}

#[test]
fn adaptive_substep_limit_is_an_error_and_changes_nothing() {
    let mut sim = scene("chain").build_with(Some(Method::Dopri5), Some(0.05));
    sim.settings.max_substeps = 5;
    sim.settings.rtol = 1e-10;
    sim.settings.atol = 1e-10;
    let (x, v) = (sim.x().to_vec(), sim.v().to_vec());
    let err = sim.step().unwrap_err();
    assert_eq!(err, StepError::TooManySubsteps { limit: 5 });
    assert_eq!(sim.x(), &x[..]);
    assert_eq!(sim.v(), &v[..]);
    assert_eq!(sim.tick(), 0);
}

#[test]
fn parameter_sets_are_all_or_nothing() {
    let mut sim = scene("particle_on_line").build();
    let before = sim.params();
    let err = sim
        .set_params(&[
            ("penalty.k".into(), Value::Float(5000.0)),
            ("penalty.kd".into(), Value::Float(-1.0)),
        ])
        .unwrap_err();
    assert!(err.to_string().contains("penalty.kd"), "{err}");
    assert_eq!(sim.params(), before);
    for (name, value, says) in [
        (
            "penalty.q",
            Value::Float(1.0),
            "unknown parameter 'penalty.q'",
        ),
        ("dt", Value::Float(0.0), "out of range"),
        ("dt", Value::Float(f64::NAN), "must be finite"),
        ("integrator", Value::Str("leapfrog".into()), "one of"),
        ("integrator", Value::Float(1.0), "takes a str"),
        (
            "pull.force",
            Value::Vec3([0.0, f64::INFINITY, 0.0]),
            "must be finite",
        ),
    ] {
        let err = sim.set_params(&[(name.into(), value)]).unwrap_err();
        assert!(err.to_string().contains(says), "{name}: {err}");
        assert_eq!(sim.params(), before);
    }
    sim.set_params(&[
        ("penalty.k".into(), Value::Float(5000.0)),
        ("integrator".into(), Value::Str("implicit_euler".into())),
        ("dt".into(), Value::Int(0)),
    ])
    .unwrap_err();
    assert_eq!(sim.params(), before);
    sim.set_params(&[
        ("penalty.k".into(), Value::Int(5000)),
        ("integrator".into(), Value::Str("implicit_euler".into())),
    ])
    .unwrap();
    assert_eq!(sim.get_param("penalty.k").unwrap(), Value::Float(5000.0));
    assert_eq!(sim.method(), Method::ImplicitEuler);
}
