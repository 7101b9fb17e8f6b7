//! Every force's analytic Jacobian against central finite differences of its `apply`, on random
//! stretched and compressed configurations with random velocities; and the properties the
//! implicit solve relies on (symmetry, definiteness) in `JacobianMode::Solver`, and the
//! symmetric true stiffness of `JacobianMode::Symmetric`.

mod common;

use common::{dense, named};
use nalgebra::DMatrix;
use particled::sim::force::{
    ConstantForce, Drag, Eval, Force, Gravity, JacobianMode, MouseSpring, Penalty, PenaltyShape,
    Radial, Springs, Targets, Wind,
};
use particled::sim::sparse::BlockSparse;
use particled::sim::{Method, ParticleSystem, Particles, Settings, Simulation, Vec3};
use proptest::prelude::*;

const N: usize = 4;
/// Spring topology on the four particles: a closed loop plus both diagonals.
const PAIRS: [[u32; 2]; 6] = [[0, 1], [1, 2], [2, 3], [3, 0], [0, 2], [1, 3]];
/// Finite-difference step (positions and velocities are O(1)).
const EPS: f64 = 1e-5;
/// Largest accepted |analytic - finite difference|, relative to the largest entry.
const REL_TOL: f64 = 1e-6;

/// A random state: positions, velocities, masses and time.
#[derive(Clone, Debug)]
struct Config {
    x: Vec<Vec3>,
    v: Vec<Vec3>,
    mass: Vec<f64>,
    t: f64,
}

fn vec3_in(lo: f64, hi: f64) -> impl Strategy<Value = Vec3> {
    (lo..hi, lo..hi, lo..hi).prop_map(|(a, b, c)| Vec3::new(a, b, c))
}

fn unit_vec3() -> impl Strategy<Value = Vec3> {
    vec3_in(-1.0, 1.0)
        .prop_filter("direction too short", |d| d.norm() > 0.1)
        .prop_map(|d| d.normalize())
}

fn config() -> impl Strategy<Value = Config> {
    (
        prop::collection::vec(vec3_in(-1.0, 1.0), N),
        prop::collection::vec(vec3_in(-2.0, 2.0), N),
        prop::collection::vec(0.1f64..2.0, N),
        0.0f64..10.0,
    )
        .prop_map(|(x, v, mass, t)| Config { x, v, mass, t })
        .prop_filter("springs too short", |c| {
            PAIRS
                .iter()
                .all(|&[a, b]| (c.x[a as usize] - c.x[b as usize]).norm() > 0.1)
        })
}

/// Springs on `PAIRS`: the first three stretched (rest below the current length), the
/// last three compressed (rest above it), all damped.
fn springs(c: &Config, ks: f64, kd: f64, stretch: [f64; 3], squeeze: [f64; 3]) -> Springs {
    let factors = [
        stretch[0], stretch[1], stretch[2], squeeze[0], squeeze[1], squeeze[2],
    ];
    let rest = PAIRS
        .iter()
        .zip(factors)
        .map(|(&[a, b], k)| k * (c.x[a as usize] - c.x[b as usize]).norm())
        .collect();
    Springs {
        ks,
        kd,
        pairs: PAIRS.to_vec(),
        rest,
        edge_base: 0,
    }
}

fn spring_strategy() -> impl Strategy<Value = (Config, Springs)> {
    (
        config(),
        1.0f64..1000.0,
        0.1f64..10.0,
        [0.3f64..0.95, 0.3f64..0.95, 0.3f64..0.95],
        [1.05f64..2.0, 1.05f64..2.0, 1.05f64..2.0],
    )
        .prop_map(|(c, ks, kd, st, sq)| {
            let s = springs(&c, ks, kd, st, sq);
            (c, s)
        })
}

fn forces_at(force: &Force, c: &Config, x: &[Vec3], v: &[Vec3]) -> Vec<Vec3> {
    let mut f = vec![Vec3::zeros(); N];
    let s = Eval {
        t: c.t,
        x,
        v,
        mass: &c.mass,
    };
    force.apply(&s, &mut f);
    f
}

