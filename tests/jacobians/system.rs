//! A whole system's Jacobian: every force object assembled into the pattern
//! `jacobian_pattern` gives, against finite differences of `derive`; and springs added after
//! construction extend that pattern.

use crate::common::{self, dense, named};
use crate::{rel_error, EPS, REL_TOL};
use nalgebra::DMatrix;
use particled::sim::force::{Drag, Force, Gravity, JacobianMode, Radial, Springs, Targets};
use particled::sim::{Method, ParticleSystem, Particles, Settings, Simulation, Vec3};

/// The system assembles every force object into the pattern `jacobian_pattern` gives, with
/// a second spring object's edges offset after the first's.
#[test]
fn system_jacobian_matches_finite_differences_of_derive() {
    let mut rng = common::Rng::new(0x5eed_0001);
    for case in 0..50 {
        let mut p = Particles::default();
        for _ in 0..6 {
            p.push(
                rng.vec3(-1.0, 1.0),
                rng.vec3(-1.0, 1.0),
                rng.uniform(0.1, 1.0),
                false,
            );
        }
        let spring = |pairs: Vec<[u32; 2]>, p: &Particles, rng: &mut common::Rng| {
            let rest = pairs
                .iter()
                .map(|&[a, b]| rng.uniform(0.5, 1.5) * (p.x[a as usize] - p.x[b as usize]).norm())
                .collect();
            Force::Springs(Springs {
                ks: rng.uniform(10.0, 100.0),
                kd: rng.uniform(0.1, 1.0),
                pairs,
                rest,
                edge_base: 0,
            })
        };
        let a = spring(vec![[0, 1], [1, 2], [2, 0]], &p, &mut rng);
        let b = spring(vec![[3, 4], [4, 5], [2, 3]], &p, &mut rng);
        let forces = vec![
            named(
                "gravity",
                Force::Gravity(Gravity {
                    g: -9.81 * Vec3::y(),
                }),
            ),
            named("a", a),
            named(
                "drag",
                Force::Drag(Drag {
                    kd: 0.3,
                    targets: Targets::All,
                }),
            ),
            named("b", b),
            named(
                "swirl",
                Force::Radial(Radial {
                    center: Vec3::zeros(),
                    axis: Vec3::z(),
                    attract: 1.0,
                    swirl: 2.0,
                    softening: 0.2,
                    targets: Targets::Some(vec![1, 4]),
                }),
            ),
        ];
        let mut sys = ParticleSystem::new(p, forces, vec![]);
        sys.user
            .set_drag("mouse", 5, [0.5, 0.5, 0.0], 40.0, 1.0, None, 6)
            .unwrap();
        let (x, v) = (sys.particles.x.clone(), sys.particles.v.clone());
        let mut jx = sys.jacobian_pattern();
        let mut jv = sys.jacobian_pattern();
        sys.jacobian(0.0, &x, &v, JacobianMode::Exact, &mut jx, &mut jv);
        let mut a = vec![Vec3::zeros(); 6];
        let mut fd = |by_velocity: bool| {
            let mut j = DMatrix::zeros(18, 18);
            for q in 0..6 {
                for k in 0..3 {
                    let mut col = [vec![], vec![]];
                    for (side, sign) in [(0, 1.0), (1, -1.0)] {
                        let (mut xs, mut vs) = (x.clone(), v.clone());
                        let target = if by_velocity { &mut vs } else { &mut xs };
                        target[q][k] += sign * EPS;
                        sys.derive(0.0, &xs, &vs, &mut a);
                        col[side] = sys.particles.f.clone();
                    }
                    for i in 0..6 {
                        for r in 0..3 {
                            j[(3 * i + r, 3 * q + k)] = (col[0][i][r] - col[1][i][r]) / (2.0 * EPS);
                        }
                    }
                }
            }
            j
        };
        let (fx, fv) = (fd(false), fd(true));
        let (ex, ev) = (rel_error(&dense(&jx), &fx), rel_error(&dense(&jv), &fv));
        assert!(
            ex < REL_TOL && ev < REL_TOL,
            "case {case}: df/dx {ex:e}, df/dv {ev:e}"
        );
    }
}

