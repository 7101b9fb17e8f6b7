//! Constraints: geometric conditions C(q) = 0 on particles, held by a constraint force
//! (Witkin's constrained particle dynamics, `solve`) or by position projection (XPBD,
//! `integrate::xpbd`), and projected back onto after every step (`stabilize`).
//!
//! Each kind (`kinds`) evaluates its scalar rows at a state: C, its gradient J (one
//! 3-vector per particle the row touches, at most two), C_dot = J q_dot (plus dC/dt for a
//! moving target) and J_dot q_dot, into preallocated [`Row`]s. [`Constraint`] dispatches
//! once per object, like `Force`. `rank` checks a set for redundancy or conflict when a
//! scene is built.

mod feedback;
mod kinds;
mod project;
mod rank;
mod solve;
mod stabilize;

pub use feedback::Feedback;
pub use kinds::{Distance, OnCircle, OnLine, OnPlane, Rods, ToPoint};
pub use rank::{check_rank, ConstraintError, DENSE_RANK_MAX};
pub use solve::{Constraints, SolveStats};
pub use stabilize::Drift;

use super::force::vec3;
use super::params::{Param, ParamError, Value};
use super::Vec3;

/// One scalar constraint row at a state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    /// C: the violation (metres).
    pub c: f64,
    /// dC/dt = J q_dot (+ the explicit time derivative of a moving target).
    pub c_dot: f64,
    /// J_dot q_dot: the part of C's second derivative that does not come from accelerations.
    pub jdot_qdot: f64,
    /// The particles the row touches; only the first `len` are used.
    pub ids: [u32; 2],
    /// dC/dx of each touched particle.
    pub j: [Vec3; 2],
    pub len: u8,
}

impl Row {
    pub fn zero() -> Row {
        Row {
            c: 0.0,
            c_dot: 0.0,
            jdot_qdot: 0.0,
            ids: [0, 0],
            j: [Vec3::zeros(), Vec3::zeros()],
            len: 1,
        }
    }

    /// A row touching one particle.
    #[inline]
    pub(crate) fn single(i: u32, j: Vec3, c: f64, c_dot: f64, jdot_qdot: f64) -> Row {
        Row {
            c,
            c_dot,
            jdot_qdot,
            ids: [i, i],
            j: [j, Vec3::zeros()],
            len: 1,
        }
    }

    /// The touched particles with their gradients.
    #[inline]
    pub fn entries(&self) -> impl Iterator<Item = (usize, &Vec3)> {
        self.ids[..self.len as usize]
            .iter()
            .map(|&i| i as usize)
            .zip(&self.j[..self.len as usize])
    }

    /// sum over touched particles of J_i . y_i.
    #[inline]
    pub fn dot(&self, y: &[Vec3]) -> f64 {
        self.entries().map(|(i, j)| j.dot(&y[i])).sum()
    }

    /// y_i += s J_i for the touched particles.
    #[inline]
    pub fn scatter(&self, s: f64, y: &mut [Vec3]) {
        for (i, j) in self.entries() {
            y[i] += s * j;
        }
    }

    /// The row's diagonal entry of J W J^T: sum of w_i |J_i|^2.
    #[inline]
    pub fn weight(&self, inv_mass: &[f64]) -> f64 {
        self.entries()
            .map(|(i, j)| inv_mass[i] * j.norm_squared())
            .sum()
    }
}

/// One constraint object.
#[derive(Clone, Debug, PartialEq)]
pub enum Constraint {
    OnLine(OnLine),
    OnPlane(OnPlane),
    OnCircle(OnCircle),
    Distance(Distance),
    Rods(Rods),
    ToPoint(ToPoint),
}

impl Constraint {
    /// Independent groups of rows (XPBD projects one group at a time): the pairs of a
    /// `Rods`, one for every other kind.
    pub fn groups(&self) -> usize {
        match self {
            Constraint::Rods(r) => r.pairs.len(),
            _ => 1,
        }
    }

    /// Rows per group.
    pub fn group_rows(&self) -> usize {
        match self {
            Constraint::OnLine(_) | Constraint::OnCircle(_) => 2,
            Constraint::OnPlane(_) | Constraint::Distance(_) | Constraint::Rods(_) => 1,
            Constraint::ToPoint(_) => 3,
        }
    }

    /// All of its scalar rows.
    pub fn rows(&self) -> usize {
        self.groups() * self.group_rows()
    }

    /// Evaluates group `g`'s rows at (t, x, v) into `rows` (`group_rows()` of them).
    #[inline]
    pub fn eval_group(&self, g: usize, t: f64, x: &[Vec3], v: &[Vec3], rows: &mut [Row]) {
        match self {
            Constraint::OnLine(k) => k.eval(x, v, rows),
            Constraint::OnPlane(k) => k.eval(x, v, rows),
            Constraint::OnCircle(k) => k.eval(x, v, rows),
            Constraint::Distance(k) => k.eval(x, v, rows),
            Constraint::Rods(k) => k.eval_pair(g, x, v, &mut rows[0]),
            Constraint::ToPoint(k) => k.eval(t, x, v, rows),
        }
    }

