//! What the implicit solve relies on: the `Solver` Jacobians of every force kind symmetric
//! and negative semidefinite (M - h Jv - h^2 Jx positive definite), the `Symmetric` Jacobians
//! the true stiffness without the non-symmetric terms, and a compressed spring's indefinite
//! exact stiffness that `Solver` clamps.

use crate::common::dense;
use crate::{
    analytic, config, finite_difference, rel_error, spring_strategy, targets, unit_vec3, vec3_in,
    Config, N, REL_TOL,
};
use nalgebra::DMatrix;
use particled::sim::force::{
    Drag, Eval, Force, JacobianMode, MouseSpring, Penalty, PenaltyShape, Radial, Springs, Wind,
};
use particled::sim::sparse::BlockSparse;
use particled::sim::Vec3;
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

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