/// Regression: `ParticleSystem::forces` was a public Vec while the Jacobian's coupling
/// pattern was computed once in `ParticleSystem::new`, so a springs object pushed later had
/// no edges in the pattern and wrote its blocks into the first springs' slots. Added with
/// `add_force`, its edges extend the pattern: the Jacobians, in every mode, and implicit
/// steps are those of the system built with it from the start, bit for bit; matrices shaped
/// before the addition are refused instead of written into the wrong slots.
#[test]
fn springs_added_after_construction_are_in_the_jacobian_pattern() {
    let mut rng = common::Rng::new(0x5eed_0003);
    let mut p = Particles::default();
    p.push(Vec3::zeros(), Vec3::zeros(), 0.1, true);
    for _ in 1..6 {
        p.push(
            rng.vec3(-1.0, 1.0),
            rng.vec3(-1.0, 1.0),
            rng.uniform(0.05, 0.2),
            false,
        );
    }
    // Stretched and compressed springs, damped, so that every block is non-trivial.
    let spring = |pairs: Vec<[u32; 2]>, rng: &mut common::Rng| {
        let rest = pairs
            .iter()
            .map(|&[a, b]| rng.uniform(0.5, 1.5) * (p.x[a as usize] - p.x[b as usize]).norm())
            .collect();
        Force::Springs(Springs {
            ks: rng.uniform(100.0, 1000.0),
            kd: rng.uniform(0.1, 1.0),
            pairs,
            rest,
            edge_base: 0,
        })
    };
    let first = spring(vec![[0, 1], [1, 2], [2, 3]], &mut rng);
    let late_pairs = vec![[3, 4], [4, 5], [5, 1], [2, 5]];
    let late = spring(late_pairs.clone(), &mut rng);
    let gravity = Force::Gravity(Gravity {
        g: -9.81 * Vec3::y(),
    });
    let from_start = ParticleSystem::new(
        p.clone(),
        vec![
            named("gravity", gravity.clone()),
            named("first", first.clone()),
            named("late", late.clone()),
        ],
        vec![],
    );
    let mut added = ParticleSystem::new(
        p.clone(),
        vec![named("gravity", gravity), named("first", first)],
        vec![],
    );
    let stale = added.jacobian_pattern();
    added.add_force(named("late", late));

    let pattern = added.jacobian_pattern();
    for e in &late_pairs {
        assert!(
            pattern.edges.contains(e),
            "edge {e:?} missing from the pattern"
        );
    }
    assert_eq!(pattern.edges, from_start.jacobian_pattern().edges);
    assert_eq!(added.forces().edges(), from_start.forces().edges());

    let (x, v) = (p.x.clone(), p.v.clone());
    for mode in [
        JacobianMode::Exact,
        JacobianMode::Solver,
        JacobianMode::Symmetric,
    ] {
        let jacobians = |sys: &mut ParticleSystem| {
            let (mut jx, mut jv) = (sys.jacobian_pattern(), sys.jacobian_pattern());
            sys.jacobian(0.0, &x, &v, mode, &mut jx, &mut jv);
            (jx, jv)
        };
        let (ax, av) = jacobians(&mut added);
        let (sx, sv) = jacobians(&mut from_start.clone());
        for (a, s) in [(&ax, &sx), (&av, &sv)] {
            assert_eq!(a.diag, s.diag, "{mode:?}");
            assert_eq!(a.upper, s.upper, "{mode:?}");
            assert_eq!(a.lower, s.lower, "{mode:?}");
        }
        // The late springs' own slots hold their blocks.
        let base = 3;
        assert!(ax.upper[base..].iter().all(|b| b.amax() > 0.0), "{mode:?}");
    }

    let refused = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let (mut jx, mut jv) = (stale.clone(), stale.clone());
        added.jacobian(0.0, &x, &v, JacobianMode::Solver, &mut jx, &mut jv);
    }));
    assert!(refused.is_err(), "a matrix of the old pattern was accepted");

    for method in [Method::ImplicitEuler, Method::Bdf2] {
        let mut a = Simulation::new(added.clone(), method, 0.01, Settings::default());
        let mut s = Simulation::new(from_start.clone(), method, 0.01, Settings::default());
        for step in 0..50 {
            let (ra, rs) = (a.step().unwrap(), s.step().unwrap());
            assert_eq!(ra, rs, "{method} step {step}");
            assert_eq!(a.x(), s.x(), "{method} step {step}");
            assert_eq!(a.v(), s.v(), "{method} step {step}");
        }
        // And the springs acted: the chain moved off its start.
        assert!(a.x()[4] != p.x[4] && a.x()[0] == p.x[0], "{method}");
    }
}
