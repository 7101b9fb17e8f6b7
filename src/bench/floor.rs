//! The floor: a hand-written step over flat `f64` arrays, the cost particled's own step is
//! measured against ("no per-step tax").
//!
//! [`Floor::new`] takes the same [`ParticleSystem`] a bench scene builds (as `peer` does for
//! ode_solvers) and copies it into plain arrays: positions, velocities and inverse masses as
//! `Vec<f64>` of 3n, springs as index, rest-length, stiffness and damping arrays. Its
//! derivative is one loop over the springs and one fused loop over the particles (drag,
//! penalty, constant forces, gravity and wind, then f/m), with no trait objects, no force-object
//! dispatch and no nalgebra; on top of it fixed-step RK4 and symplectic Euler, written as
//! particled's (`sim::integrate::explicit`) are, and after each step the plane contacts, as
//! `Simulation::step` resolves them.
//!
//! The force laws are those of `sim::force` (springs, penalty, constant, drag, gravity,
//! wind) and the contact law that of `sim::collide`, evaluated in the same arithmetic order,
//! so the floor reproduces particled's `rk4` and `symplectic_euler` bit for bit whenever the
//! system's spring objects come before its per-particle forces, those are in the fused
//! loop's order, and no particle has two constant forces: [`Floor::bitwise`] says whether
//! that holds. Otherwise the sums are the same up to rounding. Scenes with radial or
//! mouse-spring forces, a second per-particle force of one kind, penalty, drag or wind on a
//! subset of the particles, or user forces are refused ([`Floor::new`] says which).

use crate::sim::collide::CONTACT_EPS;
use crate::sim::force::{Force, PenaltyShape, Targets};
use crate::sim::{Mat3, ParticleSystem, Vec3};
use std::f64::consts::TAU;

/// Below this length a spring has no direction and exerts no force (as `Springs`).
const DEGENERATE: f64 = 1e-12;

/// The penalty law: f = -Q (k (x - p) + kd v), Q row-major.
#[derive(Clone, Debug)]
struct PenaltyLaw {
    k: f64,
    kd: f64,
    q: [[f64; 3]; 3],
    point: [f64; 3],
}

/// The wind law: w(t) = velocity + gust sin(2 pi frequency t), f = k (w(t) - v).
#[derive(Clone, Debug)]
struct WindLaw {
    k: f64,
    velocity: [f64; 3],
    gust: [f64; 3],
    frequency: f64,
}

/// A plane collider, as `sim::collide::Plane`.
#[derive(Clone, Debug)]
struct PlaneLaw {
    point: [f64; 3],
    normal: [f64; 3],
    restitution: f64,
    friction: f64,
    rest_speed: f64,
}

/// The force laws of a system, flattened.
#[derive(Clone, Debug)]
struct Laws {
    mass: Vec<f64>,
    inv_mass: Vec<f64>,
    spring_a: Vec<u32>,
    spring_b: Vec<u32>,
    rest: Vec<f64>,
    ks: Vec<f64>,
    kd: Vec<f64>,
    penalty: Option<PenaltyLaw>,
    /// The constant forces, 3 per particle (zero where none acts).
    constant: Option<Vec<f64>>,
    drag: Option<f64>,
    gravity: Option<[f64; 3]>,
    wind: Option<WindLaw>,
}

