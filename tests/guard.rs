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

/// Regression: the guard's external work counted a radial field's attraction (conservative,
/// already in the potential energy) as well as its swirl whenever swirl != 0.
///
/// One unit-mass particle in a field with attract = 1 N and swirl = 0.3 N about z
/// (softening 0.1 m), starting at (1, 0, 0) m with 0.8 m/s along y. The swirl pushes it
/// along its orbit, so it spirals out: the swirl does positive work and the attraction's
/// potential rises. Measured over 5 s of RK4 at h = 1e-3 s:
/// - W_swirl: the swirl's power f_swirl . v, integrated by the trapezoid rule over the
///   ticks (computed here, not by the guard);
/// - the guard's external work must match W_swirl within 1e-3 of |W_swirl| (its estimate
///   f(t1) . (x1 - x0) per step is first order in h; measured: 7e-5 relative);
/// - the energy balance E(T) - E(0) = W_swirl holds to 1e-5 relative (the swirl is the
///   only non-conservative force; measured: 1e-7);
/// - the old count, W_swirl - (U(T) - U(0)), is off by the potential's rise (0.97 J of
///   W_swirl = 1.75 J), which must be more than 100 times the guard's tolerance.
#[test]
fn external_work_of_a_swirling_attractor_is_the_swirls_work_alone() {
    use particled::sim::force::{Force, Radial, Targets};
    use particled::sim::system::NamedForce;
    use particled::sim::{ParticleSystem, Particles, Settings, Simulation, Vec3};

    let field = Radial {
        center: Vec3::zeros(),
        axis: Vec3::z(),
        attract: 1.0,
        swirl: 0.3,
        softening: 0.1,
        targets: Targets::All,
    };
    let mut p = Particles::default();
    p.push(Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 0.8, 0.0), 1.0, false);
    let sys = ParticleSystem::new(
        p,
        vec![NamedForce {
            name: "vortex".into(),
            force: Force::Radial(field.clone()),
        }],
        vec![],
    );
    let h = 1e-3;
    let mut sim = Simulation::new(sys, Method::Rk4, h, Settings::default());
    let mut guard = Guard::new(&sim, FACTOR);
    let swirl_power = |x: Vec3, v: Vec3| {
        let r = x - field.center;
        let s = (r.norm_squared() + field.softening.powi(2)).sqrt();
        (field.swirl / s) * field.axis.cross(&r).dot(&v)
    };
    let potential = |x: Vec3| field.attract * (x.norm_squared() + field.softening.powi(2)).sqrt();
    let (e0, u0) = (sim.energy().total, potential(sim.x()[0]));
    let mut w_swirl = 0.0;
    let mut power = swirl_power(sim.x()[0], sim.v()[0]);
    for _ in 0..5000 {
        sim.step().unwrap();
        guard.check(&sim, h).unwrap();
        let next = swirl_power(sim.x()[0], sim.v()[0]);
        w_swirl += 0.5 * h * (power + next);
        power = next;
    }
    let counted = guard.external_work();
    let de = sim.energy().total - e0;
    let du = potential(sim.x()[0]) - u0;
    let old = w_swirl - du;
    let tol = 1e-3 * w_swirl.abs();
    println!(
        "W_swirl {w_swirl:.6} J, guard's external work {counted:.6} J, E(T) - E(0) {de:.6} J, \
         U(T) - U(0) {du:.6} J, the old count {old:.6} J, tolerance {tol:.2e} J"
    );
    assert!(w_swirl > 0.1, "the swirl did little work: {w_swirl}");
    assert!(
        (counted - w_swirl).abs() <= tol,
        "guard's external work {counted} vs the swirl's {w_swirl}"
    );
    assert!(
        (de - w_swirl).abs() <= 1e-5 * w_swirl.abs(),
        "energy balance: {de} vs {w_swirl}"
    );
    assert!(
        (old - w_swirl).abs() > 100.0 * tol,
        "the double count would not show: {old} vs {w_swirl}"
    );
}
