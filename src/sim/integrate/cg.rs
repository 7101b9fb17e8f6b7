//! Conjugate gradient with a block-Jacobi preconditioner and Baraff-Witkin's filter for
//! pinned particles and particles in resting contact.

use super::matrix::SystemMatrix;
use crate::sim::lanes::{chunks, Lanes};
use crate::sim::{Mat3, Vec3};
use serde::Serialize;

/// How a solve went. A solve that stops early (the iteration cap, or a breakdown) still
/// leaves its last iterate in the solution buffer: started from zero on a symmetric
/// positive definite system, every CG iterate x has b^T x > 0, so it is a descent
/// direction for the problem Newton's method minimizes, and the caller may use it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CgReport {
    pub iters: u32,
    /// Relative residual |b - A x| / |b| (as tracked by the recurrence).
    pub residual: f64,
    /// Whether the residual reached the tolerance.
    pub converged: bool,
    /// Whether the iteration stopped at a breakdown: r^T z <= 0 or p^T A p <= 0, which a
    /// symmetric positive definite matrix and preconditioner never give (short of rounding).
    pub breakdown: bool,
}

/// A solve that met a non-finite value; the solution buffer holds no usable answer.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum CgError {
    #[error("conjugate gradient met a non-finite value at iteration {iter}")]
    NonFinite { iter: u32 },
}

/// Baraff and Witkin's filter S: the particles whose velocity change is constrained, each
/// with its 3x3 projector onto the directions it may still move in. A pinned particle has
/// S = 0; a particle in resting contact with a plane of normal n has S = I - n n^T (and the
/// product over two planes). Every other particle is unconstrained (S = I) and costs
/// nothing: the filter touches only the listed particles.
#[derive(Clone, Debug, Default)]
pub struct Filter {
    ids: Vec<u32>,
    s: Vec<Mat3>,
    /// How many of the entries are pinned particles (they come first).
    pinned: usize,
}

impl Filter {
    /// The filter of the pinned particles alone; room is reserved for every particle, so
    /// adding contacts later allocates nothing.
    pub fn pinned(pinned: &[bool]) -> Self {
        let mut f = Filter {
            ids: Vec::with_capacity(pinned.len()),
            s: Vec::with_capacity(pinned.len()),
            pinned: 0,
        };
        for (i, _) in pinned.iter().enumerate().filter(|(_, &p)| p) {
            f.ids.push(i as u32);
            f.s.push(Mat3::zeros());
        }
        f.pinned = f.ids.len();
        f
    }

    /// Drops every constraint but the pinned particles'.
    pub fn clear_contacts(&mut self) {
        self.ids.truncate(self.pinned);
        self.s.truncate(self.pinned);
    }

    /// Constrains particle `i` to move only within the range of `s` (a projector).
    pub fn push(&mut self, i: usize, s: Mat3) {
        self.ids.push(i as u32);
        self.s.push(s);
    }

    /// The projector of the last pushed constraint, to combine a second plane into it.
    pub fn last_mut(&mut self) -> Option<&mut Mat3> {
        if self.ids.len() > self.pinned {
            self.s.last_mut()
        } else {
            None
        }
    }

    /// The constrained particles in contact (not pinned), with their projectors.
    pub fn contacts(&self) -> impl Iterator<Item = (usize, &Mat3)> {
        self.ids[self.pinned..]
            .iter()
            .zip(&self.s[self.pinned..])
            .map(|(&i, s)| (i as usize, s))
    }

    /// v <- S v.
    #[inline]
    pub fn apply(&self, v: &mut [Vec3]) {
        for (&i, s) in self.ids.iter().zip(&self.s) {
            let vi = &mut v[i as usize];
            *vi = s * *vi;
        }
    }
}

/// Scratch memory for solving A x = b with A symmetric positive definite on the range of the
/// filter.
#[derive(Clone, Debug)]
pub struct Cg {
    r: Vec<Vec3>,
    z: Vec<Vec3>,
    p: Vec<Vec3>,
    q: Vec<Vec3>,
    partials: Vec<f64>,
    partials2: Vec<[f64; 2]>,
}

/// Where a solve starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Start {
    /// From x = 0.
    Zero,
    /// From the x the caller left in the solution buffer (in the range of the filter): a
    /// warm start. It is kept only when it lowers the quadratic 1/2 x^T A x - b^T x below
    /// its value at zero, so that every iterate is still a descent direction; otherwise
    /// the solve starts from zero.
    Given,
}