impl Laws {
    /// The accelerations at (t, x, v) into `a`, with `f` as the force accumulator.
    #[inline]
    fn derive(&self, t: f64, x: &[f64], v: &[f64], f: &mut [f64], a: &mut [f64]) {
        f.fill(0.0);
        for k in 0..self.rest.len() {
            let ia = 3 * self.spring_a[k] as usize;
            let ib = 3 * self.spring_b[k] as usize;
            let d0 = x[ia] - x[ib];
            let d1 = x[ia + 1] - x[ib + 1];
            let d2 = x[ia + 2] - x[ib + 2];
            let l = (d0 * d0 + d1 * d1 + d2 * d2).sqrt();
            if l < DEGENERATE {
                continue;
            }
            let (n0, n1, n2) = (d0 / l, d1 / l, d2 / l);
            let closing =
                (v[ia] - v[ib]) * n0 + (v[ia + 1] - v[ib + 1]) * n1 + (v[ia + 2] - v[ib + 2]) * n2;
            let s = -(self.ks[k] * (l - self.rest[k]) + self.kd[k] * closing);
            let (f0, f1, f2) = (s * n0, s * n1, s * n2);
            f[ia] += f0;
            f[ia + 1] += f1;
            f[ia + 2] += f2;
            f[ib] -= f0;
            f[ib + 1] -= f1;
            f[ib + 2] -= f2;
        }
        let wind = self.wind.as_ref().map(|w| {
            let s = (TAU * w.frequency * t).sin();
            (
                w.k,
                [
                    w.velocity[0] + w.gust[0] * s,
                    w.velocity[1] + w.gust[1] * s,
                    w.velocity[2] + w.gust[2] * s,
                ],
            )
        });
        for i in 0..self.mass.len() {
            let (m, w) = (self.mass[i], self.inv_mass[i]);
            let j = 3 * i;
            let mut fi = [f[j], f[j + 1], f[j + 2]];
            if let Some(kd) = self.drag {
                for (c, fc) in fi.iter_mut().enumerate() {
                    *fc -= kd * v[j + c];
                }
            }
            if let Some(p) = &self.penalty {
                let e: [f64; 3] =
                    std::array::from_fn(|c| p.k * (x[j + c] - p.point[c]) + p.kd * v[j + c]);
                for (fc, q) in fi.iter_mut().zip(&p.q) {
                    *fc -= q[0] * e[0] + q[1] * e[1] + q[2] * e[2];
                }
            }
            for (c, fc) in fi.iter_mut().enumerate() {
                if let Some(constant) = &self.constant {
                    *fc += constant[j + c];
                }
                if let Some(g) = self.gravity {
                    *fc += m * g[c];
                }
                if let Some((k, air)) = wind {
                    *fc += k * (air[c] - v[j + c]);
                }
                f[j + c] = *fc;
                a[j + c] = *fc * w;
            }
        }
    }
}

/// The order of the fused per-particle loop: drag, penalty, constant, gravity, wind (a
/// scene's forces come in the order of their names, which is this one on the suite's
/// scenes).
fn rank(force: &Force) -> Option<u8> {
    match force {
        Force::Drag(_) => Some(0),
        Force::Penalty(_) => Some(1),
        Force::Constant(_) => Some(2),
        Force::Gravity(_) => Some(3),
        Force::Wind(_) => Some(4),
        _ => None,
    }
}

