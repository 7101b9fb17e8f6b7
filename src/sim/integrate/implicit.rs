//! Implicit (backward) Euler by Newton's method on a block-sparse system solved by CG; the
//! first Newton iterate is Baraff & Witkin's linearized step.

use super::cg::{Cg, CgError, CgReport};
use super::{Settings, StepError, StepReport};
use crate::sim::force::JacobianMode;
use crate::sim::sparse::BlockSparse;
use crate::sim::system::ParticleSystem;
use crate::sim::{Mat3, Vec3};

/// Backward Euler, v1 = v0 + dv, x1 = x0 + h v1, with dv a root of the residual
///
///   R(dv) = M dv - h f(t + h, x0 + h (v0 + dv), v0 + dv)     (free particles only).
///
/// The first Newton iterate is the linearized step of Baraff & Witkin: it solves
/// (M - h df/dv - h^2 df/dx) dv = b, b = h (f0 + h df/dx v0), with the solver Jacobians
/// (`JacobianMode::Solver`) at the step's start. While the residual is above tolerance and
/// iterations remain, Newton re-derives at the iterate (x_k, v_k), assembles the Jacobians
/// there and solves (M - h Jv_k - h^2 Jx_k) delta = -R_k by CG, dv += delta. Those
/// corrections use the true stiffness (`JacobianMode::Symmetric`): with compressed springs
/// clamped, Newton only converges linearly (about 0.5 per iteration on a falling cloth).
/// Where CG fails on that matrix (indefinite: a breakdown, or no convergence) the iteration
/// is solved again with the clamped one. Full Newton steps, no line search: on a stiff chain a full step introduces
/// stretch errors quadratic in the rotation, which raise |R| once and are gone the next
/// iteration, so a monotone line search on |R| only slows convergence.
///
/// Acceptance: |R_k| <= `newton_tol` * s + floor (Euclidean norms over the free particles).
/// s = max(|b|, |h f(x_1, v_1)|) is fixed after the first iterate: the impulse the
/// linearized step was built from, or the impulse the forces give at its result when that
/// is larger (a force that varies in time can make b vanish). The floor,
/// 16 eps h max|Jx_ii| max|x_i| sqrt(n_free), is the residual that rounding x1 alone
/// produces, so a system at rest in equilibrium is accepted instead of chasing round-off.
/// On a linear system whose solver Jacobian is exact (no compressed or damped springs) R_1
/// is the CG residual, at most `cg_tol` |b|, so the first iterate is accepted after one
/// residual evaluation and the step is exactly the linearized one.
/// `newton_max_iter = 1` takes the linearized step alone, without evaluating the residual.
/// A residual still above tolerance after `newton_max_iter` iterates fails the step
/// (`StepError::NewtonNoConvergence`) and leaves the state as it was.
///
/// Pinned particles are filtered out of every solve, so they never move.
#[derive(Clone, Debug)]
pub struct ImplicitEuler {
    jx: BlockSparse,
    jv: BlockSparse,
    a: BlockSparse,
    accel: Vec<Vec3>,
    /// The right-hand side of the current solve: b, then -R_k.
    rhs: Vec<Vec3>,
    dv: Vec<Vec3>,
    delta: Vec<Vec3>,
    x1: Vec<Vec3>,
    v1: Vec<Vec3>,
    cg: Cg,
    last: CgReport,
}

impl ImplicitEuler {
    pub fn new(system: &ParticleSystem) -> Self {
        let n = system.len();
        let z = vec![Vec3::zeros(); n];
        ImplicitEuler {
            jx: system.jacobian_pattern(),
            jv: system.jacobian_pattern(),
            a: system.jacobian_pattern(),
            accel: z.clone(),
            rhs: z.clone(),
            dv: z.clone(),
            delta: z.clone(),
            x1: z.clone(),
            v1: z,
            cg: Cg::new(n),
            last: CgReport::default(),
        }
    }

    /// The report of the last CG solve (the last Newton iteration's).
    pub fn last_cg(&self) -> CgReport {
        self.last
    }

