//! The blow-up guard: stable runs of the shipped scenes (with external work from pulls and
//! wind) never trip it, and explicit Euler's growth on an undamped spring is caught at the
//! step its energy passes the allowance. (Explosions past the step limits, caught before any
//! NaN, are in tests/hard_cases.rs.)

use particled::headless::load_scene;
use particled::sim::guard::Guard;
use particled::sim::params::Value;
use particled::sim::{Method, Scene};
use std::path::Path;

fn scene(name: &str) -> Scene {
    load_scene(&Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenes/{name}.toml")))
        .unwrap()
}

const FACTOR: f64 = 100.0;

#[test]
fn stable_runs_of_the_shipped_scenes_never_trip_the_guard() {
    use Method::*;
    let cases: [(&str, &[Method], Option<f64>); 7] = [
        (
            "particle_on_line",
            &[
                Euler,
                SymplecticEuler,
                Midpoint,
                Rk4,
                Dopri5,
                ImplicitEuler,
                Bdf2,
            ],
            None,
        ),
        (
            "bouncing",
            &[SymplecticEuler, Midpoint, Rk4, Dopri5, ImplicitEuler, Bdf2],
            None,
        ),
        ("chain", &[Dopri5, ImplicitEuler, Bdf2], None),
        ("chain", &[Rk4, Midpoint], Some(5e-4)),
        ("cloth", &[ImplicitEuler, Bdf2, Dopri5], None),
        (
            "oscillator",
            &[SymplecticEuler, Midpoint, Rk4, Dopri5, ImplicitEuler, Bdf2],
            None,
        ),
        (
            "rotation",
            &[SymplecticEuler, Midpoint, Rk4, Dopri5, ImplicitEuler, Bdf2],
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