/// Central differences of `force.apply` in x (`by_velocity` false) or v: a dense 3N x 3N.
fn finite_difference(force: &Force, c: &Config, by_velocity: bool) -> DMatrix<f64> {
    let mut j = DMatrix::zeros(3 * N, 3 * N);
    for p in 0..N {
        for k in 0..3 {
            let (mut xp, mut xm) = (c.x.clone(), c.x.clone());
            let (mut vp, mut vm) = (c.v.clone(), c.v.clone());
            if by_velocity {
                vp[p][k] += EPS;
                vm[p][k] -= EPS;
            } else {
                xp[p][k] += EPS;
                xm[p][k] -= EPS;
            }
            let fp = forces_at(force, c, &xp, &vp);
            let fm = forces_at(force, c, &xm, &vm);
            for q in 0..N {
                for r in 0..3 {
                    j[(3 * q + r, 3 * p + k)] = (fp[q][r] - fm[q][r]) / (2.0 * EPS);
                }
            }
        }
    }
    j
}

fn analytic(force: &Force, c: &Config, mode: JacobianMode) -> (BlockSparse, BlockSparse) {
    let mut jx = BlockSparse::new(N, force.edges());
    let mut jv = BlockSparse::new(N, force.edges());
    let s = Eval {
        t: c.t,
        x: &c.x,
        v: &c.v,
        mass: &c.mass,
    };
    force.jacobian(&s, mode, &mut jx, &mut jv);
    (jx, jv)
}

/// |a - b|_max / max(|a|_max, |b|_max), zero when both vanish.
fn rel_error(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    let scale = a.amax().max(b.amax());
    if scale == 0.0 {
        0.0
    } else {
        (a - b).amax() / scale
    }
}

/// The exact Jacobians agree with finite differences; returns (|Jx|_max, |Jv|_max).
fn check_exact(force: &Force, c: &Config) -> Result<(f64, f64), TestCaseError> {
    let (jx, jv) = analytic(force, c, JacobianMode::Exact);
    let (jx, jv) = (dense(&jx), dense(&jv));
    let (fx, fv) = (
        finite_difference(force, c, false),
        finite_difference(force, c, true),
    );
    let (ex, ev) = (rel_error(&jx, &fx), rel_error(&jv, &fv));
    prop_assert!(ex < REL_TOL, "{}: df/dx off by {ex:e}", force.kind_name());
    prop_assert!(ev < REL_TOL, "{}: df/dv off by {ev:e}", force.kind_name());
    Ok((jx.amax(), jv.amax()))
}

