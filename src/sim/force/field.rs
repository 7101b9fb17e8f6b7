//! Force fields that depend on position or time: a gusting wind and a radial attractor/vortex.

use super::{add_diagonal, no_field, vec3, Eval, JacobianMode, Targets};
use crate::sim::params::{Param, ParamError, Value};
use crate::sim::sparse::BlockSparse;
use crate::sim::{Mat3, Vec3};
use std::f64::consts::TAU;

/// A uniform wind whose velocity varies in time: w(t) = velocity + gust sin(2 pi frequency t);
/// each particle feels air drag toward it, f = k (w(t) - v).
#[derive(Clone, Debug)]
pub struct Wind {
    pub k: f64,
    pub velocity: Vec3,
    pub gust: Vec3,
    pub frequency: f64,
    pub targets: Targets,
}

impl Wind {
    #[inline]
    pub fn air_velocity(&self, t: f64) -> Vec3 {
        self.velocity + self.gust * (TAU * self.frequency * t).sin()
    }

    #[inline]
    pub fn apply(&self, s: &Eval, f: &mut [Vec3]) {
        let w = self.air_velocity(s.t);
        match &self.targets {
            // Every particle: one zipped pass, no indexing (the same sums).
            Targets::All => {
                for (fi, vi) in f.iter_mut().zip(s.v) {
                    *fi += self.k * (w - vi);
                }
            }
            targets => targets.for_each(f.len(), |i| f[i] += self.k * (w - s.v[i])),
        }
    }

    pub fn potential(&self, _: &Eval) -> f64 {
        0.0
    }

    /// df/dv = -k I in every mode: symmetric negative semidefinite for k >= 0.
    pub fn jacobian(&self, _: &Eval, _: JacobianMode, _: &mut BlockSparse, jv: &mut BlockSparse) {
        add_diagonal(&self.targets, &(Mat3::identity() * -self.k), jv);
    }

    pub fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        out.push(
            Param::float(format!("{prefix}.k"), self.k, "drag toward the air (N s/m)")
                .at_least(0.0),
        );
        out.push(Param::vec3(
            format!("{prefix}.velocity"),
            vec3(&self.velocity),
            "mean wind velocity (m/s)",
        ));
        out.push(Param::vec3(
            format!("{prefix}.gust"),
            vec3(&self.gust),
            "gust amplitude (m/s)",
        ));
        out.push(
            Param::float(
                format!("{prefix}.frequency"),
                self.frequency,
                "gust frequency (Hz)",
            )
            .at_least(0.0),
        );
    }

    pub fn set(&mut self, field: &str, value: &Value) -> Result<(), ParamError> {
        match field {
            "k" => self.k = value.as_f64(),
            "velocity" => self.velocity = Vec3::from(value.as_vec3()),
            "gust" => self.gust = Vec3::from(value.as_vec3()),
            "frequency" => self.frequency = value.as_f64(),
            _ => return Err(no_field(field)),
        }
        Ok(())
    }
}

/// A radial field about `center`: with r = x - center and s = sqrt(|r|^2 + softening^2),
/// f = -attract r / s + swirl (axis x r) / s. The attracting part is conservative with
/// potential attract s; the swirl turns particles about `axis` (a vortex).
///
/// Jacobians (position only; df/dv = 0), with eps the softening, n = r / |r| and H the
/// potential's Hessian, H = attract (I / s - r r^T / s^3), whose eigenvalues are
/// attract / s (transverse, twice) and attract eps^2 / s^3 (along n):
/// - `Exact`: the true df/dx = -H + swirl ([axis]x / s - (axis x r) r^T / s^3).
/// - `Symmetric`: -H alone. The swirl's derivative is not symmetric (and its work is
///   external), so it is left out; -H is negative definite for an attracting field
///   and positive definite for a repelling one (attract < 0).
/// - `Solver`: -H with each eigen-part clamped at zero, the definiteness-clamped Hessian.
///   Both eigenvalues of H have the sign of `attract`, so this is -H for an attracting
///   field and nothing for a repelling one: symmetric negative semidefinite either way.
#[derive(Clone, Debug)]
pub struct Radial {
    pub center: Vec3,
    pub axis: Vec3,
    pub attract: f64,
    pub swirl: f64,
    pub softening: f64,
    pub targets: Targets,
}

