//! The blow-up guard: explosions are caught by their energy growth long before any NaN, and
//! stable runs of the shipped scenes (with external work from pulls and wind) never trip it.

use particled::headless::load_scene;
use particled::sim::guard::{Blowup, Guard};
use particled::sim::params::Value;
use particled::sim::{Method, Scene};
use std::path::Path;

fn scene(name: &str) -> Scene {
    load_scene(&Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenes/{name}.toml")))
        .unwrap()
}

const FACTOR: f64 = 100.0;

#[test]
fn an_explicit_integrator_past_its_limit_is_caught_before_any_nan() {
    // particle_on_line with k = 1e6 and a large pull: w = 1000 rad/s, and every explicit
    // method is far past its limit at h = 1/60.
    for method in [
        Method::Euler,
        Method::SymplecticEuler,
        Method::Midpoint,
        Method::Rk4,
    ] {
        let mut sim = scene("particle_on_line").build_with(Some(method), Some(1.0 / 60.0));
        sim.set_params(&[
            ("penalty.k".into(), Value::Float(1e6)),
            ("pull.force".into(), Value::Vec3([0.0, 1e3, 0.0])),
        ])
        .unwrap();
        let mut guard = Guard::new(&sim, FACTOR);
        let mut caught = None;
        for _ in 0..10_000 {
            sim.step().unwrap();
            if let Err(b) = guard.check(&sim, sim.dt()) {
                caught = Some(b);
                break;
            }
        }
        match caught {
            Some(Blowup::EnergyGrowth { tick, energy, .. }) => {
                assert!(energy.is_finite() && energy < 1e12, "{method}: {energy}");
                assert!(tick < 100, "{method}: caught only at tick {tick}");
            }
            other => panic!("{method}: {other:?}"),
        }
        assert_eq!(guard.history().len().min(16), guard.history().len());
    }
}

#[test]
fn implicit_euler_on_the_same_case_stays_within_f_over_k_and_never_trips() {
    let mut sim =
        scene("particle_on_line").build_with(Some(Method::ImplicitEuler), Some(1.0 / 60.0));
    let (k, f) = (1e6, 1e3);
    sim.set_params(&[
        ("penalty.k".into(), Value::Float(k)),
        ("pull.force".into(), Value::Vec3([0.0, f, 0.0])),
    ])
    .unwrap();
    let mut guard = Guard::new(&sim, FACTOR);
    for _ in 0..600 {
        sim.step().unwrap();
        guard.check(&sim, sim.dt()).unwrap();
        assert!(sim.x()[0].y.abs() <= 1.1 * f / k, "y = {}", sim.x()[0].y);
    }
}

#[test]
fn stable_runs_of_the_shipped_scenes_never_trip_the_guard() {
    use Method::*;
    let cases: [(&str, &[Method], Option<f64>); 7] = [
        (
            "particle_on_line",
            &[Euler, SymplecticEuler, Midpoint, Rk4, Dopri5, ImplicitEuler],
            None,
        ),
        (
            "bouncing",
            &[SymplecticEuler, Midpoint, Rk4, Dopri5, ImplicitEuler],
            None,
        ),
        ("chain", &[Dopri5, ImplicitEuler], None),
        ("chain", &[Rk4, Midpoint], Some(5e-4)),
        ("cloth", &[ImplicitEuler, Dopri5], None),
        (
            "oscillator",
            &[SymplecticEuler, Midpoint, Rk4, Dopri5, ImplicitEuler],
            None,
        ),
        (
            "rotation",
            &[SymplecticEuler, Midpoint, Rk4, Dopri5, ImplicitEuler],
            None,
        ),
    ];
    for (name, methods, dt) in cases {
        for &method in methods {
            let mut sim = scene(name).build_with(Some(method), dt);
            if name == "particle_on_line" {
                // External work: a pull that the guard must account for.
                sim.set_params(&[("pull.force".into(), Value::Vec3([3.0, 10.0, 0.0]))])
                    .unwrap();
            }
            let mut guard = Guard::new(&sim, FACTOR);
            let steps = (3.0 / sim.dt()).round() as usize;
            for _ in 0..steps {
                sim.step().unwrap();
                if let Err(b) = guard.check(&sim, sim.dt()) {
                    panic!("{name} with {method}: false alarm: {b}");
                }
            }
        }
    }
}

#[test]
fn explicit_euler_on_an_undamped_spring_grows_and_is_caught() {
    // Euler multiplies the oscillator's energy by (1 + h^2 w^2) a step at any h: at
    // h w = 0.1 that is 1% a step, past a factor of 100 within a few hundred steps. The
    // rotation scene is exactly linear (a unit penalty, w = 1).
    let mut sim = scene("rotation").build_with(Some(Method::Euler), Some(0.1));
    let mut guard = Guard::new(&sim, FACTOR);
    let mut tick = None;
    for _ in 0..5000 {
        sim.step().unwrap();
        if guard.check(&sim, sim.dt()).is_err() {
            tick = Some(sim.tick());
            break;
        }
    }
    // The excess passes 100 times the starting energy when E_n / E_0 = 1.01^n > 101,
    // first at n = 464.
    assert_eq!(tick, Some(464));
}
