//! Damped springs in bulk: one object holds every spring of a chain or a cloth.

use super::{no_field, Eval, JacobianMode};
use crate::sim::lanes::Lanes;
use crate::sim::matrix::EdgeBlock;
use crate::sim::params::{Param, ParamError, Value};
use crate::sim::sparse::BlockSparse;
use crate::sim::{Mat3, Vec3};

/// Springs sharing a stiffness `ks` and damping `kd`, each with its own rest length.
///
/// Force on a, with d = xa - xb: f_a = -[ks (|d| - r) + kd (va - vb).d / |d|] d / |d|,
/// and f_b = -f_a.
///
/// A spring of rest length 0 is f_a = -ks d - kd ((va - vb).n) n (n = d / |d|), its
/// elastic part computed as -ks d itself, with df_a/dx_a = -ks I: linear, and defined at
/// every length, 0 included, so a zero-length oscillator passes through its anchor as
/// x'' = -(ks/m) x says. Its damping acts along d, which has no direction at |d| = 0: below
/// 1e-12 m it is left out (a force of at most kd |va - vb| over the 1e-12 m around the
/// anchor). A spring of positive rest length has no direction below that length either, and
/// exerts no force there at all.
#[derive(Clone, Debug)]
pub struct Springs {
    pub ks: f64,
    pub kd: f64,
    pub pairs: Vec<[u32; 2]>,
    pub rest: Vec<f64>,
    /// Where this object's edges start in the system's Jacobian pattern.
    pub edge_base: usize,
}

/// Below this length a spring has no direction: one of positive rest length exerts no force,
/// one of rest length 0 only its elastic -ks d.
const DEGENERATE: f64 = 1e-12;

impl Springs {
    #[inline]
    pub fn apply(&self, s: &Eval, f: &mut [Vec3]) {
        for (&[a, b], &r) in self.pairs.iter().zip(&self.rest) {
            let (a, b) = (a as usize, b as usize);
            let d = s.x[a] - s.x[b];
            if r == 0.0 {
                let fa = self.zero_length(d, s.v[a] - s.v[b]);
                f[a] += fa;
                f[b] -= fa;
                continue;
            }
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

    /// The force on a of a spring of rest length 0 stretched by `d` with relative velocity
    /// `dv`: -ks d, and the damping along d where d has a direction.
    #[inline(always)]
    fn zero_length(&self, d: Vec3, dv: Vec3) -> Vec3 {
        let mut fa = -self.ks * d;
        if self.kd != 0.0 {
            let l = d.norm();
            if l >= DEGENERATE {
                let n = d / l;
                fa -= (self.kd * dv.dot(&n)) * n;
            }
        }
        fa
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
            if r == 0.0 {
                let fa = -self.ks * d;
                f[a] += fa;
                f[b] -= fa;
                continue;
            }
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
    /// ks >= 0; df/dv = -kd n n^T (semidefinite likewise) in every mode. A spring of rest
    /// length 0 has J = -ks I exactly (and its damping's terms where |d| >= `DEGENERATE`).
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
            if l < DEGENERATE && r != 0.0 {
                continue;
            }
            let mut kx = -self.ks * id;
            let mut kv = Mat3::zeros();
            if l >= DEGENERATE {
                let n = d / l;
                let nn = n * n.transpose();
                let transverse = id - nn;
                if r != 0.0 {
                    let mut stretch = 1.0 - r / l;
                    if mode == JacobianMode::Solver {
                        stretch = stretch.max(0.0);
                    }
                    kx = -self.ks * (nn + stretch * transverse);
                }
                if mode == JacobianMode::Exact && self.kd != 0.0 {
                    let dv = s.v[a] - s.v[b];
                    let pdv = transverse * dv;
                    kx -= (self.kd / l) * (n * pdv.transpose() + dv.dot(&n) * transverse);
                }
                kv = -self.kd * nn;
            }
            let e = self.edge_base + k;
            for (m, blk) in [(&mut *jx, kx), (&mut *jv, kv)] {
                m.diag[a] += blk;
                m.diag[b] += blk;
                m.upper[e] -= blk;
                m.lower[e] -= blk;
            }
        }
    }

    /// This object's part of the implicit step's system matrix (see
    /// `integrate::matrix`): for each spring its block B = -(g Kv + g^2 Kx) as
    /// (n, alpha, beta), into `blocks` (this object's slots of the pattern), and, when `w`
    /// is given, Kx (w_a - w_b) into `jxw`. Kx is the solver-mode stiffness (transverse
    /// stretch 1 - r/l clamped at zero) unless `exact`, which keeps a compressed spring's
    /// negative transverse stiffness (the true Hessian of its energy). Springs are
    /// independent, so the chunks run on `lanes` in any order with the same result.
    #[allow(clippy::too_many_arguments)]
    pub fn solver_blocks(
        &self,
        s: &Eval,
        g: f64,
        exact: bool,
        w: Option<&[Vec3]>,
        blocks: &mut [EdgeBlock],
        jxw: &mut [Vec3],
        partials: &mut [f64],
        lanes: &Lanes,
    ) {
        let (ks, kd, g2) = (self.ks, self.kd, g * g);
        let (pairs, rest) = (&self.pairs, &self.rest);
        lanes.map2(blocks, jxw, partials, |springs, out, q| {
            for (k, e) in springs.enumerate() {
                let [a, b] = pairs[e];
                let (a, b) = (a as usize, b as usize);
                let d = s.x[a] - s.x[b];
                let l = d.norm();
                let n = if l >= DEGENERATE {
                    d / l
                } else if rest[e] == 0.0 {
                    // -ks d has the stiffness ks I at any length: B = g^2 ks I, whatever n.
                    Vec3::zeros()
                } else {
                    out[k] = EdgeBlock::default();
                    q[k] = Vec3::zeros();
                    continue;
                };
                let mut stretch = if rest[e] == 0.0 {
                    1.0
                } else {
                    1.0 - rest[e] / l
                };
                if !exact {
                    stretch = stretch.max(0.0);
                }
                out[k] = EdgeBlock {
                    n,
                    alpha: g2 * ks * stretch,
                    beta: g * kd + g2 * ks * (1.0 - stretch),
                };
                if let Some(w) = w {
                    let dw = w[a] - w[b];
                    q[k] = -ks * (stretch * dw + ((1.0 - stretch) * n.dot(&dw)) * n);
                }
            }
            0.0
        });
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
