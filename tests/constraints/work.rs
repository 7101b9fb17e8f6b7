//! The constraint force does no work: with C = 0 and C_dot = 0, Q_hat . q_dot = 0 to
//! rounding, on a mixed set of kinds with random masses, a pinned particle and random
//! applied forces.

use crate::common::{named, Rng};
use nalgebra::{DMatrix, DVector};
use particled::sim::constraint::{
    Constraint, Distance, NamedConstraint, OnCircle, OnLine, OnPlane, Rods,
};
use particled::sim::force::{ConstantForce, Force, Gravity};
use particled::sim::{ParticleSystem, Particles, Vec3};

/// Particles 0-3 free with random masses, 4 pinned; constraints through the starting
/// positions so that C = 0: 0 on a circle, rods 0-1-2 and 4-1, 2 on a plane, 3 on a line,
/// a distance 2-3.
fn system(rng: &mut Rng) -> ParticleSystem {
    let mut p = Particles::default();
    for i in 0..4 {
        let x = Vec3::new(i as f64, 0.0, 0.0) + rng.vec3(-0.3, 0.3);
        p.push(x, Vec3::zeros(), rng.uniform(0.1, 2.0), false);
    }
    p.push(Vec3::new(1.0, 1.0, 0.0), Vec3::zeros(), 1.0, true);
    let x = p.x.clone();
    let normal = rng.vec3(-1.0, 1.0).normalize();
    let radial = normal.cross(&rng.vec3(-1.0, 1.0)).normalize();
    let radius = rng.uniform(0.5, 1.5);
    let dist = |a: usize, b: usize| (x[a] - x[b]).norm();
    let list = vec![
        NamedConstraint::hard(
            "wire",
            Constraint::OnCircle(OnCircle {
                particle: 0,
                center: x[0] - radius * radial,
                normal,
                radius,
            }),
        ),
        NamedConstraint::hard(
            "links",
            Constraint::Rods(Rods {
                pairs: vec![[0, 1], [1, 2], [4, 1]],
                lengths: vec![dist(0, 1), dist(1, 2), dist(4, 1)],
            }),
        ),
        NamedConstraint::hard(
            "table",
            Constraint::OnPlane(OnPlane {
                particle: 2,
                point: x[2],
                normal: rng.vec3(-1.0, 1.0).normalize(),
            }),
        ),
        NamedConstraint::hard(
            "rail",
            Constraint::OnLine(OnLine::new(3, x[3], rng.vec3(-1.0, 1.0).normalize())),
        ),
        NamedConstraint::hard(
            "rod",
            Constraint::Distance(Distance {
                particles: [2, 3],
                length: dist(2, 3),
            }),
        ),
    ];
    let forces = vec![
        named(
            "gravity",
            Force::Gravity(Gravity {
                g: Vec3::new(0.0, -9.81, 0.0),
            }),
        ),
        named(
            "push",
            Force::Constant(ConstantForce {
                particles: vec![0, 1, 2, 3],
                force: rng.vec3(-5.0, 5.0),
            }),
        ),
    ];
    let mut sys = ParticleSystem::new(p, forces, vec![]);
    sys.set_constraints(list).unwrap_or_else(|e| panic!("{e}"));
    sys
}

/// Random velocities projected onto J v = 0 in the mass metric:
/// v - W J^T (J W J^T)^-1 J v.
fn tangent_velocities(sys: &mut ParticleSystem, rng: &mut Rng) -> Vec<Vec3> {
    let n = sys.len();
    let w = sys.particles.inv_mass.clone();
    let v: Vec<Vec3> = (0..n)
        .map(|i| {
            if w[i] > 0.0 {
                rng.vec3(-2.0, 2.0)
            } else {
                Vec3::zeros()
            }
        })
        .collect();
    let x = sys.particles.x.clone();
    sys.constraints_mut().eval(0.0, &x, &v);
    let rows = sys.constraints().last_rows();
    let m = rows.len();
    let mut j = DMatrix::<f64>::zeros(m, 3 * n);
    for (r, row) in rows.iter().enumerate() {
        for (i, g) in row.entries() {
            for d in 0..3 {
                j[(r, 3 * i + d)] += g[d];
            }
        }
    }
    let wm = DMatrix::from_diagonal(&DVector::from_fn(3 * n, |k, _| w[k / 3]));
    let vq = DVector::from_fn(3 * n, |k, _| v[k / 3][k % 3]);
    let a = &j * &wm * j.transpose();
    let lambda = a.cholesky().expect("full rank").solve(&(&j * &vq));
    let vt = &vq - &wm * j.transpose() * lambda;
    let out: Vec<Vec3> = (0..n)
        .map(|i| Vec3::new(vt[3 * i], vt[3 * i + 1], vt[3 * i + 2]))
        .collect();
    // Check the projection: C_dot = J v = 0.
    let jv = &j * &vt;
    assert!(jv.amax() < 1e-12 * vq.amax(), "J v = {}", jv.amax());
    out
}

#[test]
fn the_constraint_force_does_no_work_when_c_dot_is_zero() {
    let mut rng = Rng::new(0x0_0ec);
    let mut largest = 0.0f64;
    for case in 0..50 {
        let mut sys = system(&mut rng);
        let v = tangent_velocities(&mut sys, &mut rng);
        sys.particles.v.copy_from_slice(&v);
        let mut a = vec![Vec3::zeros(); sys.len()];
        sys.derive_current(&mut a);
        let q = sys.constraints().force();
        let power: f64 = q.iter().zip(&v).map(|(q, v)| q.dot(v)).sum();
        let scale: f64 = q.iter().zip(&v).map(|(q, v)| q.norm() * v.norm()).sum();
        assert!(
            scale > 1e-3,
            "case {case}: no constraint force to test ({scale})"
        );
        let relative = power.abs() / scale;
        largest = largest.max(relative);
        assert!(
            relative < 1e-12,
            "case {case}: Q_hat . q_dot = {power:e} against a scale of {scale:e}"
        );
        // The accelerations keep the constraints: C_ddot = J a + J_dot v = 0 (C = C_dot = 0,
        // so the feedback adds nothing), to the solve's tolerance.
        let rows = sys.constraints().last_rows().to_vec();
        for (r, row) in rows.iter().enumerate() {
            let c_ddot = row.dot(&a) + row.jdot_qdot;
            assert!(
                c_ddot.abs() < 1e-7,
                "case {case} row {r}: C_ddot = {c_ddot:e}"
            );
        }
    }
    println!("largest |Q_hat . q_dot| / sum |Q_hat_i| |v_i|: {largest:.2e}");
}