fn targets() -> impl Strategy<Value = Targets> {
    prop_oneof![Just(Targets::All), Just(Targets::Some(vec![0, 2, 3]))]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn gravity_jacobian_is_zero(c in config(), g in vec3_in(-10.0, 10.0)) {
        let (jx, jv) = check_exact(&Force::Gravity(Gravity { g }), &c)?;
        prop_assert_eq!((jx, jv), (0.0, 0.0));
    }

    #[test]
    fn constant_force_jacobian_is_zero(c in config(), f in vec3_in(-10.0, 10.0)) {
        let force = Force::Constant(ConstantForce { particles: vec![0, 2], force: f });
        let (jx, jv) = check_exact(&force, &c)?;
        prop_assert_eq!((jx, jv), (0.0, 0.0));
    }

    #[test]
    fn drag_jacobian_matches_finite_differences(c in config(), kd in 0.1f64..10.0, t in targets()) {
        let (_, jv) = check_exact(&Force::Drag(Drag { kd, targets: t }), &c)?;
        prop_assert!(jv > 0.0);
    }

    #[test]
    fn spring_jacobian_matches_finite_differences((c, s) in spring_strategy()) {
        let (jx, jv) = check_exact(&Force::Springs(s), &c)?;
        prop_assert!(jx > 0.0 && jv > 0.0);
    }

    #[test]
    fn undamped_spring_jacobian_matches_finite_differences((c, mut s) in spring_strategy()) {
        s.kd = 0.0;
        let (jx, jv) = check_exact(&Force::Springs(s), &c)?;
        prop_assert!(jx > 0.0);
        prop_assert_eq!(jv, 0.0);
    }

    #[test]
    fn penalty_line_jacobian_matches_finite_differences(
        c in config(), k in 1.0f64..1000.0, kd in 0.1f64..10.0,
        point in vec3_in(-1.0, 1.0), direction in unit_vec3(), t in targets(),
    ) {
        let force = Force::Penalty(Penalty {
            k, kd, shape: PenaltyShape::Line { point, direction }, targets: t,
        });
        let (jx, jv) = check_exact(&force, &c)?;
        prop_assert!(jx > 0.0 && jv > 0.0);
    }

    #[test]
    fn penalty_plane_jacobian_matches_finite_differences(
        c in config(), k in 1.0f64..1000.0, kd in 0.1f64..10.0,
        point in vec3_in(-1.0, 1.0), normal in unit_vec3(), t in targets(),
    ) {
        let force = Force::Penalty(Penalty {
            k, kd, shape: PenaltyShape::Plane { point, normal }, targets: t,
        });
        let (jx, jv) = check_exact(&force, &c)?;
        prop_assert!(jx > 0.0 && jv > 0.0);
    }

    #[test]
    fn wind_jacobian_matches_finite_differences(
        c in config(), k in 0.1f64..10.0, velocity in vec3_in(-5.0, 5.0),
        gust in vec3_in(-5.0, 5.0), frequency in 0.0f64..3.0, t in targets(),
    ) {
        let force = Force::Wind(Wind { k, velocity, gust, frequency, targets: t });
        let (_, jv) = check_exact(&force, &c)?;
        prop_assert!(jv > 0.0);
    }

    #[test]
    fn radial_jacobian_matches_finite_differences(
        c in config(), center in vec3_in(-1.0, 1.0), axis in unit_vec3(),
        attract in -5.0f64..5.0, swirl in -5.0f64..5.0, softening in 0.1f64..1.0, t in targets(),
    ) {
        let force = Force::Radial(Radial { center, axis, attract, swirl, softening, targets: t });
        let (jx, _) = check_exact(&force, &c)?;
        prop_assert!(jx > 0.0);
    }

    #[test]
    fn mouse_spring_jacobian_matches_finite_differences(
        c in config(), particle in 0u32..N as u32, target in vec3_in(-1.0, 1.0),
        stiffness in 1.0f64..100.0, damping_ratio in 0.1f64..2.0,
    ) {
        let force = Force::MouseSpring(MouseSpring { particle, target, stiffness, damping_ratio });
        let (jx, jv) = check_exact(&force, &c)?;
        prop_assert!(jx > 0.0 && jv > 0.0);
    }

    /// What the implicit solve uses: symmetric blocks, a negative semidefinite stiffness even
    /// with compressed springs, hence M - h Jv - h^2 Jx symmetric positive definite at any h.
    #[test]
    fn solver_spring_jacobian_is_symmetric_and_keeps_the_system_definite(
        (c, mut s) in spring_strategy(), ks in 1e2f64..1e6, h in 1e-3f64..1.0,
    ) {
        s.ks = ks;
        let force = Force::Springs(s);
        let (jx, jv) = analytic(&force, &c, JacobianMode::Solver);
        prop_assert!(jx.is_symmetric(1e-12), "solver df/dx not symmetric");
        prop_assert!(jv.is_symmetric(1e-12), "solver df/dv not symmetric");
        let (jx, jv) = (dense(&jx), dense(&jv));
        let m = DMatrix::from_fn(3 * N, 3 * N, |r, k| if r == k { c.mass[r / 3] } else { 0.0 });
        let a = &m - h * &jv - (h * h) * &jx;
        prop_assert!(a.cholesky().is_some(), "M - h Jv - h^2 Jx not positive definite");
        // The exact df/dx of damped springs is not symmetric, and the solver's is not the
        // true derivative (which also shows the finite-difference check can tell them apart).
        let (exact, _) = analytic(&force, &c, JacobianMode::Exact);
        prop_assert!(!exact.is_symmetric(1e-9));
        prop_assert!(rel_error(&jx, &finite_difference(&force, &c, false)) > 1e2 * REL_TOL);
    }

    /// What Newton's corrections use: the true stiffness, compressed springs included, with
    /// only the non-symmetric damping term left out; so symmetric, and equal to the exact
    /// df/dx of the same springs undamped (and to the exact df/dv).
    #[test]
    fn symmetric_spring_jacobian_is_the_exact_stiffness_without_damping_terms(
        (c, s) in spring_strategy(),
    ) {
        let undamped = Force::Springs(Springs { kd: 0.0, ..s.clone() });
        let force = Force::Springs(s);
        let (jx, jv) = analytic(&force, &c, JacobianMode::Symmetric);
        prop_assert!(jx.is_symmetric(1e-12), "symmetric df/dx not symmetric");
        let (exact_jx, _) = analytic(&undamped, &c, JacobianMode::Exact);
        let (_, exact_jv) = analytic(&force, &c, JacobianMode::Exact);
        prop_assert_eq!(dense(&jx), dense(&exact_jx));
        prop_assert_eq!(dense(&jv), dense(&exact_jv));
    }
}

