//! Integrators: each advances a particle system by one step h and reports what it cost.
//!
//! A solver only sees the first-order ODE [x, v]' = [v, f/m] through `derive`; the implicit
//! ones also ask for the force Jacobians. All scratch memory is allocated when an integrator
//! is built, so stepping allocates nothing.

mod adaptive;
mod cg;
mod contact;
mod dop853;
mod dopri5;
mod explicit;
mod implicit;
mod newton;
mod xpbd;

pub use cg::{Cg, CgError, CgReport, Filter, Start};
pub use dop853::Dop853;
pub use dopri5::Dopri5;
pub use explicit::{Euler, Midpoint, Rk4, SymplecticEuler};
pub use implicit::{Bdf2, ImplicitEuler};
pub use xpbd::Xpbd;

use super::constraint::Drift;
use super::system::ParticleSystem;
use super::Vec3;
use serde::Serialize;
use std::fmt;
use std::str::FromStr;

/// The integration methods, by their protocol names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    Euler,
    SymplecticEuler,
    Midpoint,
    Rk4,
    Dopri5,
    Dop853,
    ImplicitEuler,
    Bdf2,
    /// Extended position-based dynamics (Macklin, Mueller, Chentanez 2016): constraints
    /// held by projection, not by a force. Not in [`Method::ALL`], the ODE integrators
    /// the benchmarks sweep; [`Method::EVERY`] has it.
    Xpbd,
}

impl Method {
    pub const ALL: [Method; 8] = [
        Method::Euler,
        Method::SymplecticEuler,
        Method::Midpoint,
        Method::Rk4,
        Method::Dopri5,
        Method::Dop853,
        Method::ImplicitEuler,
        Method::Bdf2,
    ];

    /// Every method, the ODE integrators of [`Method::ALL`] and then XPBD.
    pub const EVERY: [Method; 9] = [
        Method::Euler,
        Method::SymplecticEuler,
        Method::Midpoint,
        Method::Rk4,
        Method::Dopri5,
        Method::Dop853,
        Method::ImplicitEuler,
        Method::Bdf2,
        Method::Xpbd,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Method::Euler => "euler",
            Method::SymplecticEuler => "symplectic_euler",
            Method::Midpoint => "midpoint",
            Method::Rk4 => "rk4",
            Method::Dopri5 => "dopri5",
            Method::Dop853 => "dop853",
            Method::ImplicitEuler => "implicit_euler",
            Method::Bdf2 => "bdf2",
            Method::Xpbd => "xpbd",
        }
    }

    pub fn names() -> Vec<&'static str> {
        Method::EVERY.iter().map(|m| m.name()).collect()
    }

    /// Order of accuracy (global error ~ h^order).
    pub fn order(self) -> u32 {
        match self {
            Method::Euler | Method::SymplecticEuler | Method::ImplicitEuler | Method::Xpbd => 1,
            Method::Midpoint | Method::Bdf2 => 2,
            Method::Rk4 => 4,
            Method::Dopri5 => 5,
            Method::Dop853 => 8,
        }
    }

    pub fn is_implicit(self) -> bool {
        matches!(self, Method::ImplicitEuler | Method::Bdf2)
    }

    pub fn is_adaptive(self) -> bool {
        matches!(self, Method::Dopri5 | Method::Dop853)
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown integrator name.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("unknown integrator '{0}' (known: euler, symplectic_euler, midpoint, rk4, dopri5, dop853, implicit_euler, bdf2, xpbd)")]
pub struct UnknownMethod(pub String);

impl FromStr for Method {
    type Err = UnknownMethod;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::EVERY
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| UnknownMethod(s.to_string()))
    }
}

/// The rise of the mechanical energy in one BDF2 step, as a fraction of the energy's scale
/// (kinetic plus the magnitudes of the potentials), past which the step of a system without
/// external work is retaken as backward Euler. BDF2's own rises are of its truncation
/// error's size: on the 20-particle chain of ks = 1e6 they stay below this at h <= 1e-3,
/// where its second order is kept whole, and pass it at interactive steps (1/60 s), where
/// they are not taken.
pub const BDF2_ENERGY_SLACK: f64 = 1e-4;

