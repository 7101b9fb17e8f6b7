//! Fixed-step explicit integrators: Euler, symplectic Euler, midpoint and classical RK4.

use super::{add_scaled, offset, StepReport};
use crate::sim::system::ParticleSystem;
use crate::sim::Vec3;

/// `offset` (out = x + h d) over the arrays as 3n f64 in a row: the same sums as per Vec3,
/// in fewer instructions (the compiler pairs components across particles). RK4 and
/// symplectic Euler, the methods `bench::baseline` holds to a hand-written step, use these.
#[inline]
fn offset_flat(out: &mut [Vec3], x: &[Vec3], h: f64, d: &[Vec3]) {
    let out: &mut [f64] = bytemuck::cast_slice_mut(out);
    let (x, d): (&[f64], &[f64]) = (bytemuck::cast_slice(x), bytemuck::cast_slice(d));
    for ((o, xi), di) in out.iter_mut().zip(x).zip(d) {
        *o = xi + h * di;
    }
}

/// `add_scaled` (y += h d) over the arrays as 3n f64 in a row (as [`offset_flat`]).
#[inline]
fn add_scaled_flat(y: &mut [Vec3], h: f64, d: &[Vec3]) {
    let y: &mut [f64] = bytemuck::cast_slice_mut(y);
    let d: &[f64] = bytemuck::cast_slice(d);
    for (yi, di) in y.iter_mut().zip(d) {
        *yi += h * di;
    }
}

fn report(evals: u32) -> StepReport {
    StepReport {
        deriv_evals: evals,
        substeps: 1,
        ..StepReport::default()
    }
}

/// Explicit Euler: x1 = x0 + h v0, v1 = v0 + h a(x0, v0).
#[derive(Clone, Debug)]
pub struct Euler {
    a: Vec<Vec3>,
}

impl Euler {
    pub fn new(n: usize) -> Self {
        Euler {
            a: vec![Vec3::zeros(); n],
        }
    }

    pub fn step(&mut self, sys: &mut ParticleSystem, h: f64) -> StepReport {
        sys.derive_current(&mut self.a);
        let p = &mut sys.particles;
        add_scaled(&mut p.x, h, &p.v);
        add_scaled(&mut p.v, h, &self.a);
        report(1)
    }
}

/// Symplectic (semi-implicit) Euler: v1 = v0 + h a(x0, v0), then x1 = x0 + h v1.
/// Velocity is updated explicitly and position implicitly: the course notes' closing question.
#[derive(Clone, Debug)]
pub struct SymplecticEuler {
    a: Vec<Vec3>,
}

impl SymplecticEuler {
    pub fn new(n: usize) -> Self {
        SymplecticEuler {
            a: vec![Vec3::zeros(); n],
        }
    }

    pub fn step(&mut self, sys: &mut ParticleSystem, h: f64) -> StepReport {
        sys.derive_current(&mut self.a);
        let p = &mut sys.particles;
        add_scaled_flat(&mut p.v, h, &self.a);
        add_scaled_flat(&mut p.x, h, &p.v);
        report(1)
    }
}

/// The explicit midpoint method (second order): a half Euler step, then the full step with
/// the midpoint's derivative.
#[derive(Clone, Debug)]
pub struct Midpoint {
    a: Vec<Vec3>,
    xm: Vec<Vec3>,
    vm: Vec<Vec3>,
}

impl Midpoint {
    pub fn new(n: usize) -> Self {
        Midpoint {
            a: vec![Vec3::zeros(); n],
            xm: vec![Vec3::zeros(); n],
            vm: vec![Vec3::zeros(); n],
        }
    }

    pub fn step(&mut self, sys: &mut ParticleSystem, h: f64) -> StepReport {
        sys.derive_current(&mut self.a);
        let t = sys.t;
        let p = &sys.particles;
        offset(&mut self.xm, &p.x, 0.5 * h, &p.v);
        offset(&mut self.vm, &p.v, 0.5 * h, &self.a);
        sys.derive(t + 0.5 * h, &self.xm, &self.vm, &mut self.a);
        let p = &mut sys.particles;
        add_scaled(&mut p.x, h, &self.vm);
        add_scaled(&mut p.v, h, &self.a);
        report(2)
    }
}

/// Classical fourth-order Runge-Kutta.
#[derive(Clone, Debug)]
pub struct Rk4 {
    a: Vec<Vec3>,
    xs: Vec<Vec3>,
    vs: Vec<Vec3>,
    sum_x: Vec<Vec3>,
    sum_v: Vec<Vec3>,
}

impl Rk4 {
    pub fn new(n: usize) -> Self {
        let z = vec![Vec3::zeros(); n];
        Rk4 {
            a: z.clone(),
            xs: z.clone(),
            vs: z.clone(),
            sum_x: z.clone(),
            sum_v: z,
        }
    }

    pub fn step(&mut self, sys: &mut ParticleSystem, h: f64) -> StepReport {
        let t = sys.t;
        sys.derive_current(&mut self.a);
        // k1 = (v0, a1)
        let p = &sys.particles;
        self.sum_x.copy_from_slice(&p.v);
        self.sum_v.copy_from_slice(&self.a);
        offset_flat(&mut self.xs, &p.x, 0.5 * h, &p.v);
        offset_flat(&mut self.vs, &p.v, 0.5 * h, &self.a);
        // k2 and k3 at the midpoint, k4 at the end; each stage's derivative sets the next
        // stage's state at offset `next` h from the start.
        for (stage_t, weight, next) in [
            (t + 0.5 * h, 2.0, Some(0.5)),
            (t + 0.5 * h, 2.0, Some(1.0)),
            (t + h, 1.0, None),
        ] {
            sys.derive(stage_t, &self.xs, &self.vs, &mut self.a);
            add_scaled_flat(&mut self.sum_x, weight, &self.vs);
            add_scaled_flat(&mut self.sum_v, weight, &self.a);
            if let Some(c) = next {
                let p = &sys.particles;
                offset_flat(&mut self.xs, &p.x, c * h, &self.vs);
                offset_flat(&mut self.vs, &p.v, c * h, &self.a);
            }
        }
        let p = &mut sys.particles;
        add_scaled_flat(&mut p.x, h / 6.0, &self.sum_x);
        add_scaled_flat(&mut p.v, h / 6.0, &self.sum_v);
        report(4)
    }
}
