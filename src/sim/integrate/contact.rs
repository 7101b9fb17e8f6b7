//! Resting contact inside the implicit solve: which particles lie on a plane, the filter that
//! keeps their velocity change tangent to it, and the Coulomb friction of their reaction.

use super::cg::Filter;
use crate::sim::collide::CONTACT_EPS;
use crate::sim::system::ParticleSystem;
use crate::sim::{Mat3, Vec3};

/// The particles an implicit step holds on a plane (Baraff & Witkin's constraint of a
/// particle in resting contact): at the step's start on the plane (within `CONTACT_EPS`),
/// moving along it (normal speed within the plane's `rest_speed`), and pushed into it by
/// the forces. Their velocity change is dv = z + S y, with z the change that stops their
/// normal motion and S = I - n n^T (the product over two planes: a particle in a corner
/// moves along the edge; in three, not at all), so they end the step on the plane and the
/// collision pass has nothing to do for them (for those planes). A particle whose forces at
/// the step's start pull it off the plane is not held, and leaves; one the solve finds
/// pulled off within the step (a negative reaction) gets no friction and is released at the
/// next step's start, when its forces say so.
#[derive(Clone, Debug, Default)]
pub(super) struct Contacts {
    /// Per particle and plane (index particle * planes + plane): held by that plane this
    /// step (empty without planes).
    held: Vec<bool>,
    planes: usize,
    /// (particle, plane) for each holding plane, for friction.
    pairs: Vec<(u32, u32)>,
    count: usize,
}

impl Contacts {
    pub(super) fn new(system: &ParticleSystem) -> Self {
        if system.planes.is_empty() {
            return Contacts::default();
        }
        let n = system.len();
        let planes = system.planes.len();
        Contacts {
            held: vec![false; n * planes],
            planes,
            pairs: Vec::with_capacity(n * planes),
            count: 0,
        }
    }

    /// How many particles are held.
    pub(super) fn len(&self) -> usize {
        self.count
    }

    pub(super) fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The mask of (particle, plane) contacts held, index particle * planes + plane, when
    /// any are: the collision pass leaves exactly those pairs alone (a particle held by the
    /// floor still collides with a wall).
    pub(super) fn held(&self) -> Option<&[bool]> {
        (self.count > 0).then_some(&self.held[..])
    }

    /// Finds the held particles at the step's start (forces f0 in the accumulators) and
    /// writes their projectors into `filter` after the pinned particles.
    pub(super) fn find(&mut self, sys: &ParticleSystem, filter: &mut Filter) {
        filter.clear_contacts();
        for &(i, k) in &self.pairs {
            self.held[i as usize * self.planes + k as usize] = false;
        }
        self.pairs.clear();
        self.count = 0;
        if sys.planes.is_empty() {
            return;
        }
        let p = &sys.particles;
        for i in 0..p.len() {
            if p.pinned[i] {
                continue;
            }
            let mut s = Mat3::identity();
            let mut held = false;
            for (k, named) in sys.planes.iter().enumerate() {
                let plane = &named.plane;
                let n = plane.normal;
                let d = (p.x[i] - plane.point).dot(&n);
                let vn = p.v[i].dot(&n);
                if d.abs() > CONTACT_EPS || vn.abs() > plane.rest_speed || p.f[i].dot(&n) >= 0.0 {
                    continue;
                }
                // Project this normal out of what the planes before it left free.
                let u = s * n;
                let len = u.norm();
                if len < 1e-6 {
                    continue;
                }
                let u = u / len;
                s -= u * u.transpose();
                held = true;
                self.pairs.push((i as u32, k as u32));
                self.held[i * self.planes + k] = true;
            }
            if held {
                filter.push(i, s);
                self.count += 1;
            }
        }
    }

    /// dv = z on the held particles: the velocity change -(I - S) v0 that removes the
    /// normal velocity.
    pub(super) fn stop_normal_motion(&self, filter: &Filter, v: &[Vec3], dv: &mut [Vec3]) {
        for (i, s) in filter.contacts() {
            dv[i] = s * v[i] - v[i];
        }
    }

    /// Whether any holding plane has friction.
    pub(super) fn has_friction(&self, sys: &ParticleSystem) -> bool {
        self.pairs
            .iter()
            .any(|&(_, k)| sys.planes[k as usize].plane.friction > 0.0)
    }

    /// Coulomb friction on the held particles, from their reaction: with -R in `rhs`, the
    /// plane's normal impulse on particle i is j = -rhs_i . n (scaled as the step scales
    /// its forces, by h or BDF2's 2h/3, which is how the tangential velocity feels it), and
    /// friction removes up to mu j / m of its tangential velocity, never reversing it. The
    /// change goes into dv, so the step's positions follow it.
    pub(super) fn apply_friction(&self, sys: &ParticleSystem, rhs: &[Vec3], dv: &mut [Vec3]) {
        let p = &sys.particles;
        for &(i, k) in &self.pairs {
            let plane = &sys.planes[k as usize].plane;
            if plane.friction <= 0.0 {
                continue;
            }
            let i = i as usize;
            let n = plane.normal;
            let j = -rhs[i].dot(&n);
            if j <= 0.0 {
                continue;
            }
            let v1 = p.v[i] + dv[i];
            let vt = v1 - v1.dot(&n) * n;
            let speed = vt.norm();
            if speed == 0.0 {
                continue;
            }
            let lose = (plane.friction * j * p.inv_mass[i]).min(speed);
            dv[i] -= (lose / speed) * vt;
        }
    }
}
