//! Gravity: f = m G on every particle.

use super::{no_field, vec3, Eval, JacobianMode};
use crate::sim::params::{Param, ParamError, Value};
use crate::sim::sparse::BlockSparse;
use crate::sim::Vec3;

#[derive(Clone, Debug)]
pub struct Gravity {
    pub g: Vec3,
}

impl Gravity {
    #[inline]
    pub fn apply(&self, s: &Eval, f: &mut [Vec3]) {
        for (fi, &m) in f.iter_mut().zip(s.mass) {
            *fi += m * self.g;
        }
    }

    pub fn potential(&self, s: &Eval) -> f64 {
        -s.x.iter()
            .zip(s.mass)
            .map(|(x, m)| m * self.g.dot(x))
            .sum::<f64>()
    }

    pub fn jacobian(&self, _: &Eval, _: JacobianMode, _: &mut BlockSparse, _: &mut BlockSparse) {}

    pub fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        out.push(Param::vec3(
            format!("{prefix}.g"),
            vec3(&self.g),
            "gravitational acceleration G (m/s^2); f = m G",
        ));
    }

    pub fn set(&mut self, field: &str, value: &Value) -> Result<(), ParamError> {
        match field {
            "g" => self.g = Vec3::from(value.as_vec3()),
            _ => return Err(no_field(field)),
        }
        Ok(())
    }
}
