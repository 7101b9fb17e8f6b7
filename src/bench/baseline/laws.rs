//! The baseline's force laws, copied out of a `ParticleSystem` into flat arrays: one loop
//! over the springs, one fused loop over the particles.

use crate::sim::force::{Force, PenaltyShape, Targets};
use crate::sim::{Mat3, ParticleSystem, Vec3};
use std::f64::consts::TAU;

/// One particle's three components: the arrays below are `Vec<P>`, flat f64 in memory.
pub(super) type P = [f64; 3];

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
pub(super) struct Laws {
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
    pub(super) fn derive(&self, t: f64, x: &[P], v: &[P], f: &mut [P], a: &mut [P]) {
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

pub(super) fn arr(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Copies the force objects of `system` into flat laws; false in the second place when
/// the baseline's order of summation is not the system's.
pub(super) fn laws(system: &ParticleSystem) -> Result<(Laws, bool), String> {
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
                    // A second constant force on one particle: the baseline adds their sum.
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
                    "'{name}': {} forces are not in the baseline",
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
