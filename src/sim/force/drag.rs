//! Viscous drag: f = -kd v.

use super::{add_diagonal, no_field, Eval, JacobianMode, Targets};
use crate::sim::params::{Param, ParamError, Value};
use crate::sim::sparse::BlockSparse;
use crate::sim::{Mat3, Vec3};

#[derive(Clone, Debug)]
pub struct Drag {
    pub kd: f64,
    pub targets: Targets,
}

impl Drag {
    #[inline]
    pub fn apply(&self, s: &Eval, f: &mut [Vec3]) {
        match &self.targets {
            // Every particle: one zipped pass, no indexing (the same sums).
            Targets::All => {
                for (fi, vi) in f.iter_mut().zip(s.v) {
                    *fi -= self.kd * vi;
                }
            }
            targets => targets.for_each(f.len(), |i| f[i] -= self.kd * s.v[i]),
        }
    }

    pub fn potential(&self, _: &Eval) -> f64 {
        0.0
    }

    /// df/dv = -kd I in every mode: symmetric negative semidefinite for kd >= 0.
    pub fn jacobian(&self, _: &Eval, _: JacobianMode, _: &mut BlockSparse, jv: &mut BlockSparse) {
        add_diagonal(&self.targets, &(Mat3::identity() * -self.kd), jv);
    }

    pub fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        out.push(
            Param::float(
                format!("{prefix}.kd"),
                self.kd,
                "drag coefficient (N s/m); f = -kd v",
            )
            .at_least(0.0),
        );
    }

    pub fn set(&mut self, field: &str, value: &Value) -> Result<(), ParamError> {
        match field {
            "kd" => self.kd = value.as_f64(),
            _ => return Err(no_field(field)),
        }
        Ok(())
    }
}
