//! Conjugate gradient with a block-Jacobi preconditioner and Baraff-Witkin's filter for
//! pinned particles and particles in resting contact.

use crate::sim::lanes::{chunks, Lanes};
use crate::sim::matrix::SystemMatrix;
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
mod tests;