impl Radial {
    #[inline]
    pub fn apply(&self, s: &Eval, f: &mut [Vec3]) {
        self.targets.for_each(f.len(), |i| {
            let r = s.x[i] - self.center;
            let inv = 1.0 / (r.norm_squared() + self.softening * self.softening).sqrt();
            f[i] += inv * (self.swirl * self.axis.cross(&r) - self.attract * r);
        });
    }

    /// The attracting part alone, -attract r / s, added into `f`; returns its potential.
    #[inline]
    pub fn conservative(&self, s: &Eval, f: &mut [Vec3]) -> f64 {
        let mut e = 0.0;
        self.targets.for_each(f.len(), |i| {
            let r = s.x[i] - self.center;
            let sn = (r.norm_squared() + self.softening * self.softening).sqrt();
            e += self.attract * sn;
            f[i] -= (self.attract / sn) * r;
        });
        e
    }

    /// Adds the swirl part alone, swirl (axis x r) / s: the part that does work from
    /// outside the mechanical energy (the attracting part's work is already in its
    /// potential).
    #[inline]
    pub fn apply_swirl(&self, s: &Eval, f: &mut [Vec3]) {
        if self.swirl == 0.0 {
            return;
        }
        self.targets.for_each(f.len(), |i| {
            let r = s.x[i] - self.center;
            let inv = 1.0 / (r.norm_squared() + self.softening * self.softening).sqrt();
            f[i] += (inv * self.swirl) * self.axis.cross(&r);
        });
    }

    pub fn potential(&self, s: &Eval) -> f64 {
        let mut e = 0.0;
        self.targets.for_each(s.x.len(), |i| {
            let r = s.x[i] - self.center;
            e += self.attract * (r.norm_squared() + self.softening * self.softening).sqrt();
        });
        e
    }

    pub fn jacobian(
        &self,
        s: &Eval,
        mode: JacobianMode,
        jx: &mut BlockSparse,
        _: &mut BlockSparse,
    ) {
        let eps2 = self.softening * self.softening;
        let id = Mat3::identity();
        match mode {
            JacobianMode::Exact => {
                let cross = self.axis.cross_matrix();
                self.targets.for_each(s.x.len(), |i| {
                    let r = s.x[i] - self.center;
                    let sn = (r.norm_squared() + eps2).sqrt();
                    let g = self.swirl * self.axis.cross(&r) - self.attract * r;
                    // f = g / s with dg/dx = swirl [axis]x - attract I and ds/dx = r^T / s.
                    let dg = self.swirl * cross - self.attract * id;
                    jx.diag[i] += dg / sn - g * r.transpose() / (sn * sn * sn);
                });
            }
            JacobianMode::Symmetric | JacobianMode::Solver => {
                // Both eigenvalues of H (attract / s and attract eps^2 / s^3) have the sign
                // of attract: clamping each at zero keeps H whole or drops it.
                let attract = match mode {
                    JacobianMode::Solver => self.attract.max(0.0),
                    _ => self.attract,
                };
                if attract == 0.0 {
                    return;
                }
                self.targets.for_each(s.x.len(), |i| {
                    let r = s.x[i] - self.center;
                    let sn = (r.norm_squared() + eps2).sqrt();
                    jx.diag[i] -= attract * (id / sn - r * r.transpose() / (sn * sn * sn));
                });
            }
        }
    }

    pub fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        out.push(Param::vec3(
            format!("{prefix}.center"),
            vec3(&self.center),
            "field center (m)",
        ));
        out.push(Param::float(
            format!("{prefix}.attract"),
            self.attract,
            "pull toward the center (N); negative repels",
        ));
        out.push(Param::float(
            format!("{prefix}.swirl"),
            self.swirl,
            "swirl about the axis (N)",
        ));
        out.push(
            Param::float(
                format!("{prefix}.softening"),
                self.softening,
                "softening length (m), keeps the field finite at the center",
            )
            .above(0.0),
        );
    }

    pub fn set(&mut self, field: &str, value: &Value) -> Result<(), ParamError> {
        match field {
            "center" => self.center = Vec3::from(value.as_vec3()),
            "attract" => self.attract = value.as_f64(),
            "swirl" => self.swirl = value.as_f64(),
            "softening" => self.softening = value.as_f64(),
            _ => return Err(no_field(field)),
        }
        Ok(())
    }
}