impl Cg {
    pub fn new(n: usize) -> Self {
        let z = vec![Vec3::zeros(); n];
        Cg {
            r: z.clone(),
            z: z.clone(),
            p: z.clone(),
            q: z,
            partials: vec![0.0; chunks(n).max(1)],
            partials2: vec![[0.0; 2]; chunks(n).max(1)],
        }
    }

    /// Solves S A S x = S b from `start`: x stays in the range of the filter (the rows of
    /// pinned particles exactly zero, those in contact tangent to their plane) at every
    /// iteration. Stops at the relative tolerance |S (b - A x)| <= tol |S b|, at
    /// `max_iter` iterations, or at a breakdown, and says which in the report; only a
    /// non-finite value is an error. The preconditioner is `a.inv_diag` (block Jacobi).
    ///
    /// Every pass is fused (the product with its dot product; the update of x and r with
    /// the preconditioner and both dot products) and runs on `lanes` in fixed chunks, so
    /// the result is the same bit for bit on any number of threads.
    #[allow(clippy::too_many_arguments)]
    pub fn solve(
        &mut self,
        a: &mut SystemMatrix,
        b: &[Vec3],
        x: &mut [Vec3],
        start: Start,
        filter: &Filter,
        tol: f64,
        max_iter: u32,
        lanes: &Lanes,
    ) -> Result<CgReport, CgError> {
        self.r.copy_from_slice(b);
        filter.apply(&mut self.r);
        // Solve for b / |b| and scale the answer back: a right-hand side near the bottom
        // of the floating-point range (a system that has all but come to rest) would
        // otherwise underflow in the dot products and look like a breakdown.
        let largest = self.r.iter().map(|r| r.amax()).fold(0.0, f64::max);
        if !largest.is_finite() {
            return Err(CgError::NonFinite { iter: 0 });
        }
        if largest < f64::MIN_POSITIVE {
            x.fill(Vec3::zeros());
            return Ok(CgReport {
                converged: true,
                ..CgReport::default()
            });
        }
        for r in self.r.iter_mut() {
            *r /= largest;
        }
        let unit = dot(&self.r, &self.r).sqrt();
        for r in self.r.iter_mut() {
            *r /= unit;
        }
        let b_norm = largest * unit;
        let mut warm = false;
        if start == Start::Given && x.iter().all(|v| v.iter().all(|e| e.is_finite())) {
            // r0 = b - A x0 (scaled), kept when x0 . (b + r0) > 0: then the quadratic is
            // -1/2 x0 . (b + r0) < 0 there.
            for xi in x.iter_mut() {
                *xi /= b_norm;
            }
            a.mul(x, &mut self.q, lanes);
            filter.apply(&mut self.q);
            let mut gain = 0.0;
            for ((zi, ri), (qi, xi)) in self
                .z
                .iter_mut()
                .zip(&self.r)
                .zip(self.q.iter().zip(x.iter()))
            {
                *zi = ri - qi;
                gain += xi.dot(&(ri + *zi));
            }
            if gain > 0.0 && gain.is_finite() {
                warm = true;
                self.r.copy_from_slice(&self.z);
            }
        }
        if !warm {
            x.fill(Vec3::zeros());
        }
        let inv = &a.inv_diag;
        let [rr, mut rz] = lanes.map(&mut self.z, &mut self.partials2, |rows, z| {
            let mut s = [0.0; 2];
            for (k, i) in rows.enumerate() {
                let ri = self.r[i];
                z[k] = inv[i] * ri;
                s[0] += ri.norm_squared();
                s[1] += ri.dot(&z[k]);
            }
            s
        });
        filter.apply(&mut self.z);
        self.p.copy_from_slice(&self.z);
        let mut report = CgReport {
            residual: rr.sqrt(),
            ..CgReport::default()
        };
        if rz.is_nan() {
            return Err(CgError::NonFinite { iter: 0 });
        }
        if report.residual <= tol {
            report.converged = true;
            scale(x, b_norm);
            return Ok(report);
        }
        if rz <= 0.0 {
            report.breakdown = true;
            scale(x, b_norm);
            return Ok(report);
        }
        for iter in 1..=max_iter {
            let pap = a.mul(&self.p, &mut self.q, lanes);
            filter.apply(&mut self.q);
            if !pap.is_finite() {
                return Err(CgError::NonFinite { iter });
            }
            if pap <= 0.0 {
                report.breakdown = true;
                break;
            }
            let alpha = rz / pap;
            let (p, q) = (&self.p, &self.q);
            let inv = &a.inv_diag;
            let [rr, rz_next] = lanes.map3(
                x,
                &mut self.r,
                &mut self.z,
                &mut self.partials2,
                |rows, x, r, z| {
                    let mut s = [0.0; 2];
                    for (k, i) in rows.enumerate() {
                        x[k] += alpha * p[i];
                        r[k] -= alpha * q[i];
                        z[k] = inv[i] * r[k];
                        s[0] += r[k].norm_squared();
                        s[1] += r[k].dot(&z[k]);
                    }
                    s
                },
            );
            report.iters = iter;
            report.residual = rr.sqrt();
            if report.residual <= tol {
                report.converged = true;
                break;
            }
            // r is in the range of the filter, so r . S z = r . z: the dot product fused
            // above is the filtered one.
            filter.apply(&mut self.z);
            if !rz_next.is_finite() {
                return Err(CgError::NonFinite { iter });
            }
            if rz_next <= 0.0 {
                report.breakdown = true;
                break;
            }
            let beta = rz_next / rz;
            rz = rz_next;
            let z = &self.z;
            lanes.map(&mut self.p, &mut self.partials, |rows, p| {
                for (k, i) in rows.enumerate() {
                    p[k] = z[i] + beta * p[k];
                }
                0.0
            });
        }
        scale(x, b_norm);
        Ok(report)
    }
}

