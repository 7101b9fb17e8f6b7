//! Springs of rest length 0 at tiny lengths, |d| = 0 included: the force is -ks d and the
//! stiffness block -ks I exactly, against central finite differences; the damping's blocks
//! against finite differences on a step scaled to |d| where d has a direction; and the
//! matrix the implicit solve assembles equal to M - h Jv - h^2 Jx built from the Jacobians.

use crate::common::dense;
use crate::{analytic, forces_at, rel_error, unit_vec3, vec3_in, Config, N, REL_TOL};
use nalgebra::DMatrix;
use particled::sim::force::{Force, JacobianMode, Springs};
use particled::sim::lanes::Lanes;
use particled::sim::system::NamedForce;
use particled::sim::{Mat3, ParticleSystem, Particles, Vec3};
use proptest::prelude::*;

/// The lengths the spring between particles 0 and 1 is set to: zero, below the 1e-12 under
/// which a spring has no direction, and just above it.
const LENGTHS: [f64; 5] = [0.0, 1e-14, 3e-13, 2e-12, 1e-8];

/// A zero-rest-length spring on (0, 1), one of rest 1 on (2, 3), and a state with particle 0
/// at the origin (so that a finite-difference step of 1e-4 |d| is not lost to rounding) and
/// particle 1 `length` from it along -`direction`.
fn zero_length_config(
    x: Vec<Vec3>,
    v: Vec<Vec3>,
    length: f64,
    direction: Vec3,
    ks: f64,
    kd: f64,
) -> (Config, Force) {
    let mut x = x;
    x[0] = Vec3::zeros();
    x[1] = -length * direction;
    let c = Config {
        x,
        v,
        mass: vec![1.0; N],
        t: 0.0,
    };
    let force = Force::Springs(Springs {
        ks,
        kd,
        pairs: vec![[0, 1], [2, 3]],
        rest: vec![0.0, 1.0],
        edge_base: 0,
    });
    (c, force)
}

/// Central differences of the force in x (or v) with step `eps`, as a dense 3N x 3N.
fn finite_difference_by(force: &Force, c: &Config, by_velocity: bool, eps: f64) -> DMatrix<f64> {
    let mut j = DMatrix::zeros(3 * N, 3 * N);
    for p in 0..N {
        for k in 0..3 {
            let (mut xp, mut xm, mut vp, mut vm) =
                (c.x.clone(), c.x.clone(), c.v.clone(), c.v.clone());
            if by_velocity {
                vp[p][k] += eps;
                vm[p][k] -= eps;
            } else {
                xp[p][k] += eps;
                xm[p][k] -= eps;
            }
            let (fp, fm) = (forces_at(force, c, &xp, &vp), forces_at(force, c, &xm, &vm));
            for q in 0..N {
                for r in 0..3 {
                    j[(3 * q + r, 3 * p + k)] = (fp[q][r] - fm[q][r]) / (2.0 * eps);
                }
            }
        }
    }
    j
}

/// The zero-rest-length spring's blocks alone: the 6 x 6 corner of a dense Jacobian.
fn corner(j: &DMatrix<f64>) -> DMatrix<f64> {
    j.view((0, 0), (6, 6)).into_owned()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Undamped, at every length of `LENGTHS`: the force on 0 is -ks d to the bit, df/dx is
    /// [[-ks I, ks I], [ks I, -ks I]] exactly, df/dv is zero, and both agree with central
    /// finite differences (which cross d = 0 at these lengths: the force is linear there).
    #[test]
    fn an_undamped_zero_length_spring_is_minus_ks_d_with_stiffness_ks_i_at_any_length(
        x in prop::collection::vec(vec3_in(-1.0, 1.0), N),
        v in prop::collection::vec(vec3_in(-2.0, 2.0), N),
        direction in unit_vec3(),
        ks in 1.0f64..1000.0,
    ) {
        for length in LENGTHS {
            let (c, force) = zero_length_config(x.clone(), v.clone(), length, direction, ks, 0.0);
            let f = forces_at(&Force::Springs(Springs {
                pairs: vec![[0, 1]], rest: vec![0.0], ..springs(&force)
            }), &c, &c.x, &c.v);
            let d = c.x[0] - c.x[1];
            prop_assert_eq!(f[0], -ks * d, "length {}", length);
            prop_assert_eq!(f[1], ks * d, "length {}", length);
            let (jx, jv) = analytic(&force, &c, JacobianMode::Exact);
            let (jx, jv) = (dense(&jx), dense(&jv));
            let id = DMatrix::<f64>::identity(3, 3);
            let mut expected = DMatrix::zeros(6, 6);
            for (r, k, sign) in [(0, 0, -1.0), (0, 3, 1.0), (3, 0, 1.0), (3, 3, -1.0)] {
                expected.view_mut((r, k), (3, 3)).copy_from(&(sign * ks * &id));
            }
            prop_assert_eq!(corner(&jx), expected, "length {}", length);
            prop_assert_eq!(corner(&jv).amax(), 0.0);
            let ex = rel_error(&jx, &finite_difference_by(&force, &c, false, 1e-5));
            let ev = rel_error(&jv, &finite_difference_by(&force, &c, true, 1e-5));
            prop_assert!(ex < REL_TOL && ev < REL_TOL, "length {}: {:e}, {:e}", length, ex, ev);
        }
    }

    /// Damped, where d has a direction (|d| >= 1e-12): the exact df/dx and df/dv agree with
    /// central finite differences on a step of 1e-4 |d|, the damping's position derivative
    /// of size kd |va - vb| / |d| included. At |d| below 1e-12 the damping is left out: the
    /// force is -ks d, df/dx is the undamped one and df/dv is zero.
    #[test]
    fn a_damped_zero_length_spring_matches_finite_differences_near_zero_length(
        x in prop::collection::vec(vec3_in(-1.0, 1.0), N),
        v in prop::collection::vec(vec3_in(-2.0, 2.0), N),
        direction in unit_vec3(),
        ks in 1.0f64..1000.0,
        kd in 0.1f64..10.0,
    ) {
        for length in LENGTHS {
            let (c, force) = zero_length_config(x.clone(), v.clone(), length, direction, ks, kd);
            let (jx, jv) = analytic(&force, &c, JacobianMode::Exact);
            let (jx, jv) = (dense(&jx), dense(&jv));
            if length < 1e-12 {
                let (undamped_jx, _) = analytic(
                    &Force::Springs(Springs { kd: 0.0, ..springs(&force) }), &c, JacobianMode::Exact,
                );
                prop_assert_eq!(corner(&jx), corner(&dense(&undamped_jx)));
                prop_assert_eq!(corner(&jv).amax(), 0.0);
                let f = forces_at(&force, &c, &c.x, &c.v);
                let g = forces_at(&Force::Springs(Springs { kd: 0.0, ..springs(&force) }), &c, &c.x, &c.v);
                prop_assert_eq!(&f[..2], &g[..2]);
                continue;
            }
            let eps = 1e-4 * length;
            let ex = rel_error(&corner(&jx), &corner(&finite_difference_by(&force, &c, false, eps)));
            let ev = rel_error(&corner(&jv), &corner(&finite_difference_by(&force, &c, true, 1e-5)));
            prop_assert!(ex < 1e-6 && ev < REL_TOL, "length {}: df/dx {:e}, df/dv {:e}", length, ex, ev);
        }
    }
}