fn arr(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Copies the force objects of `system` into flat laws; false in the second place when
/// the floor's order of summation is not the system's.
fn laws(system: &ParticleSystem) -> Result<(Laws, bool), String> {
    let p = &system.particles;
    let n = p.len();
    let mut laws = Laws {
        mass: p.mass.clone(),
        inv_mass: p.inv_mass.clone(),
        spring_a: Vec::new(),
        spring_b: Vec::new(),
        rest: Vec::new(),
        ks: Vec::new(),
        kd: Vec::new(),
        penalty: None,
        constant: None,
        drag: None,
        gravity: None,
        wind: None,
    };
    let mut bitwise = true;
    let mut last_rank: Option<u8> = None;
    for named in system.forces() {
        let name = &named.name;
        let all = |t: &Targets| match t {
            Targets::All => Ok(()),
            Targets::Some(_) => Err(format!("'{name}' acts on some particles only")),
        };
        let twice = || format!("'{name}': a second force of its kind");
        match &named.force {
            Force::Springs(s) => {
                bitwise &= last_rank.is_none();
                for (&[a, b], &r) in s.pairs.iter().zip(&s.rest) {
                    laws.spring_a.push(a);
                    laws.spring_b.push(b);
                    laws.rest.push(r);
                    laws.ks.push(s.ks);
                    laws.kd.push(s.kd);
                }
            }
            Force::Penalty(pen) => {
                all(&pen.targets)?;
                // The projector as `Penalty::projector` computes it.
                let (q, point): (Mat3, Vec3) = match pen.shape {
                    PenaltyShape::Line { point, direction } => {
                        (Mat3::identity() - direction * direction.transpose(), point)
                    }
                    PenaltyShape::Plane { point, normal } => (normal * normal.transpose(), point),
                };
                let law = PenaltyLaw {
                    k: pen.k,
                    kd: pen.kd,
                    q: std::array::from_fn(|r| std::array::from_fn(|c| q[(r, c)])),
                    point: arr(&point),
                };
                if laws.penalty.replace(law).is_some() {
                    return Err(twice());
                }
            }
            Force::Constant(c) => {
                let sums = laws.constant.get_or_insert_with(|| vec![0.0; 3 * n]);
                for &i in &c.particles {
                    let j = 3 * i as usize;
                    // A second constant force on one particle: the floor adds their sum.
                    bitwise &= sums[j..j + 3] == [0.0; 3];
                    for (s, f) in sums[j..j + 3].iter_mut().zip(arr(&c.force)) {
                        *s += f;
                    }
                }
            }
            Force::Drag(d) => {
                all(&d.targets)?;
                if laws.drag.replace(d.kd).is_some() {
                    return Err(twice());
                }
            }
            Force::Gravity(g) => {
                if laws.gravity.replace(arr(&g.g)).is_some() {
                    return Err(twice());
                }
            }
            Force::Wind(w) => {
                all(&w.targets)?;
                let law = WindLaw {
                    k: w.k,
                    velocity: arr(&w.velocity),
                    gust: arr(&w.gust),
                    frequency: w.frequency,
                };
                if laws.wind.replace(law).is_some() {
                    return Err(twice());
                }
            }
            other => {
                return Err(format!(
                    "'{name}': {} forces are not in the floor",
                    other.kind_name()
                ))
            }
        }
        if let Some(r) = rank(&named.force) {
            // Constant forces may follow one another (their sums are per particle).
            bitwise &= last_rank.is_none_or(|last| last < r || (last == r && r == 2));
            last_rank = Some(r);
        }
    }
    Ok((laws, bitwise))
}

/// The floor's state and scratch: a system as flat arrays, stepped by [`Floor::rk4`] or
/// [`Floor::symplectic_euler`].
#[derive(Clone, Debug)]
pub struct Floor {
    laws: Laws,
    planes: Vec<PlaneLaw>,
    pub t: f64,
    /// Positions, 3 per particle.
    pub x: Vec<f64>,
    /// Velocities, 3 per particle.
    pub v: Vec<f64>,
    pinned: Vec<bool>,
    bitwise: bool,
    initial: (f64, Vec<f64>, Vec<f64>),
    f: Vec<f64>,
    a: Vec<f64>,
    xs: Vec<f64>,
    vs: Vec<f64>,
    sum_x: Vec<f64>,
    sum_v: Vec<f64>,
    /// Velocities at the step's start, for the contacts (empty without planes).
    v_before: Vec<f64>,
}

impl Floor {
    /// The floor of `system` at its current state, or why it has none.
    pub fn new(system: &ParticleSystem) -> Result<Floor, String> {
        if !system.user.is_empty() {
            return Err("user forces are not in the floor".into());
        }
        let (laws, bitwise) = laws(system)?;
        let p = &system.particles;
        let n = p.len();
        let planes: Vec<PlaneLaw> = system
            .planes
            .iter()
            .map(|named| {
                let pl = &named.plane;
                PlaneLaw {
                    point: arr(&pl.point),
                    normal: arr(&pl.normal),
                    restitution: pl.restitution,
                    friction: pl.friction,
                    rest_speed: pl.rest_speed,
                }
            })
            .collect();
        let flat = |s: &[Vec3]| s.iter().flat_map(|q| [q.x, q.y, q.z]).collect();
        let x: Vec<f64> = flat(&p.x);
        let v: Vec<f64> = flat(&p.v);
        let z = vec![0.0; 3 * n];
        Ok(Floor {
            laws,
            v_before: if planes.is_empty() {
                Vec::new()
            } else {
                z.clone()
            },
            planes,
            t: system.t,
            initial: (system.t, x.clone(), v.clone()),
            x,
            v,
            pinned: p.pinned.clone(),
            bitwise,
            f: z.clone(),
            a: z.clone(),
            xs: z.clone(),
            vs: z.clone(),
            sum_x: z.clone(),
            sum_v: z,
        })
    }

    /// Whether the floor's sums are in particled's order, so that its steps are particled's
    /// bit for bit (see the module comment).
    pub fn bitwise(&self) -> bool {
        self.bitwise
    }

    pub fn len(&self) -> usize {
        self.pinned.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pinned.is_empty()
    }

    /// Which particles are pinned (inverse mass zero: they never move).
    pub fn pinned(&self) -> &[bool] {
        &self.pinned
    }

    /// Back to the state the floor was built from.
    pub fn reset(&mut self) {
        let (t, x, v) = &self.initial;
        self.t = *t;
        self.x.copy_from_slice(x);
        self.v.copy_from_slice(v);
    }

    /// The accelerations at the current state into `a` (3 per particle).
    pub fn derive_current(&mut self, a: &mut [f64]) {
        self.laws.derive(self.t, &self.x, &self.v, &mut self.f, a);
    }

    /// One symplectic Euler step (v1 = v0 + h a(x0, v0), then x1 = x0 + h v1), then the
    /// plane contacts.
    pub fn symplectic_euler(&mut self, h: f64) {
        self.before_step();
        self.laws
            .derive(self.t, &self.x, &self.v, &mut self.f, &mut self.a);
        add_scaled(&mut self.v, h, &self.a);
        add_scaled(&mut self.x, h, &self.v);
        self.t += h;
        self.collide();
    }

    /// One classical RK4 step, in the order of particled's `Rk4::step`, then the plane
    /// contacts.
    pub fn rk4(&mut self, h: f64) {
        self.before_step();
        let t = self.t;
        let laws = &self.laws;
        laws.derive(t, &self.x, &self.v, &mut self.f, &mut self.a);
        self.sum_x.copy_from_slice(&self.v);
        self.sum_v.copy_from_slice(&self.a);
        offset(&mut self.xs, &self.x, 0.5 * h, &self.v);
        offset(&mut self.vs, &self.v, 0.5 * h, &self.a);
        for (stage_t, weight, next) in [
            (t + 0.5 * h, 2.0, Some(0.5)),
            (t + 0.5 * h, 2.0, Some(1.0)),
            (t + h, 1.0, None),
        ] {
            laws.derive(stage_t, &self.xs, &self.vs, &mut self.f, &mut self.a);
            add_scaled(&mut self.sum_x, weight, &self.vs);
            add_scaled(&mut self.sum_v, weight, &self.a);
            if let Some(c) = next {
                offset(&mut self.xs, &self.x, c * h, &self.vs);
                offset(&mut self.vs, &self.v, c * h, &self.a);
            }
        }
        add_scaled(&mut self.x, h / 6.0, &self.sum_x);
        add_scaled(&mut self.v, h / 6.0, &self.sum_v);
        self.t += h;
        self.collide();
    }

    #[inline]
    fn before_step(&mut self) {
        if !self.planes.is_empty() {
            self.v_before.copy_from_slice(&self.v);
        }
    }

    /// The plane contacts after a step, as `ParticleSystem::collide`: plane by plane, free
    /// particles only.
    #[inline]
    fn collide(&mut self) {
        for plane in &self.planes {
            for (i, _) in self.pinned.iter().enumerate().filter(|(_, &p)| !p) {
                let j = 3 * i;
                let x: &mut [f64; 3] = (&mut self.x[j..j + 3]).try_into().expect("3");
                let v: &mut [f64; 3] = (&mut self.v[j..j + 3]).try_into().expect("3");
                let v0: &[f64; 3] = self.v_before[j..j + 3].try_into().expect("3");
                plane.resolve(x, v, v0);
            }
        }
    }
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl PlaneLaw {
    /// `Plane::resolve` over arrays, in its arithmetic order.
    #[inline]
    fn resolve(&self, x: &mut [f64; 3], v: &mut [f64; 3], v_before: &[f64; 3]) {
        let n = &self.normal;
        let rel: [f64; 3] = std::array::from_fn(|c| x[c] - self.point[c]);
        let d = dot(&rel, n);
        let vn = dot(v, n);
        if d >= CONTACT_EPS {
            return;
        }
        if vn >= 0.0 {
            if d < 0.0 {
                for c in 0..3 {
                    x[c] -= d * n[c];
                }
            }
            return;
        }
        let dv: [f64; 3] = std::array::from_fn(|c| v[c] - v_before[c]);
        let gained = (-dot(&dv, n)).max(0.0);
        let resting = -vn <= 2.0 * gained + self.rest_speed;
        let approach = (-vn).min(-dot(v_before, n));
        let mut v_tangent: [f64; 3] = std::array::from_fn(|c| v[c] - vn * n[c]);
        let dvn = if resting {
            if d < 0.0 {
                for c in 0..3 {
                    x[c] -= d * n[c];
                }
            }
            -vn
        } else {
            if d < 0.0 {
                let s = (1.0 + self.restitution) * d;
                for c in 0..3 {
                    x[c] -= s * n[c];
                }
            }
            -vn + self.restitution * approach
        };
        if self.friction > 0.0 {
            let vt = dot(&v_tangent, &v_tangent).sqrt();
            if vt > 0.0 {
                let lose = (self.friction * dvn).min(vt);
                let scale = 1.0 - lose / vt;
                for c in v_tangent.iter_mut() {
                    *c *= scale;
                }
            }
        }
        *v = if resting {
            v_tangent
        } else {
            let s = self.restitution * approach;
            std::array::from_fn(|c| v_tangent[c] + s * n[c])
        };
    }
}

/// out = x + h d.
#[inline]
fn offset(out: &mut [f64], x: &[f64], h: f64, d: &[f64]) {
    for ((o, xi), di) in out.iter_mut().zip(x).zip(d) {
        *o = xi + h * di;
    }
}

/// y += h d.
#[inline]
fn add_scaled(y: &mut [f64], h: f64, d: &[f64]) {
    for (yi, di) in y.iter_mut().zip(d) {
        *yi += h * di;
    }
}