/// Any force kind with random parameters: radial fields that attract or repel and swirl
/// either way, penalty forces to a line or a plane, drag, wind, mouse springs, and springs
/// stretched and compressed.
fn any_force() -> impl Strategy<Value = (Config, Force)> {
    let radial = (
        config(),
        vec3_in(-1.0, 1.0),
        unit_vec3(),
        -5.0f64..5.0,
        -5.0f64..5.0,
        0.05f64..1.0,
        targets(),
    )
        .prop_map(|(c, center, axis, attract, swirl, softening, targets)| {
            let f = Radial {
                center,
                axis,
                attract,
                swirl,
                softening,
                targets,
            };
            (c, Force::Radial(f))
        });
    let penalty = (
        config(),
        1.0f64..1000.0,
        0.0f64..10.0,
        vec3_in(-1.0, 1.0),
        unit_vec3(),
        any::<bool>(),
        targets(),
    )
        .prop_map(|(c, k, kd, point, d, line, targets)| {
            let shape = if line {
                PenaltyShape::Line {
                    point,
                    direction: d,
                }
            } else {
                PenaltyShape::Plane { point, normal: d }
            };
            let f = Penalty {
                k,
                kd,
                shape,
                targets,
            };
            (c, Force::Penalty(f))
        });
    let drag = (config(), 0.0f64..10.0, targets())
        .prop_map(|(c, kd, targets)| (c, Force::Drag(Drag { kd, targets })));
    let wind = (
        config(),
        0.0f64..10.0,
        vec3_in(-5.0, 5.0),
        vec3_in(-5.0, 5.0),
        0.0f64..3.0,
        targets(),
    )
        .prop_map(|(c, k, velocity, gust, frequency, targets)| {
            let f = Wind {
                k,
                velocity,
                gust,
                frequency,
                targets,
            };
            (c, Force::Wind(f))
        });
    let mouse = (
        config(),
        0u32..N as u32,
        vec3_in(-1.0, 1.0),
        0.0f64..1e4,
        0.0f64..2.0,
    )
        .prop_map(|(c, particle, target, stiffness, damping_ratio)| {
            let f = MouseSpring {
                particle,
                target,
                stiffness,
                damping_ratio,
            };
            (c, Force::MouseSpring(f))
        });
    let springs = spring_strategy().prop_map(|(c, s)| (c, Force::Springs(s)));
    prop_oneof![radial, penalty, drag, wind, mouse, springs]
}

