//! Penalty force holding particles to a line or a plane: f = -k e - kd (de/dt).

use super::{add_diagonal, no_field, vec3, Eval, JacobianMode, Targets};
use crate::sim::params::{Param, ParamError, Value};
use crate::sim::sparse::BlockSparse;
use crate::sim::{Mat3, Vec3};

/// What the particles are held to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PenaltyShape {
    /// The line through `point` along the unit vector `direction`.
    Line { point: Vec3, direction: Vec3 },
    /// The plane through `point` with unit normal `normal`.
    Plane { point: Vec3, normal: Vec3 },
}

/// With e the offset of a particle from the line or plane, f = -k e - kd Q v, where Q projects
/// onto the directions the constraint acts in. For particle-on-line with the x axis this is
/// the course notes' [0, -k y].
#[derive(Clone, Debug)]
pub struct Penalty {
    pub k: f64,
    pub kd: f64,
    pub shape: PenaltyShape,
    pub targets: Targets,
}

impl Penalty {
    /// The projector Q onto the constrained directions, and the reference point.
    #[inline]
    fn projector(&self) -> (Mat3, Vec3) {
        match self.shape {
            PenaltyShape::Line { point, direction } => {
                (Mat3::identity() - direction * direction.transpose(), point)
            }
            PenaltyShape::Plane { point, normal } => (normal * normal.transpose(), point),
        }
    }

    #[inline]
    pub fn apply(&self, s: &Eval, f: &mut [Vec3]) {
        let (q, p) = self.projector();
        match &self.targets {
            // Every particle: one zipped pass, no indexing (the same sums).
            Targets::All => {
                for ((fi, xi), vi) in f.iter_mut().zip(s.x).zip(s.v) {
                    *fi -= q * (self.k * (xi - p) + self.kd * vi);
                }
            }
            targets => targets.for_each(f.len(), |i| {
                f[i] -= q * (self.k * (s.x[i] - p) + self.kd * s.v[i]);
            }),
        }
    }

    /// The stiffness part alone, -k Q e, added into `f`; returns the potential.
    #[inline]
    pub fn conservative(&self, s: &Eval, f: &mut [Vec3]) -> f64 {
        let (q, p) = self.projector();
        let mut e = 0.0;
        self.targets.for_each(f.len(), |i| {
            let offset = q * (s.x[i] - p);
            e += 0.5 * self.k * offset.norm_squared();
            f[i] -= self.k * offset;
        });
        e
    }

    pub fn potential(&self, s: &Eval) -> f64 {
        let (q, p) = self.projector();
        let mut e = 0.0;
        self.targets.for_each(s.x.len(), |i| {
            e += 0.5 * self.k * (q * (s.x[i] - p)).norm_squared()
        });
        e
    }

    /// df/dx = -k Q and df/dv = -kd Q in every mode: symmetric negative semidefinite
    /// (Q is a projector) for k, kd >= 0.
    pub fn jacobian(&self, _: &Eval, _: JacobianMode, jx: &mut BlockSparse, jv: &mut BlockSparse) {
        let (q, _) = self.projector();
        add_diagonal(&self.targets, &(-self.k * q), jx);
        add_diagonal(&self.targets, &(-self.kd * q), jv);
    }

    pub fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        out.push(
            Param::float(format!("{prefix}.k"), self.k, "penalty stiffness (N/m)")
                .at_least(0.0)
                .at_most(super::MAX_STIFFNESS),
        );
        out.push(
            Param::float(format!("{prefix}.kd"), self.kd, "penalty damping (N s/m)").at_least(0.0),
        );
        let (name, point) = match self.shape {
            PenaltyShape::Line { point, .. } | PenaltyShape::Plane { point, .. } => {
                (format!("{prefix}.point"), point)
            }
        };
        out.push(Param::vec3(
            name,
            vec3(&point),
            "a point on the line or plane (m)",
        ));
    }

    pub fn set(&mut self, field: &str, value: &Value) -> Result<(), ParamError> {
        match field {
            "k" => self.k = value.as_f64(),
            "kd" => self.kd = value.as_f64(),
            "point" => match &mut self.shape {
                PenaltyShape::Line { point, .. } | PenaltyShape::Plane { point, .. } => {
                    *point = Vec3::from(value.as_vec3())
                }
            },
            _ => return Err(no_field(field)),
        }
        Ok(())
    }
}
