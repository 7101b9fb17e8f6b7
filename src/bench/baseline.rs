//! The baseline: a hand-written step over flat `f64` arrays, the cost particled's own step is
//! measured against ("no per-step tax").
//!
//! [`Baseline::new`] takes the same [`ParticleSystem`] a bench scene builds (as `peer` does for
//! ode_solvers) and copies it into plain arrays: positions and velocities as `Vec<[f64; 3]>` (3n
//! f64 in a row, which the vector updates run over flattened), masses and inverse masses as
//! `Vec<f64>`, springs as pair and rest-length arrays per stiffness. Its derivative is one loop
//! over the springs and one fused loop over the particles (drag, penalty, constant forces, gravity
//! and wind, then f/m), compiled for the suite's combinations of forces, with no trait objects, no
//! force-object dispatch and no nalgebra; on top of it fixed-step RK4 and symplectic Euler, written
//! as particled's (`sim::integrate::explicit`) are, and after each step the plane contacts, as
//! `Simulation::step` resolves them.
//!
//! The force laws are those of `sim::force` (springs, penalty, constant, drag, gravity,
//! wind) and the contact law that of `sim::collide`, evaluated in the same arithmetic order,
//! so the baseline reproduces particled's `rk4` and `symplectic_euler` bit for bit whenever the
//! system's spring objects come before its per-particle forces, those are in the fused
//! loop's order, and no particle has two constant forces: [`Baseline::bitwise`] says whether
//! that holds (for a combination of per-particle forces no suite scene has, the general
//! loop adds exact zeros for the absent ones: the same numbers, up to the sign of a zero
//! and, once a state is non-finite, which non-finite value). Otherwise the sums are the
//! same up to rounding. Scenes with radial or
//! mouse-spring forces, a second per-particle force of one kind, penalty, drag or wind on a
//! subset of the particles, or user forces are refused ([`Baseline::new`] says which).

mod laws;

use crate::sim::collide::CONTACT_EPS;
use crate::sim::{ParticleSystem, Vec3};
use laws::{Laws, P};

/// A plane collider, as `sim::collide::Plane`.
#[derive(Clone, Debug)]
struct PlaneLaw {
    point: [f64; 3],
    normal: [f64; 3],
    restitution: f64,
    friction: f64,
    rest_speed: f64,
}

/// The baseline's state and scratch: a system as flat arrays, stepped by [`Baseline::rk4`] or
/// [`Baseline::symplectic_euler`].
#[derive(Clone, Debug)]
pub struct Baseline {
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

impl Baseline {
    /// The baseline of `system` at its current state, or why it has none.
    pub fn new(system: &ParticleSystem) -> Result<Baseline, String> {
        if !system.user.is_empty() {
            return Err("user forces are not in the baseline".into());
        }
        let (laws, bitwise) = laws::laws(system)?;
        let p = &system.particles;
        let n = p.len();
        let planes: Vec<PlaneLaw> = system
            .planes
            .iter()
            .map(|named| {
                let pl = &named.plane;
                PlaneLaw {
                    point: laws::arr(&pl.point),
                    normal: laws::arr(&pl.normal),
                    restitution: pl.restitution,
                    friction: pl.friction,
                    rest_speed: pl.rest_speed,
                }
            })
            .collect();
        let flat = |s: &[Vec3]| s.iter().map(laws::arr).collect();
        let x: Vec<P> = flat(&p.x);
        let v: Vec<P> = flat(&p.v);
        let z = vec![[0.0; 3]; n];
        Ok(Baseline {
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

    /// Whether the baseline's sums are in particled's order, so that its steps are particled's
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

    /// Back to the state the baseline was built from.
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
