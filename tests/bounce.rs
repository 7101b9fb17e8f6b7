//! A particle dropped on a floor: contact detection, restitution, and resting contact.

mod common;

use common::{floor, named};
use particled::sim::force::{Force, Gravity};
use particled::sim::{Method, ParticleSystem, Particles, Simulation, Vec3};

const G: f64 = 9.81;
const KR: f64 = 0.8;
const H: f64 = 1e-3;

fn dropped(method: Method, kr: f64) -> Simulation {
    let mut p = Particles::default();
    p.push(Vec3::new(0.0, 1.0, 0.0), Vec3::zeros(), 1.0, false);
    let gravity = named("gravity", Force::Gravity(Gravity { g: -G * Vec3::y() }));
    let sys = ParticleSystem::new(p, vec![gravity], vec![floor(kr, 1e-3)]);
    common::simulation(sys, method, H)
}

/// What a run looked like: impact times, apex heights between impacts, and the last steps.
struct Bounces {
    impacts: Vec<f64>,
    apexes: Vec<f64>,
    tail_max_y: f64,
    tail_max_speed: f64,
}

fn bounce(method: Method, kr: f64, steps: usize, tail: usize) -> Bounces {
    let mut sim = dropped(method, kr);
    let mut out = Bounces {
        impacts: vec![],
        apexes: vec![],
        tail_max_y: f64::MIN,
        tail_max_speed: 0.0,
    };
    let mut apex = f64::MIN;
    for step in 0..steps {
        let vy_before = sim.v()[0].y;
        let r = sim.step().unwrap();
        let (x, v) = (sim.x()[0], sim.v()[0]);
        assert!(
            x.y >= -1e-12,
            "{method}: step {step}: below the floor at y = {:e}",
            x.y
        );
        assert_eq!((x.x, x.z, v.x, v.z), (0.0, 0.0, 0.0, 0.0));
        // A bounce turns a falling particle into a rising one within the step.
        if vy_before < 0.0 && v.y > 0.0 {
            assert!(
                r.contacts > 0,
                "{method}: step {step}: rebound without a contact"
            );
            out.impacts.push(sim.time());
            if out.impacts.len() > 1 {
                out.apexes.push(apex);
            }
            apex = f64::MIN;
        }
        apex = apex.max(x.y);
        if step >= steps - tail {
            out.tail_max_y = out.tail_max_y.max(x.y);
            out.tail_max_speed = out.tail_max_speed.max(v.norm());
        }
    }
    out
}

fn check_bounces(method: Method) {
    let b = bounce(method, KR, 8_000, 1_000);
    check_apexes(method, &b);
    // Resting on the floor at the end, without jitter.
    assert!(
        b.tail_max_y <= 1e-9,
        "{method}: jitter up to y = {:e}",
        b.tail_max_y
    );
    assert!(
        b.tail_max_speed <= 1e-9,
        "{method}: still moving at {:e}",
        b.tail_max_speed
    );
}

fn check_apexes(method: Method, b: &Bounces) {
    let t_fall = (2.0 / G).sqrt();
    println!(
        "{method}: first impact {:.4} (exact {t_fall:.4}), apexes {:.4?}, {} impacts",
        b.impacts[0],
        &b.apexes[..4],
        b.impacts.len()
    );
    assert!(
        (b.impacts[0] - t_fall).abs() <= 3.0 * H,
        "{method}: first impact at {}, expected {t_fall}",
        b.impacts[0]
    );
    // Each rebound leaves at kr times the impact speed, so rises to kr^2 of the drop.
    let mut previous = 1.0;
    for (k, &apex) in b.apexes.iter().take(4).enumerate() {
        let ratio = apex / previous;
        assert!(
            (ratio - KR * KR).abs() <= 0.03,
            "{method}: rebound {k}: apex {apex} is {ratio} of the previous {previous}"
        );
        previous = apex;
    }
}

#[test]
fn symplectic_euler_bounces_by_restitution_and_comes_to_rest() {
    check_bounces(Method::SymplecticEuler);
}

