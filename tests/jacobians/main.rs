//! Every force's analytic Jacobian against central finite differences of its `apply`, on random
//! stretched and compressed configurations with random velocities; and the properties the
//! implicit solve relies on (symmetry, definiteness) in `JacobianMode::Solver`, and the
//! symmetric true stiffness of `JacobianMode::Symmetric`.
//!
//! Modules: `finite_differences` (each force kind's exact Jacobian against finite
//! differences), `modes` (the `Solver` and `Symmetric` Jacobians: symmetry, definiteness),
//! `system` (a whole system's assembled Jacobian and its pattern), `zero_length` (springs of
//! rest length 0 at tiny lengths, zero included); the shared configurations,
//! strategies and checks are here.

#[path = "../common/mod.rs"]
mod common;
mod finite_differences;
mod modes;
mod system;
mod zero_length;

use common::dense;
use nalgebra::DMatrix;
use particled::sim::force::{Eval, Force, JacobianMode, Springs, Targets};
use particled::sim::sparse::BlockSparse;
use particled::sim::Vec3;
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
