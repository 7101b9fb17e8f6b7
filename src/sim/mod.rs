//! The numerical core: particles, force objects, colliders, integrators and scenes.
//!
//! No I/O, no clocks, no async: everything here is deterministic and can be used as a
//! library by the daemon, the benchmarks and the tests.
//!
//! - [`particles`]: state in structure-of-arrays form.
//! - [`force`]: the force objects (gravity, drag, springs, penalty, fields, user forces).
//! - [`collide`]: point-plane contact.
//! - [`constraint`]: constraints (particle on a line, plane or circle, rods, a moving
//!   point) and Witkin's constraint-force solve.
//! - [`system`]: the particle system, derivEval and energy.
//! - [`integrate`]: explicit, adaptive and implicit integrators, CG.
//! - [`lanes`]: deterministic chunked parallelism for the implicit solve.
//! - [`simulation`]: a system with its integrator, stepped tick by tick; parameters.
//! - [`scene`]: scene descriptions (TOML) with validation.

pub mod collide;
pub mod constraint;
pub mod force;
pub mod guard;
pub mod integrate;
pub mod lanes;
pub mod matrix;
pub mod params;
pub mod particles;
pub mod scene;
pub mod simulation;
pub mod sparse;
pub mod system;

pub use integrate::{Method, Settings, StepError, StepReport};
pub use particles::Particles;
pub use scene::{Scene, SceneError};
pub use simulation::{Clock, Simulation};
pub use system::{Energy, ParticleSystem};

/// A 3-vector of f64: positions, velocities, forces.
pub type Vec3 = nalgebra::Vector3<f64>;
/// A 3x3 block of a Jacobian.
pub type Mat3 = nalgebra::Matrix3<f64>;
