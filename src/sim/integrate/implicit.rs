//! The implicit integrators, backward Euler and second-order BDF2, by Newton's method on a
//! block-sparse system solved by CG; the first Newton iterate is the linearized (Baraff &
//! Witkin) step.

use super::cg::CgReport;
use super::newton::Newton;
use super::{Settings, StepError, StepReport};
use crate::sim::lanes::LanesError;
use crate::sim::system::ParticleSystem;

/// Backward Euler, v1 = v0 + dv, x1 = x0 + h v1, with dv a root of the residual
///
///   R(dv) = M dv - h f(t + h, x0 + h (v0 + dv), v0 + dv)     (free particles only),
///
/// found as the minimizer of the step's incremental potential (see the Newton solver in
/// `newton.rs`): E(x) = 1/(2h^2) |x - x0 - h v0|_M^2 + U(x) plus the work of the other
/// forces, whose gradient in dv is R.
///
/// The first Newton direction is the linearized step of Baraff & Witkin: it solves
/// (M - h df/dv - h^2 df/dx) dv = b, b = h (f0 + h df/dx v0), with the solver Jacobians
/// (`JacobianMode::Solver`) at the step's start. While the residual is above tolerance and
/// iterations remain, Newton re-derives at the iterate (x_k, v_k), assembles the solver
/// Jacobians there and solves (M - h Jv_k - h^2 Jx_k) delta = -R_k by CG. The solver
/// Jacobians are definiteness-clamped (a compressed spring's transverse stiffness at zero,
/// the position derivative of damping dropped, a repelling or swirling field left out), so
/// the matrix is symmetric positive definite at every iterate and delta is a descent
/// direction for E; a backtracking line search on E (Armijo) takes the largest step along
/// it that lowers E enough. That is what keeps Newton from overshooting where a full step
/// would (a stiff chain swinging at h = 0.1, a cloth yanked by a mouse spring).
///
/// Acceptance: |R_k| <= `newton_tol` * s + floor, s the step's impulse scale and floor the
/// residual rounding alone makes (see the solver). On a linear system whose solver Jacobian
/// is exact (no compressed or damped springs) the first iterate is the CG solution, so the
/// step is the linearized one.
/// `newton_max_iter = 1` takes the linearized step alone, without evaluating the residual.
///
/// A step never fails for a solver statistic: when `newton_max_iter` iterates are spent,
/// or the line search finds no lower point, the current iterate (the lowest E found) is
/// the step, and its report says `converged: false`. A CG solve that reaches
/// `cg_max_iter` hands its last iterate to the line search. Only a non-finite value stops
/// a step (`StepError::NonFinite`); what is a blow-up is the guard's call.
///
/// Pinned particles are filtered out of every solve, so they never move. Particles in
/// resting contact with a plane are filtered to move along it (`contact.rs`), with Coulomb
/// friction from their reaction.
///
/// Constraints: Witkin's constraint force is part of f, solved afresh at every evaluation
/// (the linearized step's at the start, each iterate's at the iterate), so a converged step
/// holds it at the step's end. The matrix has only the row-by-row part of its drift
/// feedback's derivatives (`Constraints::feedback_blocks`): the rest of its derivative is
/// missing from the Newton matrix, which slows convergence but not what it converges to.
#[derive(Clone, Debug)]
pub struct ImplicitEuler(Newton);

impl ImplicitEuler {
    pub fn new(system: &ParticleSystem) -> Self {
        ImplicitEuler(Newton::new(system, false))
    }

    /// The report of the last CG solve (the last Newton iteration's).
    pub fn last_cg(&self) -> CgReport {
        self.0.last_cg()
    }

    /// Runs the linear solves on `threads` threads, with the same result bit for bit.
    pub fn set_threads(&mut self, threads: u32) -> Result<(), LanesError> {
        self.0.set_threads(threads)
    }

    pub fn threads(&self) -> u32 {
        self.0.threads()
    }

    /// The (particle, plane) contacts held in the last step, index particle * planes + plane,
    /// if any were.
    pub fn solve_contacts(&self) -> Option<&[bool]> {
        self.0.solve_contacts()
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
/// backward Euler: the first direction is the linearized step
/// (M - g Jv - g^2 Jx) dv = M (v0 - v_1) / 3 + g (f0 + Jx o), then Newton on the same
/// incremental potential with h replaced by g and the memory term M (v0 - v_1) / 3 in it,
/// with the same line search, acceptance test and best-iterate rule.
///
/// The first step, and any step whose start is not the state this integrator left (a
/// bounce, a reset, a command that moved particles, a restored snapshot) or whose h differs
/// from the last one, has no valid history and is one backward Euler step, said in its
/// report (`backward_euler`); BDF2 continues from there. So is a BDF2 step that would raise
/// the mechanical energy of a system without external work (BDF2 damps in its own two-step
/// norm, not step by step in the energy): an implicit step never makes energy from nowhere. Resting contact does not break
/// the history: the solve holds those particles on their plane and applies their friction
/// itself, so the collision pass leaves the state as the integrator left it. The history is
/// two state copies made when the integrator is built. A change of parameters or forces
/// that leaves the state alone keeps the history: the previous state is still a state of
/// the trajectory, and BDF2 goes on with the new forces.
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
        self.0.last_cg()
    }

    /// Runs the linear solves on `threads` threads, with the same result bit for bit.
    pub fn set_threads(&mut self, threads: u32) -> Result<(), LanesError> {
        self.0.set_threads(threads)
    }

    pub fn threads(&self) -> u32 {
        self.0.threads()
    }

    /// The (particle, plane) contacts held in the last step, index particle * planes + plane,
    /// if any were.
    pub fn solve_contacts(&self) -> Option<&[bool]> {
        self.0.solve_contacts()
    }

    pub fn step(
        &mut self,
        sys: &mut ParticleSystem,
        h: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        self.0.step(sys, h, settings)
    }

    /// Takes the system's state, as the projection onto the constraints left it, for the
    /// state this integrator left: the next step is still a BDF2 step.
    pub fn adopt(&mut self, sys: &ParticleSystem) {
        self.0.adopt(sys)
    }
}
