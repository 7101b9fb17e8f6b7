//! The floor: a hand-written step over flat `f64` arrays, the cost particled's own step is
//! measured against ("no per-step tax").
//!
//! [`Floor::new`] takes the same [`ParticleSystem`] a bench scene builds (as `peer` does for
//! ode_solvers) and copies it into plain arrays: positions and velocities as `Vec<[f64; 3]>`
//! (3n f64 in a row, which the vector updates run over flattened), masses and inverse
//! masses as `Vec<f64>`, springs as pair and rest-length arrays per stiffness. Its derivative
//! is one loop over the springs and one fused loop over the particles (drag, penalty,
//! constant forces, gravity and wind, then f/m), compiled for the suite's combinations of
//! forces, with no trait objects, no force-object dispatch and no nalgebra; on top of it fixed-step RK4 and symplectic Euler, written as
//! particled's (`sim::integrate::explicit`) are, and after each step the plane contacts, as
//! `Simulation::step` resolves them.
//!
//! The force laws are those of `sim::force` (springs, penalty, constant, drag, gravity,
//! wind) and the contact law that of `sim::collide`, evaluated in the same arithmetic order,
//! so the floor reproduces particled's `rk4` and `symplectic_euler` bit for bit whenever the
//! system's spring objects come before its per-particle forces, those are in the fused
//! loop's order, and no particle has two constant forces: [`Floor::bitwise`] says whether
//! that holds (for a combination of per-particle forces no suite scene has, the general
//! loop adds exact zeros for the absent ones: the same numbers, up to the sign of a zero
//! and, once a state is non-finite, which non-finite value). Otherwise the sums are the
//! same up to rounding. Scenes with radial or
//! mouse-spring forces, a second per-particle force of one kind, penalty, drag or wind on a
//! subset of the particles, or user forces are refused ([`Floor::new`] says which).

use crate::sim::collide::CONTACT_EPS;
use crate::sim::force::{Force, PenaltyShape, Targets};
use crate::sim::{Mat3, ParticleSystem, Vec3};
use std::f64::consts::TAU;

/// One particle's three components: the arrays below are `Vec<P>`, flat f64 in memory.
type P = [f64; 3];

/// Below this length a spring has no direction (as `Springs`): one of positive rest length
/// exerts no force, one of rest length 0 only its elastic -ks d.
const DEGENERATE: f64 = 1e-12;

/// The penalty law: f = -Q (k (x - p) + kd v), Q row-major.
#[derive(Clone, Copy, Debug)]
struct PenaltyLaw {
    k: f64,
    kd: f64,
    q: [[f64; 3]; 3],
    point: [f64; 3],
}

/// The wind law: w(t) = velocity + gust sin(2 pi frequency t), f = k (w(t) - v).
#[derive(Clone, Copy, Debug)]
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

/// The springs of one springs object: a stiffness and damping, pairs and rest lengths.
#[derive(Clone, Debug)]
struct SpringGroup {
    ks: f64,
    kd: f64,
    pairs: Vec<[u32; 2]>,
    rest: Vec<f64>,
}

/// The force laws of a system, flattened. A per-particle law that is absent is `None`
/// (and zero in the fields the general loop reads).
#[derive(Clone, Debug)]
struct Laws {
    mass: Vec<f64>,
    inv_mass: Vec<f64>,
    springs: Vec<SpringGroup>,
    drag: Option<f64>,
    penalty: Option<PenaltyLaw>,
    /// The constant forces' sum on each particle (zero where none acts; empty without any).
    constant: Vec<[f64; 3]>,
    gravity: Option<[f64; 3]>,
    wind: Option<WindLaw>,
}

/// Zero laws for the absent ones, so that the general fused loop adds exact zeros.
const NO_PENALTY: PenaltyLaw = PenaltyLaw {
    k: 0.0,
    kd: 0.0,
    q: [[0.0; 3]; 3],
    point: [0.0; 3],
};

impl Laws {
    /// The accelerations at (t, x, v) into `a`, with `f` as the force accumulator.
    #[inline]
    fn derive(&self, t: f64, x: &[P], v: &[P], f: &mut [P], a: &mut [P]) {
        f.fill([0.0; 3]);
        for group in &self.springs {
            group.apply(x, v, f);
        }
        // The per-particle loop, compiled for the suite's combinations of forces (and a
        // general one that adds exact zeros for the absent ones).
        let key = (
            self.drag.is_some(),
            self.penalty.is_some(),
            !self.constant.is_empty(),
            self.gravity.is_some(),
            self.wind.is_some(),
        );
        match key {
            (false, false, false, false, false) => {
                self.fused::<false, false, false, false, false>(t, x, v, f, a)
            }
            (false, false, false, true, false) => {
                self.fused::<false, false, false, true, false>(t, x, v, f, a)
            }
            (false, false, false, true, true) => {
                self.fused::<false, false, false, true, true>(t, x, v, f, a)
            }
            (true, true, true, false, false) => {
                self.fused::<true, true, true, false, false>(t, x, v, f, a)
            }
            _ => self.fused::<true, true, true, true, true>(t, x, v, f, a),
        }
    }

