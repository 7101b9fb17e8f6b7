//! The two test modes, the h axis of their maps, and what theory says of each method on
//! them.

use crate::sim::force::{Drag, Force, Penalty, PenaltyShape, Targets};
use crate::sim::system::NamedForce;
use crate::sim::{Method, ParticleSystem, Particles, Vec3};

/// Particle mass (kg).
const MASS: f64 = 1.0;

/// The two test modes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Penalty spring without damping: eigenvalues on the imaginary axis.
    Oscillator,
    /// Strong drag: an eigenvalue on the negative real axis.
    Decay,
}

impl Mode {
    pub const ALL: [Mode; 2] = [Mode::Oscillator, Mode::Decay];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Oscillator => "oscillator",
            Mode::Decay => "decay",
        }
    }

    /// |eigenvalue| w of the mode for stiffness (or drag coefficient) k.
    pub fn rate(self, k: f64) -> f64 {
        match self {
            Mode::Oscillator => (k / MASS).sqrt(),
            Mode::Decay => k / MASS,
        }
    }

    /// The stiffness that gives |eigenvalue| w.
    pub fn stiffness(self, w: f64) -> f64 {
        match self {
            Mode::Oscillator => w * w * MASS,
            Mode::Decay => w * MASS,
        }
    }

    /// The one-particle system of this mode.
    pub fn system(self, k: f64) -> ParticleSystem {
        let mut p = Particles::default();
        let (force, x0, v0) = match self {
            Mode::Oscillator => (
                Force::Penalty(Penalty {
                    k,
                    kd: 0.0,
                    shape: PenaltyShape::Plane {
                        point: Vec3::zeros(),
                        normal: Vec3::x(),
                    },
                    targets: Targets::All,
                }),
                1.0,
                0.0,
            ),
            Mode::Decay => (
                Force::Drag(Drag {
                    kd: k,
                    targets: Targets::All,
                }),
                0.0,
                1.0,
            ),
        };
        p.push(
            Vec3::new(x0, 0.0, 0.0),
            Vec3::new(v0, 0.0, 0.0),
            MASS,
            false,
        );
        let named = NamedForce {
            name: self.name().to_string(),
            force,
        };
        ParticleSystem::new(p, vec![named], vec![])
    }

    /// The mode's amplitude at a state.
    pub(super) fn amplitude(self, k: f64, x: &Vec3, v: &Vec3) -> f64 {
        match self {
            Mode::Oscillator => (k * x.x * x.x + MASS * v.x * v.x).sqrt(),
            Mode::Decay => v.x.abs(),
        }
    }

    /// The coordinate whose sign changes are counted.
    pub(super) fn coordinate(self, x: &Vec3, v: &Vec3) -> f64 {
        match self {
            Mode::Oscillator => x.x,
            Mode::Decay => v.x,
        }
    }

    /// How many times the exact solution's coordinate changes sign over (0, t].
    pub(super) fn exact_sign_changes(self, k: f64, t: f64) -> f64 {
        match self {
            // x = cos(w t): zeros at w t = pi/2 + j pi.
            Mode::Oscillator => (self.rate(k) * t / std::f64::consts::PI + 0.5).floor(),
            Mode::Decay => 0.0,
        }
    }

    /// The k axis: its label and its range.
    pub(super) fn k_axis(self) -> (&'static str, f64, f64) {
        match self {
            Mode::Oscillator => ("penalty stiffness k (N/m), w = sqrt(k/m)", 1.0, 1e6),
            Mode::Decay => ("drag coefficient k (N s/m), w = k/m", 1.0, 1e4),
        }
    }

    pub(super) fn axis(self) -> &'static str {
        match self {
            Mode::Oscillator => "imaginary",
            Mode::Decay => "negative real",
        }
    }
}

/// The range of h on both maps (s).
pub(super) const H_RANGE: (f64, f64) = (1e-4, 1.0);

/// What theory says of a method's step limit on a mode (h times |eigenvalue|).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Limit {
    /// Bounded for h w below this constant.
    At(f64),
    /// Growing for every h > 0.
    Never,
    /// Bounded for every h.
    Always,
    /// Not stated here.
    Unknown,
}

/// The theoretical limits (docs/design.md, "Integrators: facts to test against").
pub fn theoretical_limit(method: Method, mode: Mode) -> Limit {
    match (method, mode) {
        (Method::Euler | Method::Midpoint, Mode::Decay) => Limit::At(2.0),
        (Method::Euler | Method::Midpoint, Mode::Oscillator) => Limit::Never,
        (Method::SymplecticEuler, _) => Limit::At(2.0),
        (Method::Rk4, Mode::Decay) => Limit::At(2.7853),
        (Method::Rk4, Mode::Oscillator) => Limit::At(2.8284),
        (Method::Dopri5, Mode::Decay) => Limit::At(3.3066),
        _ if method.is_implicit() => Limit::Always,
        _ => Limit::Unknown,
    }
}

/// Where spurious oscillation starts in theory (h w), for the methods whose decay factor
/// turns negative: 1 - h w for explicit and symplectic Euler.
pub fn theoretical_onset(method: Method, mode: Mode) -> Option<f64> {
    match (method, mode) {
        (Method::Euler | Method::SymplecticEuler, Mode::Decay) => Some(1.0),
        _ => None,
    }
}
