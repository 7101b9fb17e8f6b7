//! Extended position-based dynamics (XPBD; Macklin, Mueller, Chentanez 2016) with
//! substeps: the applied forces predict, the constraints are projected, and the velocity
//! is the positions' change.

use super::StepReport;
use crate::sim::system::ParticleSystem;
use crate::sim::{Settings, Vec3};

/// XPBD with `settings.substeps` substeps of h_s = h / substeps. Each substep:
///
/// 1. v += h_s W f(x, v) with the applied forces alone (no constraint force);
///    x_prev = x; x += h_s v (symplectic Euler's prediction);
/// 2. one Gauss-Seidel pass over the constraints from lambda = 0 (see
///    `Constraints::project`): d_lambda = (-C - alpha_tilde lambda) /
///    (grad C W grad C^T + alpha_tilde), alpha_tilde = alpha / h_s^2;
/// 3. v = (x - x_prev) / h_s.
///
/// A compliance alpha = 1/k makes a constraint a spring of stiffness k on the same C; as
/// the substeps grow the motion tends to the penalty force's, and alpha -> 0 to the hard
/// constraint. Pinned particles (inverse mass 0) are never moved. Without constraints it
/// is symplectic Euler at h_s.
#[derive(Clone, Debug)]
pub struct Xpbd {
    a: Vec<Vec3>,
    x_prev: Vec<Vec3>,
}

impl Xpbd {
    pub fn new(n: usize) -> Self {
        Xpbd {
            a: vec![Vec3::zeros(); n],
            x_prev: vec![Vec3::zeros(); n],
        }
    }

    pub fn step(&mut self, sys: &mut ParticleSystem, h: f64, settings: &Settings) -> StepReport {
        let substeps = settings.substeps.max(1);
        let hs = h / substeps as f64;
        let t0 = sys.t;
        for k in 0..substeps {
            // derive_applied reads the time from the system.
            sys.t = t0 + k as f64 * hs;
            sys.derive_applied(&mut self.a);
            let p = &mut sys.particles;
            self.x_prev.copy_from_slice(&p.x);
            for ((x, v), a) in p.x.iter_mut().zip(p.v.iter_mut()).zip(&self.a) {
                *v += hs * a;
                *x += hs * *v;
            }
            if !sys.constraints.is_empty() {
                let t = t0 + (k + 1) as f64 * hs;
                sys.constraints.project(t, &mut p.x, &p.v, &p.inv_mass, hs);
                for ((v, x), x0) in p.v.iter_mut().zip(&p.x).zip(&self.x_prev) {
                    *v = (x - x0) / hs;
                }
            }
        }
        sys.t = t0;
        StepReport {
            deriv_evals: substeps,
            substeps,
            ..StepReport::default()
        }
    }
}
