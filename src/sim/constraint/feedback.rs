//! The constraints' scene-wide settings (the drift feedback, the solve's limits, the
//! projection after the step) and the run-time parameters that set them and each
//! constraint's own.

use super::Constraints;
use crate::sim::params::{Param, ParamError, Value};
use serde::Serialize;

/// The feedback that holds drift down, the solve's limits and the projection after the step:
/// the scene-wide parameters `constraints.ks`, `constraints.kd`, `constraints.tol`,
/// `constraints.max_iter`, `constraints.project`, `constraints.project_tol`,
/// `constraints.project_max_iter`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Feedback {
    /// Restoring gain (1/s^2): the constraint error obeys C'' = -ks C - kd C' on its own.
    pub ks: f64,
    /// Damping gain (1/s).
    pub kd: f64,
    /// Relative residual |b - A lambda| / |b| at which CG stops.
    pub tol: f64,
    /// CG iteration cap per solve. A chain of rods, whose J W J^T has a condition number
    /// growing with the square of its length, takes about one iteration per rod even
    /// warm-started; 1000 by default.
    pub max_iter: u32,
    /// Whether the positions and velocities are projected onto the hard constraints after
    /// every step (see `Constraints::stabilize`).
    pub project: bool,
    /// The projection's tolerance: it stops once every hard row has |C| at most this
    /// fraction of its length (and |C_dot| h as little).
    pub project_tol: f64,
    /// Most Newton passes on the positions per step.
    pub project_max_iter: u32,
}

impl Default for Feedback {
    /// ks = 400 / s^2 with kd = 2 sqrt(ks) = 40 / s: the error dynamics are critically
    /// damped at 20 rad/s, a time constant of three steps at 60 Hz. Measured on the bead
    /// (config/scenes/bead_on_wire.toml, 60 s at h = 1/60) without the projection: with
    /// these, rk4 keeps |C| below
    /// 1.3e-6 m and symplectic Euler below 2.4e-3 m; with ks = 100, kd = 20 symplectic
    /// Euler drifts to 6e-3 m and its energy error triples; with ks = 900, kd = 60 it is
    /// unstable at h = 1/30 (its error loop needs h kd < 2), and rk4's energy error grows
    /// with the gains (the feedback does work).
    ///
    /// The projection is on, to 1e-9 of each constraint's length in at most 20 Newton
    /// passes: on the shipped scenes it takes one or two passes a step (four on the rod
    /// chain under symplectic Euler) and holds |C| to 5e-11 m on the rods, 1e-9 m on the
    /// bead, whatever the integrator.
    fn default() -> Self {
        Feedback {
            ks: 400.0,
            kd: 40.0,
            tol: 1e-10,
            max_iter: 1000,
            project: true,
            project_tol: 1e-9,
            project_max_iter: 20,
        }
    }
}

impl Constraints {
    /// The scene-wide parameters, named `constraints.<field>`, then each constraint's.
    pub fn params(&self, out: &mut Vec<Param>) {
        let f = &self.feedback;
        out.push(
            Param::float("constraints.ks", f.ks, "drift feedback gain on C (1/s^2)")
                .at_least(0.0)
                .at_most(1e8),
        );
        out.push(
            Param::float("constraints.kd", f.kd, "drift feedback gain on dC/dt (1/s)")
                .at_least(0.0)
                .at_most(1e4),
        );
        out.push(
            Param::float(
                "constraints.tol",
                f.tol,
                "relative residual at which the constraint CG stops",
            )
            .at_least(1e-16)
            .at_most(0.1),
        );
        out.push(
            Param::int(
                "constraints.max_iter",
                f.max_iter as i64,
                "constraint CG iteration cap per solve",
            )
            .at_least(1.0)
            .at_most(1e6),
        );
        out.push(Param::bool(
            "constraints.project",
            f.project,
            "project positions and velocities onto the hard constraints after every step",
        ));
        out.push(
            Param::float(
                "constraints.project_tol",
                f.project_tol,
                "the projection's tolerance: |C| as a fraction of each constraint's length",
            )
            .at_least(1e-15)
            .at_most(0.1),
        );
        out.push(
            Param::int(
                "constraints.project_max_iter",
                f.project_max_iter as i64,
                "most Newton passes of the projection per step",
            )
            .at_least(1.0)
            .at_most(1000.0),
        );
        for c in &self.list {
            c.params(out);
        }
    }

    /// Sets `constraints.<field>` or `<constraint>.<field>` (checked against its `Param`)
    /// at time `t`. `Ok(false)` when `object` is no constraint.
    pub fn set(
        &mut self,
        object: &str,
        field: &str,
        value: &Value,
        t: f64,
    ) -> Result<bool, ParamError> {
        if object == "constraints" && !self.is_empty() {
            let f = &mut self.feedback;
            match field {
                "ks" => f.ks = value.as_f64(),
                "kd" => f.kd = value.as_f64(),
                "tol" => f.tol = value.as_f64(),
                "max_iter" => f.max_iter = value.as_f64() as u32,
                "project" => f.project = matches!(value, Value::Bool(true)),
                "project_tol" => f.project_tol = value.as_f64(),
                "project_max_iter" => f.project_max_iter = value.as_f64() as u32,
                _ => {
                    return Err(ParamError::NotFound {
                        name: format!("{object}.{field}"),
                    })
                }
            }
            return Ok(true);
        }
        let Some(c) = self.list.iter_mut().find(|c| c.name == object) else {
            return Ok(false);
        };
        c.set(field, value, t)?;
        self.measure_reach();
        Ok(true)
    }
}
