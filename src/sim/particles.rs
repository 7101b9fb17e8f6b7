//! Particle state in structure-of-arrays form: position, velocity, force accumulator, mass.

use super::Vec3;
use serde::{Deserialize, Serialize};

/// The particles of a system, one entry per particle in each array.
///
/// `inv_mass` is zero for pinned particles (infinite mass): they are never integrated and
/// their rows in the implicit system are filtered out, so they stay exactly where they are.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Particles {
    pub x: Vec<Vec3>,
    pub v: Vec<Vec3>,
    /// Force accumulator, written by `derive`.
    #[serde(skip)]
    pub f: Vec<Vec3>,
    pub mass: Vec<f64>,
    pub inv_mass: Vec<f64>,
    pub pinned: Vec<bool>,
}

impl Particles {
    pub fn with_capacity(n: usize) -> Self {
        Particles {
            x: Vec::with_capacity(n),
            v: Vec::with_capacity(n),
            f: Vec::with_capacity(n),
            mass: Vec::with_capacity(n),
            inv_mass: Vec::with_capacity(n),
            pinned: Vec::with_capacity(n),
        }
    }

    /// Adds a particle and returns its index.
    pub fn push(&mut self, x: Vec3, v: Vec3, mass: f64, pinned: bool) -> usize {
        self.x.push(x);
        self.v.push(if pinned { Vec3::zeros() } else { v });
        self.f.push(Vec3::zeros());
        self.mass.push(mass);
        self.inv_mass.push(if pinned { 0.0 } else { 1.0 / mass });
        self.pinned.push(pinned);
        self.x.len() - 1
    }

    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Phase-space dimension: 6 per particle, [x, v].
    pub fn dim(&self) -> usize {
        6 * self.len()
    }

    /// Writes the phase-space state [x_0 .. x_n, v_0 .. v_n] into `out` (length `dim()`).
    pub fn get_state(&self, out: &mut [f64]) {
        let n = self.len();
        assert_eq!(out.len(), 6 * n, "phase-space buffer has the wrong length");
        let (xs, vs) = out.split_at_mut(3 * n);
        for i in 0..n {
            xs[3 * i..3 * i + 3].copy_from_slice(self.x[i].as_slice());
            vs[3 * i..3 * i + 3].copy_from_slice(self.v[i].as_slice());
        }
    }

    /// Kinetic energy, sum of m v^2 / 2 over free particles.
    pub fn kinetic_energy(&self) -> f64 {
        self.v
            .iter()
            .zip(&self.mass)
            .zip(&self.pinned)
            .filter(|(_, &p)| !p)
            .map(|((v, m), _)| 0.5 * m * v.norm_squared())
            .sum()
    }
}
