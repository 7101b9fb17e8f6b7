//! Conjugate gradient with a block-Jacobi preconditioner and Baraff-Witkin's filter for
//! pinned particles and particles in resting contact.

use crate::sim::sparse::BlockSparse;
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
    precond: Vec<Mat3>,
}

fn dot(a: &[Vec3], b: &[Vec3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x.dot(y)).sum()
}

impl Cg {
    pub fn new(n: usize) -> Self {
        let z = vec![Vec3::zeros(); n];
        Cg {
            r: z.clone(),
            z: z.clone(),
            p: z.clone(),
            q: z,
            precond: vec![Mat3::identity(); n],
        }
    }

    /// Solves S A S x = S b, starting from x = 0: x stays in the range of the filter (the
    /// rows of pinned particles exactly zero, those in contact tangent to their plane) at
    /// every iteration. Stops at the relative tolerance, at `max_iter` iterations, or at a
    /// breakdown, and says which in the report; only a non-finite value is an error.
    pub fn solve(
        &mut self,
        a: &BlockSparse,
        b: &[Vec3],
        x: &mut [Vec3],
        filter: &Filter,
        tol: f64,
        max_iter: u32,
    ) -> Result<CgReport, CgError> {
        for (m, d) in self.precond.iter_mut().zip(&a.diag) {
            *m = d.try_inverse().unwrap_or_else(|| {
                Mat3::from_diagonal(&d.diagonal().map(|e| if e != 0.0 { 1.0 / e } else { 1.0 }))
            });
        }
        x.fill(Vec3::zeros());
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
        self.precondition();
        filter.apply(&mut self.z);
        self.p.copy_from_slice(&self.z);
        let mut rz = dot(&self.r, &self.z);
        let mut report = CgReport {
            residual: 1.0,
            ..CgReport::default()
        };
        if rz.is_nan() {
            return Err(CgError::NonFinite { iter: 0 });
        }
        if rz <= 0.0 {
            report.breakdown = true;
            return Ok(report);
        }
        for iter in 1..=max_iter {
            a.mul(&self.p, &mut self.q);
            filter.apply(&mut self.q);
            let pap = dot(&self.p, &self.q);
            if !pap.is_finite() {
                return Err(CgError::NonFinite { iter });
            }
            if pap <= 0.0 {
                report.breakdown = true;
                break;
            }
            let alpha = rz / pap;
            for ((xi, pi), (ri, qi)) in x
                .iter_mut()
                .zip(&self.p)
                .zip(self.r.iter_mut().zip(&self.q))
            {
                *xi += alpha * pi;
                *ri -= alpha * qi;
            }
            report.iters = iter;
            report.residual = dot(&self.r, &self.r).sqrt();
            if report.residual <= tol {
                report.converged = true;
                break;
            }
            self.precondition();
            filter.apply(&mut self.z);
            let rz_next = dot(&self.r, &self.z);
            if !rz_next.is_finite() {
                return Err(CgError::NonFinite { iter });
            }
            if rz_next <= 0.0 {
                report.breakdown = true;
                break;
            }
            let beta = rz_next / rz;
            rz = rz_next;
            for (pi, zi) in self.p.iter_mut().zip(&self.z) {
                *pi = zi + beta * *pi;
            }
        }
        for xi in x.iter_mut() {
            *xi *= b_norm;
        }
        Ok(report)
    }