fn dot(a: &[Vec3], b: &[Vec3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x.dot(y)).sum()
}

fn scale(x: &mut [Vec3], by: f64) {
    for xi in x.iter_mut() {
        *xi *= by;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::integrate::EdgeBlock;

    /// A matrix with the given diagonal blocks and off-diagonal blocks c_e I per edge, and
    /// the plain block-Jacobi preconditioner.
    fn matrix(diag: &[Mat3], edges: &[[u32; 2]], coupling: &[f64]) -> SystemMatrix {
        let mut a = SystemMatrix::new(diag.len(), edges);
        for (b, &c) in a.blocks.iter_mut().zip(coupling) {
            *b = EdgeBlock {
                n: Vec3::x(),
                alpha: -c,
                beta: 0.0,
            };
        }
        a.diag.copy_from_slice(diag);
        for (inv, d) in a.inv_diag.iter_mut().zip(diag) {
            *inv = d.try_inverse().unwrap();
        }
        a
    }

    fn serial() -> Lanes {
        Lanes::serial()
    }

    #[test]
    fn solves_a_spd_system_and_keeps_pinned_rows_zero() {
        // A chain of three blocks: SPD tridiagonal.
        let mut a = matrix(
            &[Mat3::identity() * 4.0; 3],
            &[[0, 1], [1, 2]],
            &[-1.0, -1.0],
        );
        let b = [
            Vec3::new(1.0, 2.0, 3.0),
            Vec3::new(0.0, -1.0, 0.5),
            Vec3::new(2.0, 0.0, 1.0),
        ];
        let mut x = [Vec3::zeros(); 3];
        let mut cg = Cg::new(3);
        let pinned = [false, false, true];
        let filter = Filter::pinned(&pinned);
        let rep = cg
            .solve(
                &mut a,
                &b,
                &mut x,
                Start::Zero,
                &filter,
                1e-12,
                100,
                &serial(),
            )
            .unwrap();
        assert!(rep.iters <= 6 && rep.converged && !rep.breakdown);
        assert_eq!(x[2], Vec3::zeros());
        // Free rows satisfy A x = b with the pinned column removed.
        let mut y = [Vec3::zeros(); 3];
        a.mul(&x, &mut y, &serial());
        for i in 0..2 {
            assert!((y[i] - b[i]).norm() < 1e-10);
        }
    }

    #[test]
    fn a_warm_start_at_the_answer_takes_no_iteration_and_a_bad_one_is_dropped() {
        let mut a = matrix(
            &[Mat3::identity() * 4.0; 3],
            &[[0, 1], [1, 2]],
            &[-1.0, -1.0],
        );
        let b = [
            Vec3::new(1.0, 2.0, 3.0),
            Vec3::new(0.0, -1.0, 0.5),
            Vec3::new(2.0, 0.0, 1.0),
        ];
        let filter = Filter::pinned(&[false; 3]);
        let mut cg = Cg::new(3);
        let mut x = [Vec3::zeros(); 3];
        cg.solve(
            &mut a,
            &b,
            &mut x,
            Start::Zero,
            &filter,
            1e-14,
            100,
            &serial(),
        )
        .unwrap();
        let answer = x;
        let rep = cg
            .solve(
                &mut a,
                &b,
                &mut x,
                Start::Given,
                &filter,
                1e-10,
                100,
                &serial(),
            )
            .unwrap();
        assert!(rep.converged && rep.iters == 0, "{rep:?}");
        assert_eq!(x, answer);
        // A start that raises the quadratic above its value at zero (here -2 x*) is
        // dropped: the solve is the one from zero, iteration for iteration.
        let mut bad = answer.map(|v| -2.0 * v);
        let from_bad = cg
            .solve(
                &mut a,
                &b,
                &mut bad,
                Start::Given,
                &filter,
                1e-12,
                100,
                &serial(),
            )
            .unwrap();
        let mut zero = [Vec3::zeros(); 3];
        let from_zero = cg
            .solve(
                &mut a,
                &b,
                &mut zero,
                Start::Zero,
                &filter,
                1e-12,
                100,
                &serial(),
            )
            .unwrap();
        assert_eq!(from_bad, from_zero);
        assert_eq!(bad, zero);
    }

    #[test]
    fn regression_tiny_right_hand_side_is_solved_not_a_breakdown() {
        // A stiff system at rest to within 1e-160: |b|^2 is still representable, but
        // p^T A p ~ |b|^2 / 1e6 underflowed to 0 and was reported as a breakdown.
        let mut a = matrix(&[Mat3::identity() * 1e6; 2], &[[0, 1]], &[-1e5]);
        let b = [Vec3::new(1e-160, 0.0, 0.0), Vec3::new(0.0, 2e-160, 0.0)];
        let mut x = [Vec3::zeros(); 2];
        let filter = Filter::pinned(&[false, false]);
        Cg::new(2)
            .solve(
                &mut a,
                &b,
                &mut x,
                Start::Zero,
                &filter,
                1e-12,
                20,
                &serial(),
            )
            .unwrap();
        let mut y = [Vec3::zeros(); 2];
        a.mul(&x, &mut y, &serial());
        for i in 0..2 {
            assert!((y[i] - b[i]).norm() <= 1e-12 * 2e-160, "{:?}", y[i]);
        }
    }

    #[test]
    fn indefinite_matrix_is_a_breakdown_not_an_answer() {
        // The block preconditioner of diag(1, -1, 1) is indefinite too: r^T z < 0 at once.
        let mut a = matrix(&[Mat3::from_diagonal(&Vec3::new(1.0, -1.0, 1.0))], &[], &[]);
        let b = [Vec3::new(0.0, 1.0, 0.0)];
        let mut x = [Vec3::zeros()];
        let filter = Filter::pinned(&[false]);
        let rep = Cg::new(1)
            .solve(
                &mut a,
                &b,
                &mut x,
                Start::Zero,
                &filter,
                1e-10,
                10,
                &serial(),
            )
            .unwrap();
        assert!(rep.breakdown && !rep.converged, "{rep:?}");
        assert_eq!(rep.iters, 0);
        assert_eq!(x[0], Vec3::zeros());
    }

    #[test]
    fn indefinite_coupling_is_a_breakdown_at_p_a_p_and_keeps_the_iterate() {
        // Positive diagonal blocks (so r^T z > 0) coupled into an indefinite matrix: the
        // 2x2 [[1, 2], [2, 1]] per axis has eigenvalues 3 and -1.
        let mut a = matrix(&[Mat3::identity(); 2], &[[0, 1]], &[2.0]);
        let b = [Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
        let mut x = [Vec3::zeros(); 2];
        let filter = Filter::pinned(&[false, false]);
        let rep = Cg::new(2)
            .solve(
                &mut a,
                &b,
                &mut x,
                Start::Zero,
                &filter,
                1e-12,
                10,
                &serial(),
            )
            .unwrap();
        // b lies in the eigenvalue -1 space: p^T A p = -|p|^2 at the first iteration.
        assert!(rep.breakdown && !rep.converged, "{rep:?}");
        assert_eq!(rep.iters, 0);
    }

    #[test]
    fn the_iteration_cap_keeps_a_descent_iterate() {
        // A 1-D Laplacian chain of 30 blocks needs ~30 iterations; stop after 3.
        let n = 30;
        let edges: Vec<[u32; 2]> = (0..n as u32 - 1).map(|i| [i, i + 1]).collect();
        let mut a = matrix(
            &vec![Mat3::identity() * 2.001; n],
            &edges,
            &vec![-1.0; n - 1],
        );
        let b: Vec<Vec3> = (0..n)
            .map(|i| Vec3::new(1.0, (i as f64).sin(), 0.5))
            .collect();
        let mut x = vec![Vec3::zeros(); n];
        let filter = Filter::pinned(&vec![false; n]);
        let rep = Cg::new(n)
            .solve(
                &mut a,
                &b,
                &mut x,
                Start::Zero,
                &filter,
                1e-12,
                3,
                &serial(),
            )
            .unwrap();
        assert!(
            !rep.converged && !rep.breakdown && rep.iters == 3,
            "{rep:?}"
        );
        // CG lowers the quadratic 1/2 x^T A x - b^T x below its value 0 at the start (its
        // residual need not fall), so b^T x > 1/2 x^T A x > 0: a descent direction.
        let mut ax = vec![Vec3::zeros(); n];
        let xax = a.mul(&x, &mut ax, &serial());
        let btx: f64 = b.iter().zip(&x).map(|(b, x)| b.dot(x)).sum();
        assert!(
            btx > 0.5 * xax && xax > 0.0,
            "b^T x = {btx}, x^T A x = {xax}"
        );
    }

    #[test]
    fn a_contact_filter_keeps_the_solution_tangent_to_its_plane() {
        let mut a = matrix(&[Mat3::identity() * 3.0; 2], &[[0, 1]], &[-1.0]);
        let b = [Vec3::new(1.0, -2.0, 0.5), Vec3::new(0.0, 1.0, 1.0)];
        let mut filter = Filter::pinned(&[false, false]);
        let n = Vec3::y();
        filter.push(0, Mat3::identity() - n * n.transpose());
        let mut x = [Vec3::zeros(); 2];
        let rep = Cg::new(2)
            .solve(
                &mut a,
                &b,
                &mut x,
                Start::Zero,
                &filter,
                1e-13,
                20,
                &serial(),
            )
            .unwrap();
        assert!(rep.converged);
        assert_eq!(x[0].y, 0.0);
        // The filtered rows satisfy S (A x - b) = 0.
        let mut y = [Vec3::zeros(); 2];
        a.mul(&x, &mut y, &serial());
        let mut r = [y[0] - b[0], y[1] - b[1]];
        filter.apply(&mut r);
        assert!(r[0].norm() < 1e-12 && r[1].norm() < 1e-12, "{r:?}");
    }

    #[test]
    fn a_solve_on_a_pool_is_the_serial_solve_bit_for_bit() {
        let n = 3000;
        let edges: Vec<[u32; 2]> = (0..n as u32 - 1)
            .map(|i| [i, i + 1])
            .chain((0..n as u32 - 40).map(|i| [i, i + 40]))
            .collect();
        let coupling: Vec<f64> = (0..edges.len())
            .map(|e| -1.0 - 0.01 * (e % 7) as f64)
            .collect();
        let diag: Vec<Mat3> = (0..n)
            .map(|i| Mat3::identity() * (4.2 + (i % 3) as f64))
            .collect();
        let b: Vec<Vec3> = (0..n)
            .map(|i| Vec3::new((i as f64).sin(), 1.0, (0.1 * i as f64).cos()))
            .collect();
        let filter = Filter::pinned(&(0..n).map(|i| i % 97 == 0).collect::<Vec<_>>());
        let run = |lanes: &Lanes| {
            let mut a = matrix(&diag, &edges, &coupling);
            let mut x = vec![Vec3::zeros(); n];
            let rep = Cg::new(n)
                .solve(&mut a, &b, &mut x, Start::Zero, &filter, 1e-10, 500, lanes)
                .unwrap();
            (rep, x)
        };
        let (rep, x) = run(&serial());
        assert!(rep.converged, "{rep:?}");
        for threads in [2, 4] {
            let (rep_p, x_p) = run(&Lanes::new(threads).unwrap());
            assert_eq!(rep, rep_p);
            assert!(x.iter().zip(&x_p).all(|(a, b)| a
                .iter()
                .zip(b.iter())
                .all(|(p, q)| p.to_bits() == q.to_bits())));
        }
    }
}
