//! The implicit integrators, backward Euler and second-order BDF2, by Newton's method on a
//! block-sparse system solved by CG; the first Newton iterate is the linearized (Baraff &
//! Witkin) step.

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
pub struct ImplicitEuler(Newton);

impl ImplicitEuler {
    pub fn new(system: &ParticleSystem) -> Self {
        ImplicitEuler(Newton::new(system, false))
    }

    /// The report of the last CG solve (the last Newton iteration's).
    pub fn last_cg(&self) -> CgReport {
        self.0.last
    }

    pub fn step(
        &mut self,
        sys: &mut ParticleSystem,
        h: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        self.0.step(sys, h, settings)
    }
}

/// The second-order implicit integrator (protocol name `bdf2`): the two-step
/// backward differentiation formula BDF2, as Choi & Ko use it for cloth,
///
///   x1 = x0 + (x0 - x_1) / 3 + (2h/3) v1,   M (v1 - v0) = M (v0 - v_1) / 3 + (2h/3) f(t + h, x1, v1),
///
/// where (x_1, v_1) is the state a step before (x0, v0). With v1 = v0 + dv and g = 2h/3 the
/// residual is R(dv) = M dv - M (v0 - v_1) / 3 - g f(t + h, x0 + o + g dv, v0 + dv), with
/// o = (x0 - x_1) / 3 + g v0, and its Newton matrix is M - g df/dv - g^2 df/dx: implicit
/// Euler's with h replaced by 2h/3. It is solved exactly as [`ImplicitEuler`] solves
/// backward Euler: the first iterate is the linearized step
/// (M - g Jv - g^2 Jx) dv = M (v0 - v_1) / 3 + g (f0 + Jx o), then Newton corrections with
/// the same acceptance test (the impulse scale and floor taken with g), fallback and
/// failure.
///
/// The first step, and any step whose start is not the state this integrator left (a
/// contact, a reset, a command that moved particles, a restored snapshot) or whose h differs
/// from the last one, has no valid history and is one backward Euler step; BDF2 continues
/// from there. The history is two state copies made when the integrator is built. A change
/// of parameters or forces that leaves the state alone keeps the history: the previous state
/// is still a state of the trajectory, and BDF2 goes on with the new forces. (Restarting
/// there costs accuracy, and on the 60 Hz cloth the backward Euler step from a state BDF2
/// had left was one where Newton stalled.) A step whose Newton iterations do not converge
/// within `newton_max_iter` fails as implicit Euler's does. BDF2's Newton needs more iterates
/// than backward Euler's on a folding cloth: up to 17 against 7 on the ks = 1e4 cloth at
/// 60 Hz, which needs a cap of 30 (retaking such a step as backward Euler did not help: where
/// BDF2 stalled on that cloth, so did backward Euler from the same state).
///
/// Why BDF2. It is second order and L-stable: like backward Euler it damps the modes far
/// past h (the spring vibrations of a stiff chain or cloth at 60 Hz) instead of keeping
/// them, so it stays bounded where the explicit limits are exceeded many times over. On the
/// 20-particle chain of ks = 1e6 released from horizontal, its RMS position error at 1 s
/// (against dopri5 at 1e-12) is 2.7e-5 m at h = 1e-4, 4.1e-4 m at 3e-4 and 2.0e-3 m at 1e-3,
/// against backward Euler's 6.0e-3, 1.7e-2 and 4.2e-2 m, for no more CG iterations. The
/// implicit midpoint rule (whose linearized step is the trapezoidal
/// (M - h/2 Jv - h^2/4 Jx) dv = h (f0 + h/2 Jx v0)) is second order too and was more
/// accurate there (3.6e-6 m at h = 1e-4), but it keeps the energy of the modes h does not
/// resolve: on the same chain at h = 1/60 its Newton iterations stopped converging within
/// 10 iterates, and with 100 allowed the energy reached 3.6e6 J. The README's integrator
/// section has the table.
///
/// Pinned particles are filtered out of every solve, so they never move.
#[derive(Clone, Debug)]
pub struct Bdf2(Newton);

impl Bdf2 {
    pub fn new(system: &ParticleSystem) -> Self {
        Bdf2(Newton::new(system, true))
    }

    /// The report of the last CG solve (the last Newton iteration's).
    pub fn last_cg(&self) -> CgReport {
        self.0.last
    }

    pub fn step(
        &mut self,
        sys: &mut ParticleSystem,
        h: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        self.0.step(sys, h, settings)
    }
}

