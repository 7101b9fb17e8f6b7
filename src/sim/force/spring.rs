//! Damped springs in bulk: one object holds every spring of a chain or a cloth.

use super::{no_field, Eval, JacobianMode};
use crate::sim::params::{Param, ParamError, Value};
use crate::sim::sparse::BlockSparse;
use crate::sim::{Mat3, Vec3};

/// Springs sharing a stiffness `ks` and damping `kd`, each with its own rest length.
///
/// Force on a, with d = xa - xb: f_a = -[ks (|d| - r) + kd (va - vb).d / |d|] d / |d|,
/// and f_b = -f_a.
#[derive(Clone, Debug)]
pub struct Springs {
    pub ks: f64,
    pub kd: f64,
    pub pairs: Vec<[u32; 2]>,
    pub rest: Vec<f64>,
    /// Where this object's edges start in the system's Jacobian pattern.
    pub edge_base: usize,
}

/// Below this length a spring has no direction and exerts no force.
const DEGENERATE: f64 = 1e-12;

impl Springs {
    #[inline]
    pub fn apply(&self, s: &Eval, f: &mut [Vec3]) {
        for (&[a, b], &r) in self.pairs.iter().zip(&self.rest) {
            let (a, b) = (a as usize, b as usize);
            let d = s.x[a] - s.x[b];
            let l = d.norm();
            if l < DEGENERATE {
                continue;
            }
            let n = d / l;
            let closing = (s.v[a] - s.v[b]).dot(&n);
            let fa = -(self.ks * (l - r) + self.kd * closing) * n;
            f[a] += fa;
            f[b] -= fa;
        }
    }

    /// The stiffness part alone, f_a = -ks (|d| - r) d / |d|, added into `f`; returns the
    /// potential.
    #[inline]
    pub fn conservative(&self, s: &Eval, f: &mut [Vec3]) -> f64 {
        let mut energy = 0.0;
        for (&[a, b], &r) in self.pairs.iter().zip(&self.rest) {
            let (a, b) = (a as usize, b as usize);
            let d = s.x[a] - s.x[b];
            let l = d.norm();
            energy += 0.5 * self.ks * (l - r) * (l - r);
            if l < DEGENERATE {
                continue;
            }
            let fa = -(self.ks * (l - r) / l) * d;
            f[a] += fa;
            f[b] -= fa;
        }
        energy
    }

    pub fn potential(&self, s: &Eval) -> f64 {
        self.pairs
            .iter()
            .zip(&self.rest)
            .map(|(&[a, b], &r)| {
                let l = (s.x[a as usize] - s.x[b as usize]).norm();
                0.5 * self.ks * (l - r) * (l - r)
            })
            .sum()
    }

    /// Each spring adds J to the diagonal blocks of a and b and -J to both off-diagonal
    /// blocks, where J = df_a/dx_a (and likewise for velocities).
    ///
    /// `Exact`: J = -ks [n n^T + (1 - r/l)(I - n n^T)] minus the damping's position
    /// derivative (not symmetric). `Symmetric`: the same without the damping term, so
    /// indefinite when compressed (1 - r/l < 0). `Solver`: 1 - r/l clamped at zero as well,
    /// so J and the spring's [[J, -J], [-J, J]] are symmetric negative semidefinite for
    /// ks >= 0; df/dv = -kd n n^T (semidefinite likewise) in every mode.
    pub fn jacobian(
        &self,
        s: &Eval,
        mode: JacobianMode,
        jx: &mut BlockSparse,
        jv: &mut BlockSparse,
    ) {
        let id = Mat3::identity();
        for (k, (&[a, b], &r)) in self.pairs.iter().zip(&self.rest).enumerate() {
            let (a, b) = (a as usize, b as usize);
            let d = s.x[a] - s.x[b];
            let l = d.norm();
            if l < DEGENERATE {
                continue;
            }
            let n = d / l;
            let nn = n * n.transpose();
            let transverse = id - nn;
            let mut stretch = 1.0 - r / l;
            if mode == JacobianMode::Solver {
                stretch = stretch.max(0.0);
            }
            let mut kx = -self.ks * (nn + stretch * transverse);
            if mode == JacobianMode::Exact && self.kd != 0.0 {
                let dv = s.v[a] - s.v[b];
                let pdv = transverse * dv;
                kx -= (self.kd / l) * (n * pdv.transpose() + dv.dot(&n) * transverse);
            }
            let kv = -self.kd * nn;
            let e = self.edge_base + k;
            for (m, blk) in [(&mut *jx, kx), (&mut *jv, kv)] {
                m.diag[a] += blk;
                m.diag[b] += blk;
                m.upper[e] -= blk;
                m.lower[e] -= blk;
            }
        }
    }

    pub fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        out.push(
            Param::float(format!("{prefix}.ks"), self.ks, "spring stiffness (N/m)")
                .at_least(0.0)
                .at_most(super::MAX_STIFFNESS),
        );
        out.push(
            Param::float(format!("{prefix}.kd"), self.kd, "spring damping (N s/m)").at_least(0.0),
        );
    }

    pub fn set(&mut self, field: &str, value: &Value) -> Result<(), ParamError> {
        match field {
            "ks" => self.ks = value.as_f64(),
            "kd" => self.kd = value.as_f64(),
            _ => return Err(no_field(field)),
        }
        Ok(())
    }
}
