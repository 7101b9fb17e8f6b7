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
