//! Conjugate gradient with a block-Jacobi preconditioner and Baraff-Witkin's filter for
//! pinned particles.

use crate::sim::sparse::BlockSparse;
use crate::sim::{Mat3, Vec3};
use serde::Serialize;

/// How a solve went.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CgReport {
    pub iters: u32,
    /// Relative residual |b - A x| / |b| (as tracked by the recurrence).
    pub residual: f64,
}

/// A solve that failed; the solution buffer holds no usable answer.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum CgError {
    #[error("conjugate gradient broke down at iteration {iter}: p^T A p = {pap:e} (matrix not positive definite)")]
    Breakdown { iter: u32, pap: f64 },
    #[error("conjugate gradient did not converge in {iters} iterations (relative residual {residual:e})")]
    NoConvergence { iters: u32, residual: f64 },
    #[error("conjugate gradient met a non-finite value at iteration {iter}")]
    NonFinite { iter: u32 },
}

/// Scratch memory for solving A x = b with A symmetric positive definite on the free
/// particles.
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

/// Zeroes the rows of pinned particles (the filter S).
#[inline]
fn filter(v: &mut [Vec3], pinned: &[bool]) {
    for (vi, &p) in v.iter_mut().zip(pinned) {
        if p {
            *vi = Vec3::zeros();
        }
    }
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

    /// Solves A x = b for the free particles, starting from x = 0; pinned rows of x stay
    /// exactly zero at every iteration.
    pub fn solve(
        &mut self,
        a: &BlockSparse,
        b: &[Vec3],
        x: &mut [Vec3],
        pinned: &[bool],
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
        filter(&mut self.r, pinned);
        // Solve for b / |b| and scale the answer back: a right-hand side near the bottom
        // of the floating-point range (a system that has all but come to rest) would
        // otherwise underflow in the dot products and look like a breakdown.
        let largest = self.r.iter().map(|r| r.amax()).fold(0.0, f64::max);
        if !largest.is_finite() {
            return Err(CgError::NonFinite { iter: 0 });
        }
        if largest < f64::MIN_POSITIVE {
            return Ok(CgReport::default());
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
        filter(&mut self.z, pinned);
        self.p.copy_from_slice(&self.z);
        let mut rz = dot(&self.r, &self.z);
        let mut residual = 1.0;
        for iter in 1..=max_iter {
            a.mul(&self.p, &mut self.q);
            filter(&mut self.q, pinned);
            let pap = dot(&self.p, &self.q);
            if !pap.is_finite() {
                return Err(CgError::NonFinite { iter });
            }
            if pap <= 0.0 {
                return Err(CgError::Breakdown { iter, pap });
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
            residual = dot(&self.r, &self.r).sqrt();
            if residual <= tol {
                for xi in x.iter_mut() {
                    *xi *= b_norm;
                }
                return Ok(CgReport {
                    iters: iter,
                    residual,
                });
            }
            self.precondition();
            filter(&mut self.z, pinned);
            let rz_next = dot(&self.r, &self.z);
            let beta = rz_next / rz;
            rz = rz_next;
            for (pi, zi) in self.p.iter_mut().zip(&self.z) {
                *pi = zi + beta * *pi;
            }
        }
        Err(CgError::NoConvergence {
            iters: max_iter,
            residual,
        })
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
        let rep = cg.solve(&a, &b, &mut x, &pinned, 1e-12, 100).unwrap();
        assert!(rep.iters <= 6);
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
            .solve(&a, &b, &mut x, &[false, false], 1e-12, 20)
            .unwrap();
        let mut y = [Vec3::zeros(); 2];
        a.mul(&x, &mut y);
        for i in 0..2 {
            assert!((y[i] - b[i]).norm() <= 1e-12 * 2e-160, "{:?}", y[i]);
        }
    }

    #[test]
    fn indefinite_matrix_is_a_breakdown_not_an_answer() {
        let mut a = BlockSparse::new(1, &[]);
        a.diag[0] = Mat3::from_diagonal(&Vec3::new(1.0, -1.0, 1.0));
        let b = [Vec3::new(0.0, 1.0, 0.0)];
        let mut x = [Vec3::zeros()];
        let err = Cg::new(1)
            .solve(&a, &b, &mut x, &[false], 1e-10, 10)
            .unwrap_err();
        assert!(matches!(err, CgError::Breakdown { .. }));
    }
}