fn springs(force: &Force) -> Springs {
    match force {
        Force::Springs(s) => s.clone(),
        _ => unreachable!(),
    }
}

/// The matrix the implicit solve assembles in one pass over the springs
/// (`assemble_system`), and df/dx w beside it, are M - h Jv - h^2 Jx and Jx w built from the
/// solver Jacobians, for a damped zero-rest-length spring at every length of `LENGTHS`: its
/// block is h^2 ks I (plus h kd n n^T where d has a direction) at |d| = 0 too.
#[test]
fn the_assembled_matrix_of_a_zero_length_spring_is_m_minus_h_jv_minus_h2_jx_at_any_length() {
    let mut rng = crate::common::Rng::new(0x5eed_0021);
    let h = 0.01;
    for length in LENGTHS {
        for _ in 0..20 {
            let mut p = Particles::default();
            for _ in 0..N {
                p.push(
                    rng.vec3(-1.0, 1.0),
                    rng.vec3(-1.0, 1.0),
                    rng.uniform(0.1, 2.0),
                    false,
                );
            }
            let direction = rng.vec3(-1.0, 1.0).normalize();
            p.x[0] = Vec3::zeros();
            p.x[1] = -length * direction;
            let (ks, kd) = (rng.uniform(1.0, 1000.0), rng.uniform(0.1, 10.0));
            let force = Force::Springs(Springs {
                ks,
                kd,
                pairs: vec![[0, 1], [2, 3]],
                rest: vec![0.0, 1.0],
                edge_base: 0,
            });
            let named = NamedForce {
                name: "s".into(),
                force,
            };
            let mut sys = ParticleSystem::new(p, vec![named], vec![]);
            let (x, v) = (sys.particles.x.clone(), sys.particles.v.clone());
            let (mut jx, mut jv) = (sys.jacobian_pattern(), sys.jacobian_pattern());
            sys.jacobian(0.0, &x, &v, JacobianMode::Solver, &mut jx, &mut jv);
            let mut assembled = sys.system_matrix();
            let mut jxw = vec![Vec3::zeros(); N];
            sys.assemble_system(
                (0.0, &x, &v),
                h,
                false,
                Some((&v, &mut jxw)),
                &mut assembled,
                &Lanes::serial(),
            );
            let a = dense(&assembled.to_block_sparse(sys.forces().edges()));
            let mass = DMatrix::from_fn(3 * N, 3 * N, |r, k| {
                if r == k {
                    sys.particles.mass[r / 3]
                } else {
                    0.0
                }
            });
            let (djx, djv) = (dense(&jx), dense(&jv));
            let expected = &mass - h * &djv - (h * h) * &djx;
            let gap = rel_error(&a, &expected);
            assert!(gap < 1e-14, "length {length}: assembled A off by {gap:e}");
            let jx_v =
                &djx * DMatrix::from_iterator(3 * N, 1, v.iter().flat_map(|q| [q.x, q.y, q.z]));
            let got = DMatrix::from_iterator(3 * N, 1, jxw.iter().flat_map(|q| [q.x, q.y, q.z]));
            let off = rel_error(&got, &jx_v);
            assert!(off < 1e-14, "length {length}: df/dx v off by {off:e}");
            // The zero-length spring's off-diagonal block of A: -h^2 ks I, less h kd n n^T
            // only where d has a direction.
            let block = Mat3::from_fn(|r, k| a[(r, 3 + k)]);
            let stiff = Mat3::identity() * (h * h * ks);
            if length < 1e-12 {
                assert_eq!(block, -stiff, "length {length}");
            } else {
                let n = direction;
                let expected = -(stiff + (h * kd) * n * n.transpose());
                let gap = (block - expected).amax();
                assert!(gap < 1e-12, "length {length}: {block} vs {expected}");
            }
        }
    }
}