#[test]
fn rk4_bounces_by_restitution_and_comes_to_rest() {
    check_bounces(Method::Rk4);
}

#[test]
fn midpoint_bounces_by_restitution_and_comes_to_rest() {
    check_bounces(Method::Midpoint);
}

/// Explicit Euler bounces by restitution too, but never comes to rest: in free flight it
/// gains g^2 h^2 / 2 of energy per unit mass every step, so the bounces shrink only until a
/// flight of T gains what an impact loses: g^2 h T / 2 = (1 - kr^2) (g T / 2)^2 / 2, at
/// T = 4 h / (1 - kr^2), a height of g T^2 / 8 = 2 g h^2 / (1 - kr^2)^2 (0.15 mm here). Its
/// last bounces stay below that height.
#[test]
fn euler_bounces_by_restitution_down_to_its_energy_balance_height() {
    let b = bounce(Method::Euler, KR, 8_000, 1_000);
    check_apexes(Method::Euler, &b);
    let balance = 2.0 * G * H * H / (1.0 - KR * KR).powi(2);
    println!(
        "euler: last bounces up to {:.3e} m, balance height {balance:.3e} m",
        b.tail_max_y
    );
    assert!(
        b.tail_max_y <= balance,
        "euler: bounces up to {:e} m past the balance height {balance:e} m",
        b.tail_max_y
    );
}

/// Dormand-Prince restarts at every contact that edits the state (its stage and step size
/// forgotten), so it bounces like the fixed-step methods.
#[test]
fn dopri5_bounces_by_restitution_and_comes_to_rest() {
    check_bounces(Method::Dopri5);
}

/// DOP853 likewise: a contact drops the trajectory it carries ahead of the tick.
#[test]
fn dop853_bounces_by_restitution_and_comes_to_rest() {
    check_bounces(Method::Dop853);
}

/// The implicit integrators bounce through the collision pass, then hold the particle on
/// the floor inside their solve once it rests.
#[test]
fn implicit_euler_bounces_by_restitution_and_comes_to_rest() {
    check_bounces(Method::ImplicitEuler);
}

#[test]
fn bdf2_bounces_by_restitution_and_comes_to_rest() {
    check_bounces(Method::Bdf2);
}

/// A particle sliding on a floor with Coulomb friction mu decelerates at mu g: it stops
/// after t* = v0 / (mu g) having gone v0^2 / (2 mu g). Every integrator, at h = 1 ms, from
/// v0 = 2 m/s with mu = 0.4 (t* = 0.51 s, 0.51 m): the stop within 3 h of t*, the distance
/// within 1 %, and after it the particle stays exactly where it stopped, on the floor, at
/// rest; its speed never rises on the way.
#[test]
fn friction_slide_stops_at_v0_squared_over_2_mu_g_with_every_integrator() {
    let (v0, mu) = (2.0, 0.4);
    let t_stop = v0 / (mu * G);
    let distance = v0 * v0 / (2.0 * mu * G);
    for method in Method::ALL {
        let mut p = Particles::default();
        p.push(Vec3::zeros(), Vec3::new(v0, 0.0, 0.0), 1.0, false);
        let gravity = named("gravity", Force::Gravity(Gravity { g: -G * Vec3::y() }));
        let mut plane = floor(0.0, 1e-3);
        plane.plane.friction = mu;
        let sys = ParticleSystem::new(p, vec![gravity], vec![plane]);
        let mut sim = common::simulation(sys, method, H);
        let mut stopped_at = None;
        let mut speed = v0;
        for step in 1..=1000 {
            sim.step().unwrap();
            let (x, v) = (sim.x()[0], sim.v()[0]);
            assert!(
                x.y.abs() <= 1e-12,
                "{method}, step {step}: off the floor at y = {:e}",
                x.y
            );
            assert!(
                v.norm() <= speed + 1e-12,
                "{method}, step {step}: speed rose {speed} -> {}",
                v.norm()
            );
            speed = v.norm();
            if stopped_at.is_none() && v.x == 0.0 {
                stopped_at = Some((sim.time(), x.x));
            }
        }
        let (t, x) = stopped_at.unwrap_or_else(|| panic!("{method}: never stopped"));
        println!("{method}: stopped at t = {t:.4} s (exact {t_stop:.4}), x = {x:.5} m (exact {distance:.5})");
        assert!(
            (t - t_stop).abs() <= 3.0 * H,
            "{method}: stopped at {t}, expected {t_stop}"
        );
        assert!(
            (x - distance).abs() <= 0.01 * distance,
            "{method}: slid {x} m, expected {distance}"
        );
        // BDF2's position carries a third of its last displacement into each next step, so
        // it creeps on by a geometric tail of its last step (at most mu g h^2 / 2); the
        // one-step methods stay exactly where they stopped.
        let creep = sim.x()[0].x - x;
        let allowed = if method == Method::Bdf2 {
            mu * G * H * H
        } else {
            0.0
        };
        assert!(
            creep.abs() <= allowed && sim.x()[0].y == 0.0 && sim.x()[0].z == 0.0,
            "{method}: moved {creep:e} m after stopping"
        );
        assert_eq!(sim.v()[0], Vec3::zeros(), "{method}: not at rest");
    }
}