    /// One pass over the particles: drag, penalty, constant, gravity and wind added to the
    /// springs' sums in that order, then a = f / m. The flags say which laws are present;
    /// with a flag set and its law absent the law is zero.
    #[inline(always)]
    fn fused<
        const DRAG: bool,
        const PENALTY: bool,
        const CONSTANT: bool,
        const GRAVITY: bool,
        const WIND: bool,
    >(
        &self,
        t: f64,
        x: &[P],
        v: &[P],
        f: &[P],
        a: &mut [P],
    ) {
        let n = self.mass.len();
        let (x, v, f, a) = (&x[..n], &v[..n], &f[..n], &mut a[..n]);
        let (mass, inv_mass) = (&self.mass[..n], &self.inv_mass[..n]);
        let kd = self.drag.unwrap_or(0.0);
        let pen = self.penalty.unwrap_or(NO_PENALTY);
        let zeros = [[0.0; 3]];
        let constant = if self.constant.is_empty() {
            &zeros[..]
        } else {
            &self.constant[..n]
        };
        let g = self.gravity.unwrap_or([0.0; 3]);
        let (wk, air) = match self.wind {
            Some(w) => {
                let s = (TAU * w.frequency * t).sin();
                (w.k, std::array::from_fn(|c| w.velocity[c] + w.gust[c] * s))
            }
            None => (0.0, [0.0; 3]),
        };
        for i in 0..n {
            let (vi, m) = (&v[i], mass[i]);
            let mut fi = f[i];
            if DRAG {
                for c in 0..3 {
                    fi[c] -= kd * vi[c];
                }
            }
            if PENALTY {
                let xi = &x[i];
                let e: [f64; 3] =
                    std::array::from_fn(|c| pen.k * (xi[c] - pen.point[c]) + pen.kd * vi[c]);
                for (fc, q) in fi.iter_mut().zip(&pen.q) {
                    *fc -= q[0] * e[0] + q[1] * e[1] + q[2] * e[2];
                }
            }
            if CONSTANT {
                let ci = &constant[i.min(constant.len() - 1)];
                for c in 0..3 {
                    fi[c] += ci[c];
                }
            }
            if GRAVITY {
                for c in 0..3 {
                    fi[c] += m * g[c];
                }
            }
            if WIND {
                for c in 0..3 {
                    fi[c] += wk * (air[c] - vi[c]);
                }
            }
            let w = inv_mass[i];
            a[i] = [fi[0] * w, fi[1] * w, fi[2] * w];
        }
    }
}