    /// z = P r with the block-Jacobi preconditioner.
    #[inline]
    fn precondition(&mut self) {
        for ((zi, m), ri) in self.z.iter_mut().zip(&self.precond).zip(&self.r) {
            *zi = m * ri;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_spd_system_and_keeps_pinned_rows_zero() {
        // A chain of three blocks: SPD tridiagonal.
        let mut a = BlockSparse::new(3, &[[0, 1], [1, 2]]);
        for d in &mut a.diag {
            *d = Mat3::identity() * 4.0;
        }
        for k in 0..2 {
            a.upper[k] = Mat3::identity() * -1.0;
            a.lower[k] = Mat3::identity() * -1.0;
        }
        let b = [
            Vec3::new(1.0, 2.0, 3.0),
            Vec3::new(0.0, -1.0, 0.5),
            Vec3::new(2.0, 0.0, 1.0),
        ];
        let mut x = [Vec3::zeros(); 3];
        let mut cg = Cg::new(3);
        let pinned = [false, false, true];
        let rep = cg
            .solve(&a, &b, &mut x, &Filter::pinned(&pinned), 1e-12, 100)
            .unwrap();
        assert!(rep.iters <= 6 && rep.converged && !rep.breakdown);
        assert_eq!(x[2], Vec3::zeros());
        // Free rows satisfy A x = b with the pinned column removed.
        let mut y = [Vec3::zeros(); 3];
        a.mul(&x, &mut y);
        for i in 0..2 {
            assert!((y[i] - b[i]).norm() < 1e-10);
        }
    }

    #[test]
    fn regression_tiny_right_hand_side_is_solved_not_a_breakdown() {
        // A stiff system at rest to within 1e-160: |b|^2 is still representable, but
        // p^T A p ~ |b|^2 / 1e6 underflowed to 0 and was reported as a breakdown.
        let mut a = BlockSparse::new(2, &[[0, 1]]);
        a.diag[0] = Mat3::identity() * 1e6;
        a.diag[1] = Mat3::identity() * 1e6;
        a.upper[0] = Mat3::identity() * -1e5;
        a.lower[0] = Mat3::identity() * -1e5;
        let b = [Vec3::new(1e-160, 0.0, 0.0), Vec3::new(0.0, 2e-160, 0.0)];
        let mut x = [Vec3::zeros(); 2];
        Cg::new(2)
            .solve(&a, &b, &mut x, &Filter::pinned(&[false, false]), 1e-12, 20)
            .unwrap();
        let mut y = [Vec3::zeros(); 2];
        a.mul(&x, &mut y);
        for i in 0..2 {
            assert!((y[i] - b[i]).norm() <= 1e-12 * 2e-160, "{:?}", y[i]);
        }
    }

    #[test]
    fn indefinite_matrix_is_a_breakdown_not_an_answer() {
        // The block preconditioner of diag(1, -1, 1) is indefinite too: r^T z < 0 at once.
        let mut a = BlockSparse::new(1, &[]);
        a.diag[0] = Mat3::from_diagonal(&Vec3::new(1.0, -1.0, 1.0));
        let b = [Vec3::new(0.0, 1.0, 0.0)];
        let mut x = [Vec3::zeros()];
        let rep = Cg::new(1)
            .solve(&a, &b, &mut x, &Filter::pinned(&[false]), 1e-10, 10)
            .unwrap();
        assert!(rep.breakdown && !rep.converged, "{rep:?}");
        assert_eq!(rep.iters, 0);
        assert_eq!(x[0], Vec3::zeros());
    }

    #[test]
    fn indefinite_coupling_is_a_breakdown_at_p_a_p_and_keeps_the_iterate() {
        // Positive diagonal blocks (so r^T z > 0) coupled into an indefinite matrix: the
        // 2x2 [[1, 2], [2, 1]] per axis has eigenvalues 3 and -1.
        let mut a = BlockSparse::new(2, &[[0, 1]]);
        a.diag[0] = Mat3::identity();
        a.diag[1] = Mat3::identity();
        a.upper[0] = Mat3::identity() * 2.0;
        a.lower[0] = Mat3::identity() * 2.0;
        let b = [Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
        let mut x = [Vec3::zeros(); 2];
        let rep = Cg::new(2)
            .solve(&a, &b, &mut x, &Filter::pinned(&[false, false]), 1e-12, 10)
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
        let mut a = BlockSparse::new(n, &edges);
        a.diag.fill(Mat3::identity() * 2.001);
        a.upper.fill(-Mat3::identity());
        a.lower.fill(-Mat3::identity());
        let b: Vec<Vec3> = (0..n)
            .map(|i| Vec3::new(1.0, (i as f64).sin(), 0.5))
            .collect();
        let mut x = vec![Vec3::zeros(); n];
        let rep = Cg::new(n)
            .solve(&a, &b, &mut x, &Filter::pinned(&vec![false; n]), 1e-12, 3)
            .unwrap();
        assert!(
            !rep.converged && !rep.breakdown && rep.iters == 3,
            "{rep:?}"
        );
        // CG lowers the quadratic 1/2 x^T A x - b^T x below its value 0 at the start (its
        // residual need not fall), so b^T x > 1/2 x^T A x > 0: a descent direction.
        let mut ax = vec![Vec3::zeros(); n];
        a.mul(&x, &mut ax);
        let btx: f64 = b.iter().zip(&x).map(|(b, x)| b.dot(x)).sum();
        let xax: f64 = x.iter().zip(&ax).map(|(x, y)| x.dot(y)).sum();
        assert!(
            btx > 0.5 * xax && xax > 0.0,
            "b^T x = {btx}, x^T A x = {xax}"
        );
    }

    #[test]
    fn a_contact_filter_keeps_the_solution_tangent_to_its_plane() {
        let mut a = BlockSparse::new(2, &[[0, 1]]);
        a.diag[0] = Mat3::identity() * 3.0;
        a.diag[1] = Mat3::identity() * 3.0;
        a.upper[0] = -Mat3::identity();
        a.lower[0] = -Mat3::identity();
        let b = [Vec3::new(1.0, -2.0, 0.5), Vec3::new(0.0, 1.0, 1.0)];
        let mut filter = Filter::pinned(&[false, false]);
        let n = Vec3::y();
        filter.push(0, Mat3::identity() - n * n.transpose());
        let mut x = [Vec3::zeros(); 2];
        let rep = Cg::new(2)
            .solve(&a, &b, &mut x, &filter, 1e-13, 20)
            .unwrap();
        assert!(rep.converged);
        assert_eq!(x[0].y, 0.0);
        // The filtered rows satisfy S (A x - b) = 0.
        let mut y = [Vec3::zeros(); 2];
        a.mul(&x, &mut y);
        let mut r = [y[0] - b[0], y[1] - b[1]];
        filter.apply(&mut r);
        assert!(r[0].norm() < 1e-12 && r[1].norm() < 1e-12, "{r:?}");
    }
}