/// Regression: a bounce used to reflect the end-of-step normal velocity, which includes what
/// gravity added after the particle crossed the floor. At low speed that injected as much
/// energy as restitution removed, and RK4 and midpoint micro-bounced forever (about 4 cm/s,
/// 0.1 mm high) instead of coming to rest. Explicit Euler is left out: it gains g^2 h^2 / 2
/// of energy per step in free fall by itself.
#[test]
fn regression_bounce_reflected_post_crossing_speed_and_micro_bounced_forever() {
    for kr in [0.5, 0.8, 0.95] {
        for method in [Method::SymplecticEuler, Method::Midpoint, Method::Rk4] {
            // Total bounce time t0 (1 + kr) / (1 - kr): 17.6 s for kr = 0.95.
            let b = bounce(method, kr, 25_000, 2_000);
            assert!(
                b.tail_max_y == 0.0 && b.tail_max_speed == 0.0,
                "kr {kr}, {method}: not at rest: y up to {:e}, speed up to {:e}, last impact at {}",
                b.tail_max_y,
                b.tail_max_speed,
                b.impacts.last().unwrap()
            );
        }
    }
}

/// Regression: the collision pass skipped a particle the implicit solve held on the floor
/// for every plane, not only the floor, so a particle sliding along the floor went through
/// a wall and stayed behind it. Sliding at 2 m/s toward a wall 0.5 m away (restitution
/// 0.5), with both implicit integrators, it never passes the wall and comes back.
#[test]
fn regression_a_particle_held_on_the_floor_went_through_a_wall() {
    for method in [Method::ImplicitEuler, Method::Bdf2] {
        let mut p = Particles::default();
        p.push(Vec3::zeros(), Vec3::new(2.0, 0.0, 0.0), 1.0, false);
        let gravity = named("gravity", Force::Gravity(Gravity { g: -G * Vec3::y() }));
        let mut wall = floor(0.5, 1e-3);
        wall.name = "wall".into();
        wall.plane.point = Vec3::new(0.5, 0.0, 0.0);
        wall.plane.normal = -Vec3::x();
        let sys = ParticleSystem::new(p, vec![gravity], vec![floor(0.0, 1e-3), wall]);
        let mut sim = common::simulation(sys, method, H);
        let mut farthest: f64 = 0.0;
        for step in 1..=1000 {
            sim.step().unwrap();
            let x = sim.x()[0];
            farthest = farthest.max(x.x);
            assert!(
                x.x <= 0.5 + 1e-9,
                "{method}, step {step}: behind the wall at x = {}",
                x.x
            );
            assert!(
                x.y.abs() <= 1e-12,
                "{method}, step {step}: off the floor at {}",
                x.y
            );
        }
        assert!(
            farthest > 0.49,
            "{method}: never reached the wall ({farthest})"
        );
        assert!(
            sim.v()[0].x < 0.0,
            "{method}: did not bounce back: {:?}",
            sim.v()[0]
        );
    }
}