/// Tolerances and limits of the adaptive and implicit integrators.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Settings {
    /// Relative tolerance of the adaptive step controller.
    pub rtol: f64,
    /// Absolute tolerance of the adaptive step controller.
    pub atol: f64,
    /// Relative residual |b - A dv| / |b| at which conjugate gradient stops.
    pub cg_tol: f64,
    /// Conjugate-gradient iteration cap per linear solve; a solve that reaches it hands its
    /// last iterate to Newton's line search (it is still a descent direction).
    pub cg_max_iter: u32,
    /// The implicit integrators' Newton tolerance: an iterate is accepted when its residual
    /// |M dv - h f| is at most this fraction of the step's impulse scale (see
    /// [`ImplicitEuler`]). Keep it above `cg_tol`, which bounds what one solve achieves.
    pub newton_tol: f64,
    /// Most Newton iterates (linear solves) per implicit step. A residual still above the
    /// tolerance after them does not fail the step: the best iterate is taken and the step
    /// is marked unconverged in its report. 1: the linearized (Baraff-Witkin) step alone.
    pub newton_max_iter: u32,
    /// Most adaptive substeps in one step before the step fails.
    pub max_substeps: u32,
    /// The curvature of the implicit integrators' Newton directions after the first
    /// (see [`Curvature`]).
    pub curvature: Curvature,
    /// Threads the implicit integrators' assembly and linear solves run on (1: the
    /// stepping thread alone). Any number gives the same result bit for bit.
    pub threads: u32,
    /// XPBD's substeps per step, each one prediction and one Gauss-Seidel pass over the
    /// constraints.
    pub substeps: u32,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            rtol: 1e-6,
            atol: 1e-9,
            cg_tol: 1e-8,
            cg_max_iter: 1000,
            newton_tol: 1e-4,
            newton_max_iter: 20,
            max_substeps: 100_000,
            curvature: Curvature::Clamped,
            threads: 1,
            substeps: 10,
        }
    }
}

/// Which curvature the implicit integrators' Newton corrections use (the first direction,
/// the linearized Baraff-Witkin step, is always the clamped one).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Curvature {
    /// The definiteness-clamped Hessian: a compressed spring's transverse stiffness at
    /// zero. Symmetric positive definite, so every direction is a descent direction, and
    /// backward Euler never raises the energy of a system without external work.
    Clamped,
    /// The exact Hessian of the springs' energy (the compressed springs' negative
    /// transverse stiffness kept), possibly indefinite: CG stops at the first direction of
    /// non-positive curvature (Steihaug) and the clamped matrix takes over where that
    /// leaves nothing. Newton converges in a few iterates on a folding cloth where the
    /// clamped one crawls, but the energy of a nonconvex step may rise, and the
    /// trajectory differs. Not used while particles are held in resting contact.
    Exact,
}

impl Curvature {
    pub const NAMES: [&'static str; 2] = ["clamped", "exact"];

    pub fn name(self) -> &'static str {
        match self {
            Curvature::Clamped => "clamped",
            Curvature::Exact => "exact",
        }
    }

    pub fn parse(name: &str) -> Option<Curvature> {
        match name {
            "clamped" => Some(Curvature::Clamped),
            "exact" => Some(Curvature::Exact),
            _ => None,
        }
    }
}

/// What one step cost, and how well its solves went.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StepReport {
    /// derivEval calls.
    pub deriv_evals: u32,
    /// Adaptive substeps accepted (1 for fixed-step methods).
    pub substeps: u32,
    /// Adaptive substeps rejected by the error controller.
    pub rejected: u32,
    /// Newton iterates, each one linear solve (implicit methods; 1 is the linearized step).
    pub newton_iters: u32,
    /// Conjugate-gradient iterations, summed over the Newton iterates (implicit methods).
    pub cg_iters: u32,
    /// Relative residual of the last CG solve (implicit methods).
    pub cg_residual: f64,
    /// Trial points the implicit methods' line search rejected (each one derivEval).
    pub line_search_backtracks: u32,
    /// Newton's residual at the step's result, relative to the step's impulse scale (the
    /// quantity `newton_tol` bounds); 0 when it was not evaluated (`newton_max_iter = 1`,
    /// and the explicit methods).
    pub newton_residual: f64,
    /// Whether the step met its tolerances. An implicit step is unconverged when Newton
    /// reached `newton_max_iter`, or its line search could make no more progress, with the
    /// residual still above tolerance: the step is then the best iterate found (lowest
    /// incremental potential), not a failure; the blow-up guard judges the state.
    pub converged: bool,
    /// BDF2 only: the step was taken as one backward Euler step, because it had no valid
    /// history (the first step, or one after a bounce, a reset, a restore, a command that
    /// moved particles, or a change of dt), or because the BDF2 step would have raised the
    /// mechanical energy of a system no force does external work on.
    pub backward_euler: bool,
    /// Plane contacts: bounces and resting contacts resolved after the step, plus the
    /// particles the implicit solve held on a plane (`solve_contacts`).
    pub contacts: u32,
    /// Particles held in resting contact inside the implicit solve (Baraff-Witkin filter).
    pub solve_contacts: u32,
    /// Constraint solves' CG iterations, summed over the step's derivEvals (Witkin's
    /// constraint force; zero without constraints).
    pub constraint_iters: u32,
    /// The largest relative residual of the step's constraint solves.
    pub constraint_residual: f64,
    /// Whether a constraint solve fell short (a breakdown of CG on a singular J W J^T, or
    /// the iteration cap): the step used the best multipliers it had, and is also marked
    /// `converged: false`. Never a failure: the guard judges the state.
    pub constraint_degraded: bool,
    /// The hard constraints after the step: their drift as the integrator left it and after
    /// the projection, with what the projection cost (see `Constraints::stabilize`; zero
    /// without hard constraints). A projection that stops above its tolerance also marks
    /// the step `constraint_degraded`.
    pub drift: Drift,
}

