//! Force objects: black boxes that point at their particles and add into the accumulators.
//!
//! Each kind is a plain struct with the same few methods (`apply`, `potential`, `jacobian`,
//! `params`, `set`); [`Force`] dispatches once per force object, so the loops over particles
//! and springs inside each kind are monomorphic.

mod drag;
mod field;
mod gravity;
mod list;
mod penalty;
mod spring;
mod user;

pub use drag::Drag;
pub use field::{Radial, Wind};
pub use gravity::Gravity;
pub use list::{ForceMut, Forces, NamedForce};
pub use penalty::{Penalty, PenaltyShape};
pub use spring::Springs;
pub use user::{
    ConstantForce, MouseSpring, UserForce, UserForceError, UserForceKind, UserForces,
    DEFAULT_USER_FORCE_LIMIT,
};

use super::params::{Param, ParamError, Value};
use super::sparse::BlockSparse;
use super::{Mat3, Vec3};

/// The largest spring or penalty stiffness a scene or a parameter may set (N/m). Past it a
/// step at the largest dt no longer has a meaningful solve in double precision (h^2 k / m
/// beyond 1e14 for the lightest particles of the shipped scenes); below it every implicit
/// step completes (tests/hard_cases).
pub const MAX_STIFFNESS: f64 = 1e9;
/// The largest mouse-spring stiffness per unit mass (1/s^2): an angular frequency of 1e4
/// rad/s, 600 times past a 60 Hz step.
pub const MAX_MOUSE_STIFFNESS: f64 = 1e8;

/// The state a force is evaluated at: time, positions, velocities, masses.
#[derive(Clone, Copy)]
pub struct Eval<'a> {
    pub t: f64,
    pub x: &'a [Vec3],
    pub v: &'a [Vec3],
    pub mass: &'a [f64],
}

/// Which Jacobian to assemble.
///
/// In `Solver` mode every force's contribution to df/dx and to df/dv is symmetric and
/// negative semidefinite, so M - h df/dv - h^2 df/dx is symmetric positive definite on the
/// free particles at every h, the matrix CG needs. Per kind:
/// - springs: K = -ks [n n^T + max(0, 1 - r/l) (I - n n^T)] (transverse stretch clamped),
///   the damping's position derivative dropped, df/dv = -kd n n^T; each spring adds
///   [[K, -K], [-K, K]], semidefinite with K;
/// - penalty: -k Q and -kd Q with Q the projector onto the constrained directions;
/// - drag, wind: -kd I and -k I in df/dv; mouse springs: -m k I and -m c I;
/// - radial fields: the attracting part's Hessian with its eigen-parts clamped at zero
///   (so a repelling field contributes nothing), the swirl left out;
/// - gravity and constant forces: nothing.
///
/// Those hold for non-negative stiffness, damping and mass, which scenes and parameters
/// enforce; only a radial field's `attract` may be negative.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JacobianMode {
    /// The true derivatives df/dx and df/dv (checked against finite differences).
    Exact,
    /// What the implicit solve uses: symmetric and negative semidefinite for every force
    /// (above), so that M - h df/dv - h^2 df/dx stays symmetric positive definite.
    Solver,
    /// The true symmetric stiffness: springs' compressed transverse stiffness kept and only
    /// the non-symmetric position derivative of spring damping dropped; radial fields'
    /// potential Hessian unclamped (positive definite for a repelling field) with the
    /// swirl left out. Symmetric, but indefinite where compressed springs or repelling
    /// fields dominate: the true curvature of the step's incremental potential, which the
    /// tests compare `Solver` against. The implicit integrators never solve with it (CG on
    /// an indefinite matrix gives no descent direction).
    Symmetric,
}

/// The particles a per-particle force acts on.
#[derive(Clone, Debug, PartialEq)]
pub enum Targets {
    All,
    Some(Vec<u32>),
}

impl Targets {
    /// Calls `each(i)` for every targeted particle index below `n`.
    #[inline]
    pub fn for_each(&self, n: usize, mut each: impl FnMut(usize)) {
        match self {
            Targets::All => (0..n).for_each(each),
            Targets::Some(ids) => ids.iter().for_each(|&i| each(i as usize)),
        }
    }
}

/// One force object of a scene.
#[derive(Clone, Debug)]
pub enum Force {
    Gravity(Gravity),
    Drag(Drag),
    Springs(Springs),
    Penalty(Penalty),
    Wind(Wind),
    Radial(Radial),
    Constant(ConstantForce),
    MouseSpring(MouseSpring),
}

