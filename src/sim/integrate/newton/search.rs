//! The Newton solver's evaluations: an iterate's residual, forces and potential, the
//! backtracking line search on the incremental potential, and the norms and rounding floor
//! its acceptance test uses.

use super::{Newton, Point, ARMIJO, MAX_BACKTRACKS};
use crate::sim::system::ParticleSystem;
use crate::sim::{StepReport, Vec3};

impl Newton {
    /// Backtracking line search on the incremental potential along `delta` from the current
    /// iterate: the largest of 1, then quadratic-interpolation steps (within [0.1, 0.5] of
    /// the last), that meets Armijo's condition E(a) - E(0) <= c a R . delta. Returns the
    /// accepted point, with `dv`, `x1`, `v1`, `rhs` and the forces describing it; `None`
    /// when `delta` is not a descent direction or no trial was accepted, with the buffers
    /// back at the current iterate.
    pub(super) fn line_search(
        &mut self,
        sys: &mut ParticleSystem,
        h: f64,
        t1: f64,
        current: &Point,
        report: &mut StepReport,
    ) -> Option<Point> {
        let g = if self.bdf2 { 2.0 * h / 3.0 } else { h };
        let p = &sys.particles;
        // E along the line: a dMv + a^2/2 dMd - a m.d + U(a) - U(0) + trapezoid of the rest.
        let (mut slope, mut dmd, mut dmv, mut memd, mut nc0) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for i in 0..p.len() {
            if p.pinned[i] {
                continue;
            }
            let d = self.delta[i];
            let m = p.mass[i];
            slope -= self.rhs[i].dot(&d);
            dmd += m * d.norm_squared();
            dmv += m * d.dot(&self.dv[i]);
            nc0 -= g * self.fnc[i].dot(&d);
            if self.bdf2 {
                memd += self.memory[i].dot(&d);
            }
        }
        // Not a descent direction (or NaN): nothing to search along.
        if slope.is_nan() || slope >= 0.0 {
            return None;
        }
        self.base.copy_from_slice(&self.dv);
        let mut alpha = 1.0;
        for _ in 0..=MAX_BACKTRACKS {
            for ((dv, b), d) in self.dv.iter_mut().zip(&self.base).zip(&self.delta) {
                *dv = b + alpha * d;
            }
            let trial = self.evaluate(sys, h, t1);
            report.deriv_evals += 1;
            if trial.is_finite() {
                let p = &sys.particles;
                let nc1: f64 = (0..p.len())
                    .filter(|&i| !p.pinned[i])
                    .map(|i| -g * self.fnc[i].dot(&self.delta[i]))
                    .sum();
                let kinetic = alpha * dmv + 0.5 * alpha * alpha * dmd - alpha * memd;
                let rest = 0.5 * alpha * (nc0 + nc1);
                let change = kinetic + (trial.potential - current.potential) + rest;
                // What rounding can make of E's parts, so that a point no worse than the
                // current one within rounding is not rejected near convergence.
                let noise = 64.0
                    * f64::EPSILON
                    * (trial.potential.abs()
                        + current.potential.abs()
                        + (alpha * dmv).abs()
                        + 0.5 * alpha * alpha * dmd
                        + (alpha * memd).abs()
                        + 0.5 * alpha * (nc0.abs() + nc1.abs()));
                if change <= ARMIJO * alpha * slope + noise {
                    return Some(trial);
                }
                // The minimizer of the parabola through E(0), E'(0) and E(alpha).
                let curvature = change - slope * alpha;
                let next = if curvature > 0.0 {
                    -slope * alpha * alpha / (2.0 * curvature)
                } else {
                    0.5 * alpha
                };
                alpha = next.clamp(0.1 * alpha, 0.5 * alpha);
            } else {
                alpha *= 0.1;
            }
            report.line_search_backtracks += 1;
        }
        self.dv.copy_from_slice(&self.base);
        self.evaluate(sys, h, t1);
        report.deriv_evals += 1;
        None
    }