impl Default for StepReport {
    fn default() -> Self {
        StepReport {
            deriv_evals: 0,
            substeps: 0,
            rejected: 0,
            newton_iters: 0,
            cg_iters: 0,
            cg_residual: 0.0,
            line_search_backtracks: 0,
            newton_residual: 0.0,
            converged: true,
            backward_euler: false,
            contacts: 0,
            solve_contacts: 0,
            constraint_iters: 0,
            constraint_residual: 0.0,
            constraint_degraded: false,
            drift: Drift::default(),
        }
    }
}

/// A step that could not be taken. The system is left as it was before the step.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StepError {
    #[error("adaptive step size underflow at t = {t} (h = {h:e})")]
    StepSizeUnderflow { t: f64, h: f64 },
    #[error("adaptive integrator needed more than {limit} substeps for one step")]
    TooManySubsteps { limit: u32 },
    #[error("non-finite state produced by the step")]
    NonFinite,
}

/// An integrator together with its scratch memory.
#[derive(Clone, Debug)]
pub enum Integrator {
    Euler(Euler),
    SymplecticEuler(SymplecticEuler),
    Midpoint(Midpoint),
    Rk4(Rk4),
    Dopri5(Dopri5),
    Dop853(Dop853),
    /// Boxed: its matrices and Newton buffers make it several times the others' size.
    ImplicitEuler(Box<ImplicitEuler>),
    /// Boxed, as implicit Euler.
    Bdf2(Box<Bdf2>),
    Xpbd(Xpbd),
}

impl Integrator {
    /// Builds `method` with scratch sized for `system`.
    pub fn new(method: Method, system: &ParticleSystem) -> Self {
        let n = system.len();
        match method {
            Method::Euler => Integrator::Euler(Euler::new(n)),
            Method::SymplecticEuler => Integrator::SymplecticEuler(SymplecticEuler::new(n)),
            Method::Midpoint => Integrator::Midpoint(Midpoint::new(n)),
            Method::Rk4 => Integrator::Rk4(Rk4::new(n)),
            Method::Dopri5 => Integrator::Dopri5(Dopri5::new(n)),
            Method::Dop853 => Integrator::Dop853(Dop853::new(n)),
            Method::ImplicitEuler => {
                Integrator::ImplicitEuler(Box::new(ImplicitEuler::new(system)))
            }
            Method::Bdf2 => Integrator::Bdf2(Box::new(Bdf2::new(system))),
            Method::Xpbd => Integrator::Xpbd(Xpbd::new(n)),
        }
    }

    pub fn method(&self) -> Method {
        match self {
            Integrator::Euler(_) => Method::Euler,
            Integrator::SymplecticEuler(_) => Method::SymplecticEuler,
            Integrator::Midpoint(_) => Method::Midpoint,
            Integrator::Rk4(_) => Method::Rk4,
            Integrator::Dopri5(_) => Method::Dopri5,
            Integrator::Dop853(_) => Method::Dop853,
            Integrator::ImplicitEuler(_) => Method::ImplicitEuler,
            Integrator::Bdf2(_) => Method::Bdf2,
            Integrator::Xpbd(_) => Method::Xpbd,
        }
    }