    pub fn step(
        &mut self,
        sys: &mut ParticleSystem,
        h: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        // The linearized step at (t, x0, v0). f0 is left in the accumulators by derivEval.
        sys.derive_current(&mut self.accel);
        sys.jacobian_current(JacobianMode::Solver, &mut self.jx, &mut self.jv);
        self.assemble(sys, h);
        let p = &sys.particles;
        // rhs = h (f0 + h df/dx v0)
        self.jx.mul(&p.v, &mut self.rhs);
        for (r, f) in self.rhs.iter_mut().zip(&p.f) {
            *r = h * (f + h * *r);
        }
        let mut cg = self.cg.solve(
            &self.a,
            &self.rhs,
            &mut self.dv,
            &p.pinned,
            settings.cg_tol,
            settings.cg_max_iter,
        )?;
        let mut report = StepReport {
            deriv_evals: 1,
            substeps: 1,
            newton_iters: 1,
            cg_iters: cg.iters,
            cg_residual: cg.residual,
            ..StepReport::default()
        };
        if settings.newton_max_iter > 1 {
            let b = free_norm(&self.rhs, &p.pinned);
            let floor = self.rounding_floor(sys, h);
            let t1 = sys.t + h;
            let (mut r, hf) = self.evaluate(sys, h, t1);
            report.deriv_evals += 1;
            let scale = b.max(hf);
            loop {
                if !r.is_finite() {
                    return Err(StepError::NonFinite);
                }
                if r <= settings.newton_tol * scale + floor {
                    break;
                }
                if report.newton_iters >= settings.newton_max_iter {
                    return Err(StepError::NewtonNoConvergence {
                        iters: report.newton_iters,
                        residual: if scale > 0.0 {
                            r / scale
                        } else {
                            f64::INFINITY
                        },
                    });
                }
                // The true (symmetric) stiffness first, so that Newton converges
                // quadratically through compressed springs; the clamped one where CG fails
                // on the true matrix (indefinite: a breakdown, or no convergence).
                let mut mode = JacobianMode::Symmetric;
                cg = loop {
                    sys.jacobian(t1, &self.x1, &self.v1, mode, &mut self.jx, &mut self.jv);
                    self.assemble(sys, h);
                    let pinned = &sys.particles.pinned;
                    match self.cg.solve(
                        &self.a,
                        &self.rhs,
                        &mut self.delta,
                        pinned,
                        settings.cg_tol,
                        settings.cg_max_iter,
                    ) {
                        Err(
                            CgError::Breakdown { iter, .. }
                            | CgError::NoConvergence { iters: iter, .. },
                        ) if mode == JacobianMode::Symmetric => {
                            report.cg_iters += iter;
                            mode = JacobianMode::Solver;
                        }
                        other => break other?,
                    }
                };
                report.newton_iters += 1;
                report.cg_iters += cg.iters;
                report.cg_residual = cg.residual;
                for (d, e) in self.dv.iter_mut().zip(&self.delta) {
                    *d += e;
                }
                r = self.evaluate(sys, h, t1).0;
                report.deriv_evals += 1;
            }
        }
        self.last = cg;
        // The same arithmetic as `evaluate`, so the state is the iterate the residual judged.
        let p = &mut sys.particles;
        for (((x, v), dv), &pinned) in
            p.x.iter_mut()
                .zip(p.v.iter_mut())
                .zip(&self.dv)
                .zip(&p.pinned)
        {
            if !pinned {
                *v += dv;
                *x += h * *v;
            }
        }
        Ok(report)
    }

    /// Evaluates the residual at the current iterate: x1 = x0 + h (v0 + dv), v1 = v0 + dv,
    /// one derivEval there, then rhs = -R = h f - M dv on the free rows (zero on the pinned
    /// ones). Returns (|R|, |h f|).
    fn evaluate(&mut self, sys: &mut ParticleSystem, h: f64, t1: f64) -> (f64, f64) {
        let p = &sys.particles;
        for i in 0..p.len() {
            if p.pinned[i] {
                self.v1[i] = p.v[i];
                self.x1[i] = p.x[i];
            } else {
                self.v1[i] = p.v[i] + self.dv[i];
                self.x1[i] = p.x[i] + h * self.v1[i];
            }
        }
        sys.derive(t1, &self.x1, &self.v1, &mut self.accel);
        let p = &sys.particles;
        let (mut r2, mut hf2) = (0.0, 0.0);
        for i in 0..p.len() {
            if p.pinned[i] {
                self.rhs[i] = Vec3::zeros();
                continue;
            }
            let hf = h * p.f[i];
            self.rhs[i] = hf - p.mass[i] * self.dv[i];
            r2 += self.rhs[i].norm_squared();
            hf2 += hf.norm_squared();
        }
        (r2.sqrt(), hf2.sqrt())
    }

    /// The residual that rounding x1 to the nearest double can produce by itself:
    /// 16 eps h max|Jx_ii| max|x_i| sqrt(n_free), with Jx the solver Jacobian at the start.
    fn rounding_floor(&self, sys: &ParticleSystem, h: f64) -> f64 {
        let p = &sys.particles;
        let (mut stiffness, mut extent, mut free) = (0.0f64, 0.0f64, 0usize);
        for ((jx, x), &pinned) in self.jx.diag.iter().zip(&p.x).zip(&p.pinned) {
            if !pinned {
                stiffness = stiffness.max(jx.amax());
                extent = extent.max(x.amax());
                free += 1;
            }
        }
        16.0 * f64::EPSILON * h * stiffness * extent * (free as f64).sqrt()
    }

    /// A = M - h Jv - h^2 Jx, block by block.
    fn assemble(&mut self, sys: &ParticleSystem, h: f64) {
        let h2 = h * h;
        for (((a, jx), jv), &m) in self
            .a
            .diag
            .iter_mut()
            .zip(&self.jx.diag)
            .zip(&self.jv.diag)
            .zip(&sys.particles.mass)
        {
            *a = Mat3::identity() * m - h * jv - h2 * jx;
        }
        for ((a, jx), jv) in self
            .a
            .upper
            .iter_mut()
            .zip(&self.jx.upper)
            .zip(&self.jv.upper)
        {
            *a = -h * jv - h2 * jx;
        }
        for ((a, jx), jv) in self
            .a
            .lower
            .iter_mut()
            .zip(&self.jx.lower)
            .zip(&self.jv.lower)
        {
            *a = -h * jv - h2 * jx;
        }
    }
}

/// Euclidean norm over the free particles.
fn free_norm(v: &[Vec3], pinned: &[bool]) -> f64 {
    v.iter()
        .zip(pinned)
        .filter(|(_, &p)| !p)
        .map(|(vi, _)| vi.norm_squared())
        .sum::<f64>()
        .sqrt()
}
