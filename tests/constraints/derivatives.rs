//! Every constraint kind's rows against central finite differences at random states: J
//! against dC/dx, C_dot against dC/dt along the motion (with a moving target's explicit
//! time derivative), J_dot q_dot against d(J q_dot)/dt along the motion.

use crate::common::Rng;
use particled::sim::constraint::{
    Constraint, Distance, OnCircle, OnLine, OnPlane, Rods, Row, ToPoint,
};
use particled::sim::Vec3;

const N: usize = 4;
const EPS: f64 = 1e-6;
/// Largest accepted |analytic - finite difference| relative to the quantity's scale.
const TOL: f64 = 1e-6;
const CASES: usize = 200;

fn eval(c: &Constraint, t: f64, x: &[Vec3], v: &[Vec3]) -> Vec<Row> {
    let mut rows = vec![Row::zero(); c.rows()];
    c.eval(t, x, v, &mut rows);
    rows
}

fn unit(rng: &mut Rng) -> Vec3 {
    loop {
        let d = rng.vec3(-1.0, 1.0);
        if d.norm() > 0.2 {
            return d.normalize();
        }
    }
}

/// A random constraint of kind `k` on the particles at `x` (away from its singular
/// configurations: the circle's axis, coincident rod ends).
fn random(k: usize, rng: &mut Rng) -> Constraint {
    match k {
        0 => Constraint::OnLine(OnLine::new(1, rng.vec3(-1.0, 1.0), unit(rng))),
        1 => Constraint::OnPlane(OnPlane {
            particle: 2,
            point: rng.vec3(-1.0, 1.0),
            normal: unit(rng),
        }),
        2 => Constraint::OnCircle(OnCircle {
            particle: 0,
            center: rng.vec3(-0.2, 0.2) + Vec3::new(3.0, 0.0, 0.0),
            normal: unit(rng),
            radius: rng.uniform(0.5, 2.0),
        }),
        3 => Constraint::Distance(Distance {
            particles: [0, 3],
            length: rng.uniform(0.1, 2.0),
        }),
        4 => Constraint::Rods(Rods {
            pairs: vec![[0, 1], [1, 2], [2, 3]],
            lengths: vec![0.5, 1.0, 1.5],
        }),
        _ => Constraint::ToPoint(ToPoint {
            particle: 3,
            point: rng.vec3(-1.0, 1.0),
            velocity: rng.vec3(-2.0, 2.0),
            since: rng.uniform(0.0, 1.0),
        }),
    }
}

/// Particles 1 apart at least (rods well defined), velocities O(1).
fn state(rng: &mut Rng) -> (Vec<Vec3>, Vec<Vec3>) {
    let x: Vec<Vec3> = (0..N)
        .map(|i| Vec3::new(i as f64, 0.0, 0.0) + rng.vec3(-0.3, 0.3))
        .collect();
    let v = (0..N).map(|_| rng.vec3(-2.0, 2.0)).collect();
    (x, v)
}

fn close(a: f64, b: f64, scale: f64) -> bool {
    (a - b).abs() <= TOL * scale.max(1.0)
}

#[test]
fn every_kind_matches_central_finite_differences_at_random_states() {
    let mut rng = Rng::new(0xc0_57_a1);
    let mut checked = [0usize; 6];
    for case in 0..CASES {
        let k = case % 6;
        let c = random(k, &mut rng);
        let (x, v) = state(&mut rng);
        let t = rng.uniform(0.0, 5.0);
        let rows = eval(&c, t, &x, &v);
        assert_eq!(rows.len(), c.rows());
        // J against dC/dx, entry by entry (particles a row does not touch have zero J).
        for p in 0..N {
            for d in 0..3 {
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[p][d] += EPS;
                xm[p][d] -= EPS;
                let (rp, rm) = (eval(&c, t, &xp, &v), eval(&c, t, &xm, &v));
                for (r, row) in rows.iter().enumerate() {
                    let fd = (rp[r].c - rm[r].c) / (2.0 * EPS);
                    let analytic: f64 = row
                        .entries()
                        .filter(|(i, _)| *i == p)
                        .map(|(_, j)| j[d])
                        .sum();
                    assert!(
                        close(analytic, fd, 1.0),
                        "{} row {r}: dC/dx[{p}][{d}] = {analytic}, finite difference {fd}",
                        c.kind_name()
                    );
                }
            }
        }
        // Along the motion x(s) = x + s v (velocities held), at time t + s.
        let xs = |s: f64| -> Vec<Vec3> { x.iter().zip(&v).map(|(x, v)| x + s * v).collect() };
        let (rp, rm) = (
            eval(&c, t + EPS, &xs(EPS), &v),
            eval(&c, t - EPS, &xs(-EPS), &v),
        );
        for (r, row) in rows.iter().enumerate() {
            let c_dot = (rp[r].c - rm[r].c) / (2.0 * EPS);
            assert!(
                close(row.c_dot, c_dot, row.c_dot.abs()),
                "{} row {r}: C_dot = {}, finite difference {c_dot}",
                c.kind_name(),
                row.c_dot
            );
            // d/ds (J(x(s)) v): the row's J at the displaced states, dotted with v.
            let jdot = (rp[r].dot(&v) - rm[r].dot(&v)) / (2.0 * EPS);
            assert!(
                close(row.jdot_qdot, jdot, row.jdot_qdot.abs()),
                "{} row {r}: J_dot q_dot = {}, finite difference {jdot}",
                c.kind_name(),
                row.jdot_qdot
            );
        }
        checked[k] += 1;
    }
    assert!(checked.iter().all(|&n| n >= 30), "{checked:?}");
}

/// The circle's two rows have unit, orthogonal gradients everywhere off its axis: J W J^T
/// is w I whatever the radius (the conditioning the two-row form was chosen for).
#[test]
fn the_circle_rows_are_orthonormal_at_any_radius() {
    let mut rng = Rng::new(7);
    for _ in 0..100 {
        let radius = 10f64.powf(rng.uniform(-3.0, 3.0));
        let c = Constraint::OnCircle(OnCircle {
            particle: 0,
            center: Vec3::zeros(),
            normal: unit(&mut rng),
            radius,
        });
        let x = vec![rng.vec3(-1.0, 1.0) * radius];
        let rows = eval(&c, 0.0, &x, &[Vec3::zeros()]);
        let (a, b) = (rows[0].j[0], rows[1].j[0]);
        assert!((a.norm() - 1.0).abs() < 1e-12 && (b.norm() - 1.0).abs() < 1e-12);
        assert!(a.dot(&b).abs() < 1e-12, "{}", a.dot(&b));
    }
}