    /// Evaluates every row at (t, x, v) into `rows` (`rows()` of them).
    #[inline]
    pub fn eval(&self, t: f64, x: &[Vec3], v: &[Vec3], rows: &mut [Row]) {
        match self {
            Constraint::Rods(k) => {
                for (g, row) in rows.iter_mut().enumerate() {
                    k.eval_pair(g, x, v, row);
                }
            }
            other => other.eval_group(0, t, x, v, rows),
        }
    }

    /// The particles it touches (with repeats for rods), for checks.
    pub fn particles(&self) -> Vec<u32> {
        match self {
            Constraint::OnLine(k) => vec![k.particle],
            Constraint::OnPlane(k) => vec![k.particle],
            Constraint::OnCircle(k) => vec![k.particle],
            Constraint::Distance(k) => k.particles.to_vec(),
            Constraint::Rods(k) => k.pairs.iter().flatten().copied().collect(),
            Constraint::ToPoint(k) => vec![k.particle],
        }
    }

    /// Whether it moves on its own (a target with a velocity): it then does work.
    pub fn is_moving(&self) -> bool {
        matches!(self, Constraint::ToPoint(k) if k.velocity != Vec3::zeros())
    }

    pub fn kind_name(&self) -> &'static str {
        match self {
            Constraint::OnLine(_) => "on_line",
            Constraint::OnPlane(_) => "on_plane",
            Constraint::OnCircle(_) => "on_circle",
            Constraint::Distance(_) => "distance",
            Constraint::Rods(_) => "rods",
            Constraint::ToPoint(_) => "to_point",
        }
    }

    /// Appends its geometric parameters, named `<prefix>.<field>`.
    fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        let point =
            |name: &str, p: &Vec3, doc: &str| Param::vec3(format!("{prefix}.{name}"), vec3(p), doc);
        match self {
            Constraint::OnLine(k) => out.push(point("point", &k.point, "a point on the line (m)")),
            Constraint::OnPlane(k) => {
                out.push(point("point", &k.point, "a point on the plane (m)"))
            }
            Constraint::OnCircle(k) => {
                out.push(point("center", &k.center, "the circle's centre (m)"));
                out.push(
                    Param::float(
                        format!("{prefix}.radius"),
                        k.radius,
                        "the circle's radius (m)",
                    )
                    .above(0.0),
                );
            }
            Constraint::Distance(k) => out.push(
                Param::float(format!("{prefix}.length"), k.length, "the rod's length (m)")
                    .above(0.0),
            ),
            Constraint::Rods(_) => {}
            Constraint::ToPoint(k) => {
                out.push(point(
                    "point",
                    &k.point,
                    "the target, where it is when set (m)",
                ));
                out.push(point(
                    "velocity",
                    &k.velocity,
                    "the target's velocity from then on (m/s)",
                ));
            }
        }
    }

    /// Sets one geometric field (already checked against its `Param`) at time `t`.
    fn set(&mut self, field: &str, value: &Value, t: f64) -> Result<(), ParamError> {
        let v3 = || Vec3::from(value.as_vec3());
        match (self, field) {
            (Constraint::OnLine(k), "point") => k.point = v3(),
            (Constraint::OnPlane(k), "point") => k.point = v3(),
            (Constraint::OnCircle(k), "center") => k.center = v3(),
            (Constraint::OnCircle(k), "radius") => k.radius = value.as_f64(),
            (Constraint::Distance(k), "length") => k.length = value.as_f64(),
            (Constraint::ToPoint(k), "point") => {
                k.point = v3();
                k.since = t;
            }
            (Constraint::ToPoint(k), "velocity") => {
                // The target carries on from where it is now.
                k.point = k.target(t);
                k.since = t;
                k.velocity = v3();
            }
            _ => {
                return Err(ParamError::NotFound {
                    name: field.to_string(),
                })
            }
        }
        Ok(())
    }
}

/// The largest compliance a scene or a parameter may set (m/N): a spring of 1e-9 N/m.
pub const MAX_COMPLIANCE: f64 = 1e9;

/// A constraint with the name a scene gave it (the prefix of its parameters) and its
/// compliance.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedConstraint {
    pub name: String,
    pub constraint: Constraint,
    /// Compliance alpha (m/N): 0 is a hard constraint; alpha > 0 makes it behave like a
    /// penalty spring of stiffness 1/alpha on the same C (force -J^T C / alpha).
    pub alpha: f64,
}

impl NamedConstraint {
    pub fn hard(name: &str, constraint: Constraint) -> Self {
        NamedConstraint {
            name: name.to_string(),
            constraint,
            alpha: 0.0,
        }
    }

    /// Appends its parameters, `<name>.alpha` and the kind's own.
    pub fn params(&self, out: &mut Vec<Param>) {
        out.push(
            Param::float(
                format!("{}.alpha", self.name),
                self.alpha,
                "compliance (m/N): 0 hard, 1/k like a penalty spring of stiffness k",
            )
            .at_least(0.0)
            .at_most(MAX_COMPLIANCE),
        );
        self.constraint.params(&self.name, out);
    }

    /// Sets one field (already checked against its `Param`) at time `t`.
    pub fn set(&mut self, field: &str, value: &Value, t: f64) -> Result<(), ParamError> {
        match field {
            "alpha" => {
                self.alpha = value.as_f64();
                Ok(())
            }
            _ => self.constraint.set(field, value, t),
        }
    }
}