/// The Newton solver both share. A step is either one backward Euler step or, with a valid
/// history and `two_step`, one BDF2 step.
#[derive(Clone, Debug)]
struct Newton {
    /// BDF2 when the history allows it (else backward Euler every step).
    two_step: bool,
    /// Whether the current step is a BDF2 step.
    bdf2: bool,
    /// The state one step before the one this integrator left, and that one.
    prev_x: Vec<Vec3>,
    prev_v: Vec<Vec3>,
    left_x: Vec<Vec3>,
    left_v: Vec<Vec3>,
    /// The step size that produced `left_*` from `prev_*`; NaN when there is no history.
    history_h: f64,
    /// BDF2's o = (x0 - x_1) / 3 + g v0 and M (v0 - v_1) / 3, per particle.
    offset: Vec<Vec3>,
    memory: Vec<Vec3>,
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

impl Newton {
    fn new(system: &ParticleSystem, two_step: bool) -> Self {
        let n = system.len();
        let z = vec![Vec3::zeros(); n];
        // Only BDF2 keeps a history: implicit Euler's buffers stay empty.
        let history = if two_step { z.clone() } else { Vec::new() };
        Newton {
            two_step,
            bdf2: false,
            prev_x: history.clone(),
            prev_v: history.clone(),
            left_x: history.clone(),
            left_v: history.clone(),
            history_h: f64::NAN,
            offset: history.clone(),
            memory: history,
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

    /// True when the system is exactly where this integrator left it, after a step of h.
    fn history_valid(&self, sys: &ParticleSystem, h: f64) -> bool {
        let p = &sys.particles;
        self.history_h == h && p.x == self.left_x && p.v == self.left_v
    }

    /// One step: BDF2 where the history allows it, otherwise backward Euler.
    fn step(
        &mut self,
        sys: &mut ParticleSystem,
        h: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        self.bdf2 = self.two_step && self.history_valid(sys, h);
        // The impulse coefficient: h for backward Euler, 2h/3 for BDF2.
        let g = if self.bdf2 { 2.0 * h / 3.0 } else { h };
        // The linearized step at (t, x0, v0). f0 is left in the accumulators by derivEval.
        sys.derive_current(&mut self.accel);
        sys.jacobian_current(JacobianMode::Solver, &mut self.jx, &mut self.jv);
        self.assemble(sys, g);
        let p = &sys.particles;
        if self.bdf2 {
            for i in 0..p.len() {
                if p.pinned[i] {
                    self.offset[i] = Vec3::zeros();
                    self.memory[i] = Vec3::zeros();
                } else {
                    self.offset[i] = (p.x[i] - self.prev_x[i]) / 3.0 + g * p.v[i];
                    self.memory[i] = p.mass[i] * (p.v[i] - self.prev_v[i]) / 3.0;
                }
            }
            // rhs = M (v0 - v_1) / 3 + g (f0 + df/dx o)
            self.jx.mul(&self.offset, &mut self.rhs);
            for ((r, f), m) in self.rhs.iter_mut().zip(&p.f).zip(&self.memory) {
                *r = m + g * (f + *r);
            }
        } else {
            // rhs = h (f0 + h df/dx v0)
            self.jx.mul(&p.v, &mut self.rhs);
            for (r, f) in self.rhs.iter_mut().zip(&p.f) {
                *r = h * (f + h * *r);
            }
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
            let floor = self.rounding_floor(sys, g);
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
                    self.assemble(sys, g);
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
        if self.two_step {
            self.prev_x.copy_from_slice(&sys.particles.x);
            self.prev_v.copy_from_slice(&sys.particles.v);
        }
        // The same arithmetic as `evaluate`, so the state is the iterate the residual judged.
        let p = &mut sys.particles;
        for (i, ((x, v), dv)) in p.x.iter_mut().zip(p.v.iter_mut()).zip(&self.dv).enumerate() {
            if p.pinned[i] {
                continue;
            }
            if self.bdf2 {
                *x += self.offset[i] + g * dv;
                *v += dv;
            } else {
                *v += dv;
                *x += h * *v;
            }
        }
        if self.two_step {
            self.left_x.copy_from_slice(&p.x);
            self.left_v.copy_from_slice(&p.v);
            self.history_h = h;
        }
        Ok(report)
    }

    /// Evaluates the residual at the current iterate: v1 = v0 + dv and x1 = x0 + h v1
    /// (backward Euler) or x1 = x0 + o + g dv (BDF2), one derivEval there, then
    /// rhs = -R = g f - M dv (+ M (v0 - v_1) / 3 for BDF2) on the free rows (zero on the
    /// pinned ones). Returns (|R|, |g f|).
    fn evaluate(&mut self, sys: &mut ParticleSystem, h: f64, t1: f64) -> (f64, f64) {
        let g = if self.bdf2 { 2.0 * h / 3.0 } else { h };
        let p = &sys.particles;
        for i in 0..p.len() {
            if p.pinned[i] {
                self.v1[i] = p.v[i];
                self.x1[i] = p.x[i];
            } else if self.bdf2 {
                self.v1[i] = p.v[i] + self.dv[i];
                self.x1[i] = p.x[i] + (self.offset[i] + g * self.dv[i]);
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
            let hf = g * p.f[i];
            self.rhs[i] = hf - p.mass[i] * self.dv[i];
            if self.bdf2 {
                self.rhs[i] += self.memory[i];
            }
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
