//! Coulomb friction on a 30 degree incline, with every integrator at an interactive step
//! (1/60 s) and a fine one (1 ms): static friction above tan 30 holds a particle at rest
//! where it lies, below it the particle slides with the analytic acceleration
//! g (sin 30 - mu cos 30), and a particle launched down a slope it cannot slide down stops
//! where the analytic deceleration says and then stays there. Friction never adds energy.

mod common;

use common::named;
use particled::sim::collide::Plane;
use particled::sim::force::{Force, Gravity};
use particled::sim::system::NamedPlane;
use particled::sim::{Method, ParticleSystem, Particles, Simulation, Vec3};

const G: f64 = 9.81;
const ANGLE: f64 = std::f64::consts::PI / 6.0;
/// The run's length (s).
const T: f64 = 2.0;
const STEPS: [f64; 2] = [1.0 / 60.0, 1e-3];

/// The incline's unit normal, and the unit vector pointing down the slope along it.
fn frame() -> (Vec3, Vec3) {
    let (s, c) = ANGLE.sin_cos();
    (Vec3::new(-s, c, 0.0), -Vec3::new(c, s, 0.0))
}

/// One unit-mass particle on a 30 degree incline through the origin (restitution 0,
/// friction `mu`), under gravity, starting at the origin with speed `v0` down the slope.
fn incline(mu: f64, v0: f64) -> ParticleSystem {
    let (normal, down) = frame();
    let mut p = Particles::default();
    p.push(Vec3::zeros(), v0 * down, 1.0, false);
    let gravity = named("gravity", Force::Gravity(Gravity { g: -G * Vec3::y() }));
    let plane = NamedPlane {
        name: "incline".into(),
        plane: Plane {
            point: Vec3::zeros(),
            normal,
            restitution: 0.0,
            friction: mu,
            rest_speed: 1e-3,
        },
    };
    ParticleSystem::new(p, vec![gravity], vec![plane])
}

fn simulation(sys: ParticleSystem, method: Method, h: f64) -> Simulation {
    common::simulation(sys, method, h)
}

fn steps(h: f64) -> usize {
    (T / h).round() as usize
}

/// mu = 0.7 > tan 30 = 0.577: a particle at rest on the incline stays at rest, with every
/// integrator at both steps, for 2 s: it never moves more than 1e-9 m from where it lay (nor
/// off the plane), its speed stays below 1e-9 m/s, and its energy never rises above the
/// start's (0 J) by more than 1e-12 J. (Before the contact pass had static friction,
/// symplectic Euler at 1/60 slid it 0.16 m down in 2 s, and rk4 at 1 ms 4.9 mm.)
#[test]
fn static_friction_holds_a_particle_at_rest_on_an_incline_with_every_integrator() {
    let mut failed = Vec::new();
    for h in STEPS {
        for method in Method::EVERY {
            let mut sim = simulation(incline(0.7, 0.0), method, h);
            let (mut moved, mut speed, mut energy) = (0.0f64, 0.0f64, f64::MIN);
            for step in 1..=steps(h) {
                sim.step()
                    .unwrap_or_else(|e| panic!("{method} h {h}: step {step}: {e}"));
                moved = moved.max(sim.x()[0].norm());
                speed = speed.max(sim.v()[0].norm());
                energy = energy.max(sim.energy().total);
            }
            println!(
                "{method:>16} h = {h:.5}: moved at most {moved:.1e} m, speed at most {speed:.1e} m/s, energy at most {energy:.1e} J"
            );
            if !(moved < 1e-9 && speed < 1e-9 && energy <= 1e-12) {
                failed.push(format!(
                    "{method} h {h}: moved {moved:e} m, speed {speed:e} m/s, energy {energy:e} J"
                ));
            }
        }
    }
    assert!(failed.is_empty(), "not held: {failed:#?}");
}