    /// Evaluates the iterate: v1 = v0 + dv and x1 = x0 + h v1 (backward Euler) or
    /// x1 = x0 + o + g dv (BDF2), one derivEval and one conservative-force pass there, then
    /// rhs = -R = g f - M dv (+ M (v0 - v_1) / 3 for BDF2) on the free rows (zero on the
    /// pinned ones) and the non-conservative forces f - f_c.
    pub(super) fn evaluate(&mut self, sys: &mut ParticleSystem, h: f64, t1: f64) -> Point {
        let g = if self.bdf2 { 2.0 * h / 3.0 } else { h };
        let p = &sys.particles;
        for i in 0..p.len() {
            if p.pinned[i] {
                self.v1[i] = p.v[i];
                self.x1[i] = p.x[i];
            } else if self.bdf2 {
                self.v1[i] = p.v[i] + self.dv[i];
                self.x1[i] = p.x[i] + (self.offset[i] + g * self.dv[i]);
            } else {
                self.v1[i] = p.v[i] + self.dv[i];
                self.x1[i] = p.x[i] + h * self.v1[i];
            }
        }
        sys.derive(t1, &self.x1, &self.v1, &mut self.accel);
        let potential = sys.conservative(t1, &self.x1, &self.v1, &mut self.fc);
        let p = &sys.particles;
        let (mut r2, mut hf2) = (0.0, 0.0);
        for i in 0..p.len() {
            if p.pinned[i] {
                self.rhs[i] = Vec3::zeros();
                self.fnc[i] = Vec3::zeros();
                continue;
            }
            let hf = g * p.f[i];
            self.rhs[i] = hf - p.mass[i] * self.dv[i];
            if self.bdf2 {
                self.rhs[i] += self.memory[i];
            }
            self.fnc[i] = p.f[i] - self.fc[i];
            r2 += self.rhs[i].norm_squared();
            hf2 += hf.norm_squared();
        }
        // The contacts' normal rows hold their reaction, not a residual.
        r2 += self.filter_correction(&self.rhs);
        Point {
            r: r2.max(0.0).sqrt(),
            hf: hf2.sqrt(),
            potential,
        }
    }

    /// |S v|^2 - |v|^2 over the particles in contact.
    pub(super) fn filter_correction(&self, v: &[Vec3]) -> f64 {
        self.filter
            .contacts()
            .map(|(i, s)| (s * v[i]).norm_squared() - v[i].norm_squared())
            .sum()
    }

    /// Euclidean norm of S v over the free particles.
    pub(super) fn filtered_norm(&self, v: &[Vec3], pinned: &[bool]) -> f64 {
        let all: f64 = v
            .iter()
            .zip(pinned)
            .filter(|(_, &p)| !p)
            .map(|(vi, _)| vi.norm_squared())
            .sum();
        (all + self.filter_correction(v)).max(0.0).sqrt()
    }

    /// The residual that rounding x1 to the nearest double can produce by itself:
    /// 16 eps g max|A_ii - m_i I| / g^2 max|x_i| sqrt(n_free), with A the step's matrix at
    /// its start (|A_ii - m_i I| / g^2 bounds the stiffness |Jx_ii|, with the damping's
    /// |Jv_ii| / g added).
    pub(super) fn rounding_residual(&self, sys: &ParticleSystem, g: f64) -> f64 {
        let p = &sys.particles;
        let (mut stiffness, mut extent, mut free) = (0.0f64, 0.0f64, 0usize);
        for (i, (a, x)) in self.a.diag.iter().zip(&p.x).enumerate() {
            if !p.pinned[i] {
                let own = a - crate::sim::Mat3::identity() * p.mass[i];
                stiffness = stiffness.max(own.amax());
                extent = extent.max(x.amax());
                free += 1;
            }
        }
        16.0 * f64::EPSILON * (stiffness / g) * extent * (free as f64).sqrt()
    }
}