macro_rules! each_force {
    ($self:expr, $f:ident => $body:expr) => {
        match $self {
            Force::Gravity($f) => $body,
            Force::Drag($f) => $body,
            Force::Springs($f) => $body,
            Force::Penalty($f) => $body,
            Force::Wind($f) => $body,
            Force::Radial($f) => $body,
            Force::Constant($f) => $body,
            Force::MouseSpring($f) => $body,
        }
    };
}

impl Force {
    /// Adds this force's contribution into the accumulators `f`.
    #[inline]
    pub fn apply(&self, s: &Eval, f: &mut [Vec3]) {
        self.apply_inline(s, f)
    }

    /// [`Force::apply`], always inlined: derivEval's loop over the force objects
    /// (`ParticleSystem::derive`), where a call per object is a large part of a small
    /// system's step.
    #[inline(always)]
    pub(crate) fn apply_inline(&self, s: &Eval, f: &mut [Vec3]) {
        each_force!(self, k => k.apply(s, f))
    }

    /// Potential energy for conservative forces; zero for the others.
    pub fn potential(&self, s: &Eval) -> f64 {
        each_force!(self, k => k.potential(s))
    }

    /// Adds the conservative part of this force, minus the gradient of [`Force::potential`],
    /// into `f` and returns the potential: what an implicit step's incremental potential
    /// counts exactly. The rest of the force (damping, wind, swirl, user forces) is what
    /// the step integrates along its line search.
    #[inline]
    pub fn conservative(&self, s: &Eval, f: &mut [Vec3]) -> f64 {
        match self {
            Force::Gravity(k) => {
                k.apply(s, f);
                k.potential(s)
            }
            Force::Springs(k) => k.conservative(s, f),
            Force::Penalty(k) => k.conservative(s, f),
            Force::Radial(k) => k.conservative(s, f),
            Force::Drag(_) | Force::Wind(_) | Force::Constant(_) | Force::MouseSpring(_) => 0.0,
        }
    }

    /// Whether [`Force::conservative`] adds anything.
    pub fn has_potential(&self) -> bool {
        matches!(
            self,
            Force::Gravity(_) | Force::Springs(_) | Force::Penalty(_) | Force::Radial(_)
        )
    }

    /// Adds df/dx into `jx` and df/dv into `jv`.
    pub fn jacobian(
        &self,
        s: &Eval,
        mode: JacobianMode,
        jx: &mut BlockSparse,
        jv: &mut BlockSparse,
    ) {
        each_force!(self, k => k.jacobian(s, mode, jx, jv))
    }

    /// Appends this force's parameters, named `<prefix>.<field>`.
    pub fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        each_force!(self, k => k.params(prefix, out))
    }

    /// Sets one field to a value already checked against its `Param`.
    pub fn set(&mut self, field: &str, value: &Value) -> Result<(), ParamError> {
        each_force!(self, k => k.set(field, value))
    }

    /// Whether this force puts energy in from outside the mechanical energy (which counts
    /// gravity, springs, penalty forces and attracting fields): user forces, wind, swirl.
    /// Drag and spring or penalty damping only take energy out.
    pub fn does_external_work(&self) -> bool {
        match self {
            Force::Constant(_) | Force::MouseSpring(_) | Force::Wind(_) => true,
            Force::Radial(r) => r.swirl != 0.0,
            _ => false,
        }
    }

    /// Whether this force needs Jacobian blocks at all (constant forces do not).
    pub fn has_jacobian(&self) -> bool {
        !matches!(self, Force::Gravity(_) | Force::Constant(_))
    }

    /// The spring coupling edges this force contributes to the Jacobian pattern.
    pub fn edges(&self) -> &[[u32; 2]] {
        match self {
            Force::Springs(s) => &s.pairs,
            _ => &[],
        }
    }

    /// Tells a coupling force where its edges start in the system's Jacobian pattern.
    pub(crate) fn set_edge_base(&mut self, base: usize) {
        if let Force::Springs(s) = self {
            s.edge_base = base;
        }
    }

    pub fn kind_name(&self) -> &'static str {
        match self {
            Force::Gravity(_) => "gravity",
            Force::Drag(_) => "drag",
            Force::Springs(_) => "springs",
            Force::Penalty(_) => "penalty",
            Force::Wind(_) => "wind",
            Force::Radial(_) => "radial",
            Force::Constant(_) => "constant",
            Force::MouseSpring(_) => "mouse_spring",
        }
    }
}

/// The error for a field a force does not have.
pub(crate) fn no_field(field: &str) -> ParamError {
    ParamError::NotFound {
        name: field.to_string(),
    }
}

/// Adds `block` to the diagonal of every targeted particle.
#[inline]
pub(crate) fn add_diagonal(targets: &Targets, block: &Mat3, m: &mut BlockSparse) {
    let n = m.dim();
    targets.for_each(n, |i| m.diag[i] += block);
}

pub(crate) fn vec3(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}
