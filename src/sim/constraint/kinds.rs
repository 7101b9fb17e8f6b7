//! The constraint kinds: what each one holds a particle (or a pair) to, as scalar rows of
//! C, J, C_dot and J_dot q_dot at a state.
//!
//! Every row is measured in metres with a unit-length gradient per particle, so that
//! J W J^T is w I (w the inverse mass) for a single particle on its own, and a compliance
//! alpha maps to a penalty spring of stiffness 1/alpha on the same C.

use super::Row;
use crate::sim::Vec3;

/// Two unit vectors that, with the unit `d`, make an orthonormal basis.
pub(crate) fn perpendiculars(d: &Vec3) -> (Vec3, Vec3) {
    // The axis least aligned with d gives a well-conditioned cross product.
    let a = d.iamin();
    let mut axis = Vec3::zeros();
    axis[a] = 1.0;
    let e1 = d.cross(&axis).normalize();
    let e2 = d.cross(&e1);
    (e1, e2)
}

/// A particle held to the line through `point` along the unit `direction`: two rows,
/// the offsets along two unit vectors perpendicular to it (linear, so J_dot = 0).
#[derive(Clone, Debug, PartialEq)]
pub struct OnLine {
    pub particle: u32,
    pub point: Vec3,
    pub direction: Vec3,
    /// The unit vectors perpendicular to `direction` the rows measure along.
    pub(crate) basis: [Vec3; 2],
}

impl OnLine {
    /// `direction` must be a unit vector.
    pub fn new(particle: u32, point: Vec3, direction: Vec3) -> Self {
        let (e1, e2) = perpendiculars(&direction);
        OnLine {
            particle,
            point,
            direction,
            basis: [e1, e2],
        }
    }

    pub(crate) fn eval(&self, x: &[Vec3], v: &[Vec3], rows: &mut [Row]) {
        let i = self.particle as usize;
        for (row, e) in rows.iter_mut().zip(&self.basis) {
            *row = Row::single(
                self.particle,
                *e,
                e.dot(&(x[i] - self.point)),
                e.dot(&v[i]),
                0.0,
            );
        }
    }
}

/// A particle held to the plane through `point` with unit `normal`: one linear row.
#[derive(Clone, Debug, PartialEq)]
pub struct OnPlane {
    pub particle: u32,
    pub point: Vec3,
    pub normal: Vec3,
}

impl OnPlane {
    pub(crate) fn eval(&self, x: &[Vec3], v: &[Vec3], rows: &mut [Row]) {
        let i = self.particle as usize;
        let n = self.normal;
        rows[0] = Row::single(
            self.particle,
            n,
            n.dot(&(x[i] - self.point)),
            n.dot(&v[i]),
            0.0,
        );
    }
}

/// A bead on a circular wire: centre, unit normal of the circle's plane, radius.
///
/// Two rows rather than one. A single scalar C (the distance to the circle, or
/// (|x - c|^2 - r^2)^2 + (n.(x - c))^2) has a zero or undefined gradient on the circle
/// itself, so J W J^T vanishes exactly where the solve is needed. The two rows used here
/// are the offset from the plane, n.(x - c), and the in-plane radial offset
/// |P (x - c)| - r with P = I - n n^T; their gradients n and u = P (x - c) / |P (x - c)|
/// are unit vectors and orthogonal everywhere (u lies in the plane), so J W J^T = w I at
/// every state away from the circle's axis, whatever the radius.
#[derive(Clone, Debug, PartialEq)]
pub struct OnCircle {
    pub particle: u32,
    pub center: Vec3,
    pub normal: Vec3,
    pub radius: f64,
}

impl OnCircle {
    pub(crate) fn eval(&self, x: &[Vec3], v: &[Vec3], rows: &mut [Row]) {
        let i = self.particle as usize;
        let n = self.normal;
        let d = x[i] - self.center;
        let vi = v[i];
        rows[0] = Row::single(self.particle, n, n.dot(&d), n.dot(&vi), 0.0);
        let rho = d - n * n.dot(&d);
        let len = rho.norm();
        let u = rho / len;
        // d/dt u = (P v - u (u.v)) / |rho|, so J_dot q_dot = (|P v|^2 - (u.v)^2) / |rho|.
        let pv = vi - n * n.dot(&vi);
        let uv = u.dot(&vi);
        let jdot = (pv.norm_squared() - uv * uv) / len;
        rows[1] = Row::single(self.particle, u, len - self.radius, uv, jdot);
    }
}

/// The row of a rod between particles `a` and `b` of length `length`:
/// C = |xa - xb| - length, J = [u, -u] with u the unit vector from b to a.
#[inline]
pub(crate) fn rod_row(a: u32, b: u32, length: f64, x: &[Vec3], v: &[Vec3]) -> Row {
    let d = x[a as usize] - x[b as usize];
    let w = v[a as usize] - v[b as usize];
    let len = d.norm();
    let u = d / len;
    let uw = u.dot(&w);
    Row {
        c: len - length,
        c_dot: uw,
        jdot_qdot: (w.norm_squared() - uw * uw) / len,
        ids: [a, b],
        j: [u, -u],
        len: 2,
    }
}

/// A fixed distance between two particles (a rod).
#[derive(Clone, Debug, PartialEq)]
pub struct Distance {
    pub particles: [u32; 2],
    pub length: f64,
}

impl Distance {
    pub(crate) fn eval(&self, x: &[Vec3], v: &[Vec3], rows: &mut [Row]) {
        let [a, b] = self.particles;
        rows[0] = rod_row(a, b, self.length, x, v);
    }
}

/// Rods between consecutive pairs (a chain's links), each its own row and its own
/// Gauss-Seidel group under XPBD.
#[derive(Clone, Debug, PartialEq)]
pub struct Rods {
    pub pairs: Vec<[u32; 2]>,
    pub lengths: Vec<f64>,
}

impl Rods {
    pub(crate) fn eval_pair(&self, k: usize, x: &[Vec3], v: &[Vec3], row: &mut Row) {
        let [a, b] = self.pairs[k];
        *row = rod_row(a, b, self.lengths[k], x, v);
    }
}

/// A particle held to a point that moves at a constant velocity (a hard dragging
/// constraint): target(t) = point + velocity (t - since). Three rows, x - target(t),
/// with C_dot = v - velocity and J_dot = 0.
#[derive(Clone, Debug, PartialEq)]
pub struct ToPoint {
    pub particle: u32,
    pub point: Vec3,
    pub velocity: Vec3,
    /// The time `point` was set: the target is there at that time.
    pub since: f64,
}

impl ToPoint {
    /// Where the target is at time `t`.
    pub fn target(&self, t: f64) -> Vec3 {
        self.point + self.velocity * (t - self.since)
    }

    pub(crate) fn eval(&self, t: f64, x: &[Vec3], v: &[Vec3], rows: &mut [Row]) {
        let i = self.particle as usize;
        let c = x[i] - self.target(t);
        let cd = v[i] - self.velocity;
        for (k, row) in rows.iter_mut().enumerate() {
            let mut e = Vec3::zeros();
            e[k] = 1.0;
            *row = Row::single(self.particle, e, c[k], cd[k], 0.0);
        }
    }
}