/// The largest eigenvalue of a symmetric dense matrix, relative to its largest entry
/// (zero for the zero matrix).
fn top_eigenvalue(m: &DMatrix<f64>) -> f64 {
    let scale = m.amax();
    if scale == 0.0 {
        return 0.0;
    }
    let sym = (m + m.transpose()) * 0.5;
    sym.symmetric_eigenvalues().max() / scale
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    /// What CG needs from every force: in `Solver` mode df/dx and df/dv are symmetric and
    /// negative semidefinite, so M - h df/dv - h^2 df/dx is symmetric positive definite.
    #[test]
    fn solver_jacobian_of_every_force_kind_is_symmetric_negative_semidefinite(
        (c, force) in any_force(), h in 1e-3f64..1.0,
    ) {
        let (jx, jv) = analytic(&force, &c, JacobianMode::Solver);
        let kind = force.kind_name();
        prop_assert!(jx.is_symmetric(1e-12), "{kind}: solver df/dx not symmetric");
        prop_assert!(jv.is_symmetric(1e-12), "{kind}: solver df/dv not symmetric");
        let (jx, jv) = (dense(&jx), dense(&jv));
        let (ex, ev) = (top_eigenvalue(&jx), top_eigenvalue(&jv));
        prop_assert!(ex <= 1e-12, "{kind}: solver df/dx has eigenvalue {ex:e} (relative) > 0");
        prop_assert!(ev <= 1e-12, "{kind}: solver df/dv has eigenvalue {ev:e} (relative) > 0");
        let m = DMatrix::from_fn(3 * N, 3 * N, |r, k| if r == k { c.mass[r / 3] } else { 0.0 });
        let a = &m - h * &jv - (h * h) * &jx;
        prop_assert!(a.cholesky().is_some(), "{kind}: M - h Jv - h^2 Jx not positive definite");
    }

    /// A radial field's `Symmetric` Jacobian is the exact Jacobian of the same field without
    /// its swirl (the potential's Hessian, negated); its `Solver` Jacobian is that for an
    /// attracting field and zero for a repelling one. With swirl, the exact Jacobian is not
    /// symmetric, and for a repelling field it has a positive eigenvalue.
    #[test]
    fn radial_symmetric_jacobian_drops_the_swirl_and_solver_drops_a_repelling_field(
        c in config(), center in vec3_in(-1.0, 1.0), axis in unit_vec3(),
        attract in 0.1f64..5.0, repel in any::<bool>(), swirl in 0.5f64..5.0,
        softening in 0.05f64..1.0, t in targets(),
    ) {
        let attract = if repel { -attract } else { attract };
        let field = Radial { center, axis, attract, swirl, softening, targets: t };
        let still = Force::Radial(Radial { swirl: 0.0, ..field.clone() });
        let field = Force::Radial(field);
        let (exact_still, _) = analytic(&still, &c, JacobianMode::Exact);
        let (symmetric, _) = analytic(&field, &c, JacobianMode::Symmetric);
        let (solver, jv) = analytic(&field, &c, JacobianMode::Solver);
        let (exact, _) = analytic(&field, &c, JacobianMode::Exact);
        let (exact_still, symmetric, solver) =
            (dense(&exact_still), dense(&symmetric), dense(&solver));
        prop_assert!(rel_error(&symmetric, &exact_still) < 1e-12);
        prop_assert!(symmetric.amax() > 0.0);
        if repel {
            prop_assert_eq!(solver.amax(), 0.0);
            prop_assert!(top_eigenvalue(&symmetric) > 0.0);
            prop_assert!(top_eigenvalue(&dense(&exact)) > 0.0);
        } else {
            prop_assert_eq!(&solver, &symmetric);
        }
        prop_assert_eq!(dense(&jv).amax(), 0.0);
        prop_assert!(!exact.is_symmetric(1e-6), "the swirl's exact Jacobian is not symmetric");
    }
}

/// A spring of rest length 1 squeezed to 0.5 between a pinned and a free particle.
fn compressed_pair(ks: f64, mass: f64) -> (Config, Force) {
    let c = Config {
        x: vec![Vec3::zeros(), Vec3::new(0.5, 0.0, 0.0)],
        v: vec![Vec3::zeros(), Vec3::new(0.0, 0.3, 0.0)],
        mass: vec![mass, mass],
        t: 0.0,
    };
    let s = Springs {
        ks,
        kd: 0.0,
        pairs: vec![[0, 1]],
        rest: vec![1.0],
        edge_base: 0,
    };
    (c, Force::Springs(s))
}

#[test]
fn compressed_spring_exact_stiffness_is_indefinite_and_solver_clamps_it() {
    let (ks, mass, h) = (1e4, 0.1, 0.05);
    let (c, force) = compressed_pair(ks, mass);
    let jac = |mode| {
        let mut jx = BlockSparse::new(2, force.edges());
        let mut jv = BlockSparse::new(2, force.edges());
        let s = Eval {
            t: 0.0,
            x: &c.x,
            v: &c.v,
            mass: &c.mass,
        };
        force.jacobian(&s, mode, &mut jx, &mut jv);
        jx
    };
    let (exact, solver) = (jac(JacobianMode::Exact), jac(JacobianMode::Solver));
    // n = x axis, l = 0.5, r = 1: exact K_aa = -ks [n n^T + (1 - r/l)(I - n n^T)]
    // = ks diag(-1, 1, 1); the solver clamps the transverse (1 - r/l) = -1 to 0.
    let expect_exact = nalgebra::Matrix3::from_diagonal(&Vec3::new(-ks, ks, ks));
    let expect_solver = nalgebra::Matrix3::from_diagonal(&Vec3::new(-ks, 0.0, 0.0));
    assert!((exact.diag[1] - expect_exact).amax() <= 1e-9 * ks);
    assert!((solver.diag[1] - expect_solver).amax() <= 1e-9 * ks);
    // The free particle's block of M - h^2 Jx: m - h^2 ks = 0.1 - 25 < 0 transversally.
    let free = |jx: &BlockSparse| nalgebra::Matrix3::identity() * mass - h * h * jx.diag[1];
    assert!(free(&exact).cholesky().is_none());
    assert!(free(&solver).cholesky().is_some());
}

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