    /// Advances `system` by one step of `h` from its time t, to `t_end`: the tick's time as
    /// the simulation's clock gives it, t + h to rounding (the caller sets `system.t` to it
    /// after the step). The fixed-step methods take their stages at t + c h; the adaptive
    /// ones write their trajectory's state at `t_end` exactly, so that the next step, which
    /// starts there, continues it.
    pub fn step(
        &mut self,
        system: &mut ParticleSystem,
        h: f64,
        t_end: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        match self {
            Integrator::Euler(i) => Ok(i.step(system, h)),
            Integrator::SymplecticEuler(i) => Ok(i.step(system, h)),
            Integrator::Midpoint(i) => Ok(i.step(system, h)),
            Integrator::Rk4(i) => Ok(i.step(system, h)),
            Integrator::Dopri5(i) => i.step_to(system, h, t_end, settings),
            Integrator::Dop853(i) => i.step_to(system, h, t_end, settings),
            Integrator::ImplicitEuler(i) => i.step(system, h, settings),
            Integrator::Bdf2(i) => i.step(system, h, settings),
            Integrator::Xpbd(i) => Ok(i.step(system, h, settings)),
        }
    }

    /// Forgets what the integrator carried between steps (dopri5's and dop853's trajectory
    /// ahead of the system, with its dense output and last stage), after anything outside the
    /// ODE changed the system: a command, a parameter change.
    pub fn restart(&mut self) {
        // BDF2 (`Bdf2`) needs no restart: it checks at every step that it starts
        // from the state it left, which covers a collision, a reset or a restore.
        match self {
            Integrator::Dopri5(i) => i.restart(),
            Integrator::Dop853(i) => i.restart(),
            _ => {}
        }
    }

    /// Continues from the system's state as it is after the projection onto the constraints
    /// moved it: BDF2 takes it as the state it left (its history goes on), Dormand-Prince
    /// restarts its trajectory from it; the others carry nothing.
    pub fn adopt_projection(&mut self, system: &ParticleSystem) {
        match self {
            Integrator::Bdf2(i) => i.adopt(system),
            Integrator::Dopri5(i) => i.restart(),
            Integrator::Dop853(i) => i.restart(),
            _ => {}
        }
    }

    /// Restarts after a contact edited the state: the trajectory has a kink there, so
    /// Dormand-Prince also forgets its step size and estimates a new one from the state
    /// after the contact, rather than carrying a step the smooth motion before it allowed.
    pub fn restart_after_contact(&mut self) {
        match self {
            Integrator::Dopri5(i) => i.restart_after_contact(),
            Integrator::Dop853(i) => i.restart_after_contact(),
            _ => {}
        }
    }

    /// The (particle, plane) contacts an implicit integrator held during its last step,
    /// index particle * planes + plane (the collision pass leaves them alone), if any.
    pub fn solve_contacts(&self) -> Option<&[bool]> {
        match self {
            Integrator::ImplicitEuler(i) => i.solve_contacts(),
            Integrator::Bdf2(i) => i.solve_contacts(),
            _ => None,
        }
    }

    /// Runs an implicit integrator's linear solves on `threads` threads (the others have
    /// none to run); the result is the same bit for bit on any number.
    pub fn set_threads(&mut self, threads: u32) -> Result<(), crate::sim::lanes::LanesError> {
        match self {
            Integrator::ImplicitEuler(i) => i.set_threads(threads),
            Integrator::Bdf2(i) => i.set_threads(threads),
            _ => Ok(()),
        }
    }

    /// The last CG report of an implicit integrator.
    pub fn last_cg(&self) -> Option<CgReport> {
        match self {
            Integrator::ImplicitEuler(i) => Some(i.last_cg()),
            Integrator::Bdf2(i) => Some(i.last_cg()),
            _ => None,
        }
    }
}

/// out = x + h d, componentwise.
#[inline]
pub(crate) fn offset(out: &mut [Vec3], x: &[Vec3], h: f64, d: &[Vec3]) {
    for ((o, xi), di) in out.iter_mut().zip(x).zip(d) {
        *o = xi + h * di;
    }
}

/// y += h d, componentwise.
#[inline]
pub(crate) fn add_scaled(y: &mut [Vec3], h: f64, d: &[Vec3]) {
    for (yi, di) in y.iter_mut().zip(d) {
        *yi += h * di;
    }
}