/// mu = 0.3 < tan 30: from rest the particle slides down the fall line with the constant
/// acceleration a = g (sin 30 - mu cos 30) = 2.356 m/s^2, with every integrator at both
/// steps: after 2 s its speed is a t within 1e-9 relative (the contact pass takes mu times
/// the normal impulse off it at every step, and each integrator's step of a constant force
/// is exact in the velocity), and the distance a t^2 / 2 within 3.5 h / t relative (the
/// contact's velocity change enters the position at the next step: first order in h). It
/// stays on the plane (within 1e-9 m) and on the fall line. Friction takes energy out and
/// puts none in: the energy lost by 2 s is the friction work mu m g cos 30 s within the
/// same first-order margin.
#[test]
fn below_tan_30_a_particle_slides_with_acceleration_g_sin_minus_mu_g_cos() {
    let mu = 0.3;
    let (normal, down) = frame();
    let a = G * (ANGLE.sin() - mu * ANGLE.cos());
    for h in STEPS {
        for method in Method::EVERY {
            let mut sim = simulation(incline(mu, 0.0), method, h);
            let mut off = 0.0f64;
            for step in 1..=steps(h) {
                sim.step()
                    .unwrap_or_else(|e| panic!("{method} h {h}: step {step}: {e}"));
                off = off.max(sim.x()[0].dot(&normal).abs());
            }
            let t = sim.time();
            let (x, v) = (sim.x()[0], sim.v()[0]);
            let (s, speed) = (x.dot(&down), v.dot(&down));
            let (s_exact, v_exact) = (0.5 * a * t * t, a * t);
            let work = mu * G * ANGLE.cos() * s;
            let lost = -sim.energy().total;
            let (dv, ds, dw) = (
                (speed - v_exact).abs() / v_exact,
                (s - s_exact).abs() / s_exact,
                (lost - work).abs() / work,
            );
            println!(
                "{method:>16} h = {h:.5}: v {speed:.6} (exact {v_exact:.6}, {dv:.1e}), s {s:.6} m (exact {s_exact:.6}, {:.2} h/t), energy lost {lost:.5} J, friction work {work:.5} J ({:.2} h/t)",
                ds * t / h,
                dw * t / h
            );
            assert!(dv <= 1e-9, "{method} h {h}: speed {speed} vs {v_exact}");
            assert!(ds <= 3.5 * h / t, "{method} h {h}: s {s} vs {s_exact}");
            assert!(
                dw <= 3.5 * h / t,
                "{method} h {h}: lost {lost} J, work {work} J"
            );
            assert!(off <= 1e-9, "{method} h {h}: {off:e} m off the plane");
            assert!(
                x.z == 0.0 && v.z == 0.0,
                "{method} h {h}: off the fall line"
            );
        }
    }
}

/// mu = 0.7, launched down the incline at 1 m/s: friction decelerates it at
/// g (mu cos 30 - sin 30) = 1.042 m/s^2, so it stops after t* = v0 / 1.042 = 0.960 s having
/// slid v0^2 / (2 * 1.042) = 0.480 m, and static friction holds it there. With every
/// integrator at both steps: the stop within 2 h of t*, and from the stop to 2 s it moves
/// less than 1e-9 m (BDF2: its own creep, below mu g h^2). The distance is within
/// 1.25 h g sin 30 t* (0.098 m at 1/60, 5.9 mm at 1 ms): dynamic friction acts on the
/// velocity after the step, so each step's position has taken the whole tangential pull
/// g sin 30 before friction's share comes off (an explicit step overshoots by up to
/// h^2 g sin 30 a step, first order in h over the slide; the implicit solve, which applies
/// friction inside the step, by much less).
#[test]
fn a_particle_launched_down_a_slope_it_cannot_slide_down_stops_and_stays() {
    let (mu, v0) = (0.7, 1.0);
    let (_, down) = frame();
    let decel = G * (mu * ANGLE.cos() - ANGLE.sin());
    let (t_stop, distance) = (v0 / decel, v0 * v0 / (2.0 * decel));
    let mut failed = Vec::new();
    for h in STEPS {
        let margin = 1.25 * h * G * ANGLE.sin() * t_stop;
        for method in Method::EVERY {
            let mut sim = simulation(incline(mu, v0), method, h);
            let mut stop: Option<(f64, Vec3)> = None;
            let mut drift = 0.0f64;
            for step in 1..=steps(h) {
                sim.step()
                    .unwrap_or_else(|e| panic!("{method} h {h}: step {step}: {e}"));
                let x = sim.x()[0];
                match stop {
                    None if sim.v()[0].norm() < 1e-12 => stop = Some((sim.time(), x)),
                    None => {}
                    Some((_, at)) => drift = drift.max((x - at).norm()),
                }
            }
            let (t, at) = stop.unwrap_or_else(|| panic!("{method} h {h}: never stopped"));
            let s = at.dot(&down);
            println!(
                "{method:>16} h = {h:.5}: stopped at t = {t:.4} s (exact {t_stop:.4}), s = {s:.5} m (exact {distance:.5}), then moved {drift:.1e} m"
            );
            // BDF2's position carries a third of its last displacement into each next step:
            // it creeps on by a geometric tail of its last step, at most mu g h^2.
            let creep = if method == Method::Bdf2 {
                mu * G * h * h
            } else {
                1e-9
            };
            if (t - t_stop).abs() > 2.0 * h || (s - distance).abs() > margin || drift >= creep {
                failed.push(format!(
                    "{method} h {h}: stopped at {t} s, slid {s} m, then moved {drift:e} m"
                ));
            }
        }
    }
    assert!(failed.is_empty(), "{failed:#?}");
}