impl SpringGroup {
    /// Adds the springs' forces into `f`, as `Springs::apply`.
    #[inline]
    fn apply(&self, x: &[P], v: &[P], f: &mut [P]) {
        let (ks, kd) = (self.ks, self.kd);
        for (&[a, b], &r) in self.pairs.iter().zip(&self.rest) {
            let (a, b) = (a as usize, b as usize);
            let (xa, xb, va, vb) = (x[a], x[b], v[a], v[b]);
            let d = [xa[0] - xb[0], xa[1] - xb[1], xa[2] - xb[2]];
            let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if r == 0.0 {
                // Rest length 0: -ks d, and the damping along d where it has a direction.
                let mut fa = [-ks * d[0], -ks * d[1], -ks * d[2]];
                if kd != 0.0 && l >= DEGENERATE {
                    let n = [d[0] / l, d[1] / l, d[2] / l];
                    let closing =
                        (va[0] - vb[0]) * n[0] + (va[1] - vb[1]) * n[1] + (va[2] - vb[2]) * n[2];
                    let s = kd * closing;
                    for c in 0..3 {
                        fa[c] -= s * n[c];
                    }
                }
                for c in 0..3 {
                    f[a][c] += fa[c];
                    f[b][c] -= fa[c];
                }
                continue;
            }
            if l < DEGENERATE {
                continue;
            }
            let n = [d[0] / l, d[1] / l, d[2] / l];
            let closing = (va[0] - vb[0]) * n[0] + (va[1] - vb[1]) * n[1] + (va[2] - vb[2]) * n[2];
            let s = -(ks * (l - r) + kd * closing);
            let fa = [s * n[0], s * n[1], s * n[2]];
            let f_a = &mut f[a];
            for c in 0..3 {
                f_a[c] += fa[c];
            }
            let f_b = &mut f[b];
            for c in 0..3 {
                f_b[c] -= fa[c];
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
        springs: Vec::new(),
        drag: None,
        penalty: None,
        constant: Vec::new(),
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
                laws.springs.push(SpringGroup {
                    ks: s.ks,
                    kd: s.kd,
                    pairs: s.pairs.clone(),
                    rest: s.rest.clone(),
                });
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
                if laws.constant.is_empty() {
                    laws.constant = vec![[0.0; 3]; n];
                }
                for &i in &c.particles {
                    let sum = &mut laws.constant[i as usize];
                    // A second constant force on one particle: the floor adds their sum.
                    bitwise &= *sum == [0.0; 3];
                    for (s, f) in sum.iter_mut().zip(arr(&c.force)) {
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
    /// The clock, as `Simulation`'s: t = t0 + (steps since the anchor) h, anchored again
    /// when h changes. (steps since the anchor, t0, h).
    clock: (u64, f64, f64),
    /// Positions, one `[x, y, z]` per particle (`as_flattened` for one flat array).
    pub x: Vec<P>,
    /// Velocities, as `x`.
    pub v: Vec<P>,
    pinned: Vec<bool>,
    bitwise: bool,
    initial: (f64, Vec<P>, Vec<P>),
    f: Vec<P>,
    a: Vec<P>,
    xs: Vec<P>,
    vs: Vec<P>,
    sum_x: Vec<P>,
    sum_v: Vec<P>,
    /// Positions and velocities at the step's start, for the contacts (empty without
    /// planes).
    x_before: Vec<P>,
    v_before: Vec<P>,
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
        let flat = |s: &[Vec3]| s.iter().map(arr).collect();
        let x: Vec<P> = flat(&p.x);
        let v: Vec<P> = flat(&p.v);
        let z = vec![[0.0; 3]; n];
        Ok(Floor {
            laws,
            x_before: if planes.is_empty() {
                Vec::new()
            } else {
                z.clone()
            },
            v_before: if planes.is_empty() {
                Vec::new()
            } else {
                z.clone()
            },
            planes,
            t: system.t,
            clock: (0, system.t, f64::NAN),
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
        self.clock = (0, *t, f64::NAN);
        self.x.copy_from_slice(x);
        self.v.copy_from_slice(v);
    }

    /// The accelerations at the current state into `a` (3 per particle).
    pub fn derive_current(&mut self, a: &mut [P]) {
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
        self.t = self.tick(h);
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
        self.t = self.tick(h);
        self.collide();
    }

    /// The time at the end of a step of `h`, counted as `Simulation`'s clock counts it.
    #[inline]
    fn tick(&mut self, h: f64) -> f64 {
        let (steps, t0, h0) = &mut self.clock;
        if h.to_bits() != h0.to_bits() {
            (*steps, *t0, *h0) = (0, self.t, h);
        }
        *steps += 1;
        *t0 + *steps as f64 * h
    }

    #[inline]
    fn before_step(&mut self) {
        if !self.planes.is_empty() {
            self.x_before.copy_from_slice(&self.x);
            self.v_before.copy_from_slice(&self.v);
        }
    }

    /// The plane contacts after a step, as `ParticleSystem::collide`: plane by plane, free
    /// particles only.
    #[inline]
    fn collide(&mut self) {
        for plane in &self.planes {
            for (i, _) in self.pinned.iter().enumerate().filter(|(_, &p)| !p) {
                let before = (&self.x_before[i], &self.v_before[i]);
                plane.resolve(&mut self.x[i], &mut self.v[i], before);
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
    fn resolve(&self, x: &mut [f64; 3], v: &mut [f64; 3], (x_before, v_before): (&P, &P)) {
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
            let cancel = self.friction * dvn;
            if resting && vt <= cancel {
                v_tangent = [0.0; 3];
                let moved: [f64; 3] = std::array::from_fn(|c| x[c] - x_before[c]);
                let along = dot(&moved, n);
                for c in 0..3 {
                    x[c] -= moved[c] - along * n[c];
                }
            } else if vt > 0.0 {
                let lose = cancel.min(vt);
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

/// out = x + h d, over the flattened arrays.
#[inline]
fn offset(out: &mut [P], x: &[P], h: f64, d: &[P]) {
    let (out, x, d) = (out.as_flattened_mut(), x.as_flattened(), d.as_flattened());
    for ((o, xi), di) in out.iter_mut().zip(x).zip(d) {
        *o = xi + h * di;
    }
}

/// y += h d, over the flattened arrays.
#[inline]
fn add_scaled(y: &mut [P], h: f64, d: &[P]) {
    let (y, d) = (y.as_flattened_mut(), d.as_flattened());
    for (yi, di) in y.iter_mut().zip(d) {
        *yi += h * di;
    }
}
