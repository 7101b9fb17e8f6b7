//! What the adaptive Dormand-Prince integrators (dopri5, dop853) share: the step-size
//! controller, Hairer's starting-step estimate, and the integrator's own trajectory, which
//! runs ahead of the system and which the fixed tick reads through dense output.
//!
//! The tick does not truncate the adaptive substeps: a step to t_end takes whole substeps
//! until the integrator's own time reaches or passes t_end, then writes the continuous
//! extension of its last substep at t_end into the system. The next step continues that
//! trajectory if the system is exactly where the last one left it (same time, same bits);
//! anything else (a command, a contact, a reset, a restore) restarts it from the system.

use super::{Settings, StepError, StepReport};
use crate::sim::system::ParticleSystem;
use crate::sim::Vec3;

/// Most ticks one substep may span. Dense output interpolates far inside a long substep at
/// a rounding cost that grows with its length; the cap also bounds how far the integrator
/// runs ahead of the system (work a command or a contact throws away).
pub(super) const MAX_SUBSTEP_TICKS: f64 = 100.0;

/// The substep a step starts with: the controller's carried one, or `estimate()` when there
/// is none; no longer than the step itself after a restart (so that steps restarted every
/// tick, a dragged particle, land on their ticks) and never past [`MAX_SUBSTEP_TICKS`].
pub(super) fn first_substep(
    carried: Option<f64>,
    resumed: bool,
    h_outer: f64,
    estimate: impl FnOnce() -> f64,
) -> f64 {
    let mut h = carried.unwrap_or_else(estimate);
    if !resumed {
        h = h.min(h_outer);
    }
    h.min(MAX_SUBSTEP_TICKS * h_outer)
}

/// Fails the step (dropping the trajectory) when it has taken `max_substeps` substeps or
/// the next one, `h` from `t`, is too short to advance time.
pub(super) fn check_substep(
    report: &StepReport,
    settings: &Settings,
    t: f64,
    h: f64,
    track: &mut Track,
) -> Result<(), StepError> {
    if report.substeps + report.rejected >= settings.max_substeps {
        track.drop_state();
        return Err(StepError::TooManySubsteps {
            limit: settings.max_substeps,
        });
    }
    if h <= 1e-14 * t.abs().max(1.0) {
        track.drop_state();
        return Err(StepError::StepSizeUnderflow { t, h });
    }
    Ok(())
}

/// Hairer's step-size controller: h_new = h / fac, fac = err^alpha / err_old^beta / safety
/// clamped to [1 / fac_max, 1 / fac_min]; after a rejection the step may not grow.
#[derive(Clone, Copy, Debug)]
pub(super) struct Controller {
    alpha: f64,
    beta: f64,
    safety: f64,
    fac_min: f64,
    fac_max: f64,
    err_old: f64,
}

impl Controller {
    pub const fn new(alpha: f64, beta: f64, safety: f64, fac_min: f64, fac_max: f64) -> Self {
        Controller {
            alpha,
            beta,
            safety,
            fac_min,
            fac_max,
            err_old: 1e-4,
        }
    }

    /// Forgets the error memory of the PI term.
    pub fn reset(&mut self) {
        self.err_old = 1e-4;
    }

    /// The next step after accepting a substep of `h` with error `err` (<= 1).
    pub fn accepted(&mut self, err: f64, h: f64, after_rejection: bool) -> f64 {
        let mut fac = err.powf(self.alpha);
        if self.beta != 0.0 {
            fac /= self.err_old.powf(self.beta);
        }
        fac = (fac / self.safety).clamp(1.0 / self.fac_max, 1.0 / self.fac_min);
        let mut h_new = h / fac;
        if after_rejection {
            h_new = h_new.min(h);
        }
        self.err_old = err.max(1e-4);
        h_new
    }

    /// The retry after rejecting a substep of `h` with error `err` (> 1).
    pub fn rejected(&self, err: f64, h: f64) -> f64 {
        h / (1.0 / self.fac_min).min(err.powf(self.alpha) / self.safety)
    }
}

/// Scratch for [`initial_step`]: the Euler point and the derivative there.
pub(super) struct Scratch<'a> {
    pub x: &'a mut [Vec3],
    pub v: &'a mut [Vec3],
    pub a: &'a mut [Vec3],
}

/// Hairer's starting step (HINIT of dopri5.f and dop853.f, with RMS norms): h0 from the
/// sizes of y0 and f0, one explicit Euler step to estimate the second derivative, then
/// h = min(100 h0, (0.01 / max(|f0|, |f'|))^(1 / order), h_max). One derivative evaluation.
pub(super) fn initial_step(
    sys: &mut ParticleSystem,
    t: f64,
    (x0, v0, a0): (&[Vec3], &[Vec3], &[Vec3]),
    scratch: Scratch<'_>,
    h_max: f64,
    order: f64,
    settings: &Settings,
) -> f64 {
    let norm = |x: &dyn Fn(usize) -> Vec3, v: &dyn Fn(usize) -> Vec3| {
        let mut sum = 0.0;
        for i in 0..x0.len() {
            let (xi, vi) = (x(i), v(i));
            for c in 0..3 {
                let sx = settings.atol + settings.rtol * x0[i][c].abs();
                let sv = settings.atol + settings.rtol * v0[i][c].abs();
                sum += (xi[c] / sx).powi(2) + (vi[c] / sv).powi(2);
            }
        }
        (sum / (6 * x0.len()).max(1) as f64).sqrt()
    };
    let d0 = norm(&|i| x0[i], &|i| v0[i]);
    let d1 = norm(&|i| v0[i], &|i| a0[i]);
    let h0 = if d0 < 1e-5 || d1 < 1e-5 {
        1e-6
    } else {
        0.01 * d0 / d1
    };
    let h0 = h0.min(h_max);
    for i in 0..x0.len() {
        scratch.x[i] = x0[i] + h0 * v0[i];
        scratch.v[i] = v0[i] + h0 * a0[i];
    }
    sys.derive(t + h0, scratch.x, scratch.v, scratch.a);
    let (v1, a1) = (&*scratch.v, &*scratch.a);
    let d2 = norm(&|i| v1[i] - v0[i], &|i| a1[i] - a0[i]) / h0;
    let dmax = d1.max(d2);
    let h1 = if dmax <= 1e-15 {
        (h0 * 1e-3).max(1e-6)
    } else {
        (0.01 / dmax).powf(1.0 / order)
    };
    (100.0 * h0).min(h1).min(h_max)
}

/// y = base + h sum_j a_j k_j over the nonzero weights `row`, for positions and velocities.
pub(super) fn combine(
    (base_x, base_v): (&[Vec3], &[Vec3]),
    (kx, kv): (&[Vec<Vec3>], &[Vec<Vec3>]),
    row: &[(usize, f64)],
    h: f64,
    (out_x, out_v): (&mut [Vec3], &mut [Vec3]),
) {
    for i in 0..base_x.len() {
        let mut x = base_x[i];
        let mut v = base_v[i];
        for &(j, a) in row {
            x += (h * a) * kx[j][i];
            v += (h * a) * kv[j][i];
        }
        out_x[i] = x;
        out_v[i] = v;
    }
}

/// The integrator's own trajectory: its state at its own time `t` (at or past the system's),
/// the last accepted substep (whose dense output covers the ticks inside it), and what the
/// last step wrote into the system.
#[derive(Clone, Debug)]
pub(super) struct Track {
    pub x: Vec<Vec3>,
    pub v: Vec<Vec3>,
    pub t: f64,
    /// Start and length of the last accepted substep.
    pub t_old: f64,
    pub h_last: f64,
    /// The state the last step wrote into the system, at `out_t`.
    pub out_x: Vec<Vec3>,
    pub out_v: Vec<Vec3>,
    out_t: f64,
    /// Whether `x`, `v`, `t` (and the first stage at them) continue the system's state.
    live: bool,
}

impl Track {
    pub fn new(n: usize) -> Self {
        let z = vec![Vec3::zeros(); n];
        Track {
            x: z.clone(),
            v: z.clone(),
            t: 0.0,
            t_old: 0.0,
            h_last: 0.0,
            out_x: z.clone(),
            out_v: z,
            out_t: 0.0,
            live: false,
        }
    }

    /// Whether the system is exactly where the last step left it (time and state, bit for
    /// bit), so that the trajectory may continue.
    pub fn resumes(&self, sys: &ParticleSystem) -> bool {
        let p = &sys.particles;
        self.live && sys.t == self.out_t && p.x == self.out_x && p.v == self.out_v
    }

    /// Starts the trajectory over from the system's state.
    pub fn start(&mut self, sys: &ParticleSystem) {
        self.x.copy_from_slice(&sys.particles.x);
        self.v.copy_from_slice(&sys.particles.v);
        self.t = sys.t;
        self.t_old = sys.t;
        self.h_last = 0.0;
        self.live = false;
    }

    /// Forgets the trajectory: the next step starts from the system's state.
    pub fn drop_state(&mut self) {
        self.live = false;
    }

    /// Records an accepted substep of `h` from `t` whose result is in `x`, `v`.
    pub fn advance(&mut self, h: f64, x: &[Vec3], v: &[Vec3]) {
        self.t_old = self.t;
        self.h_last = h;
        self.t += h;
        self.x.copy_from_slice(x);
        self.v.copy_from_slice(v);
    }

    /// Where t_end falls in the last substep, as a fraction of it; None when the trajectory
    /// is exactly at t_end (the output is then its state, bit for bit).
    pub fn theta(&self, t_end: f64) -> Option<f64> {
        (self.t != t_end).then(|| (t_end - self.t_old) / self.h_last)
    }

    /// Writes the output (in `out_x`, `out_v`) into the system as the state at `t_end`; a
    /// non-finite output leaves the system as it was and drops the trajectory.
    pub fn publish(&mut self, sys: &mut ParticleSystem, t_end: f64) -> Result<(), StepError> {
        let finite = |s: &[Vec3]| s.iter().all(|p| p.iter().all(|c| c.is_finite()));
        if !finite(&self.out_x) || !finite(&self.out_v) {
            self.live = false;
            return Err(StepError::NonFinite);
        }
        sys.particles.x.copy_from_slice(&self.out_x);
        sys.particles.v.copy_from_slice(&self.out_v);
        self.out_t = t_end;
        self.live = true;
        Ok(())
    }

    /// The output is the trajectory's own state (it ends exactly at the tick).
    pub fn output_state(&mut self) {
        self.out_x.copy_from_slice(&self.x);
        self.out_v.copy_from_slice(&self.v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// dop853.f's controller: a tiny error grows the step by the factor cap (6), a large one
    /// shrinks it by at most 1 / 0.333, and no step grows right after a rejection.
    #[test]
    fn the_controller_clamps_its_factor() {
        let mut c = Controller::new(1.0 / 8.0, 0.0, 0.9, 0.333, 6.0);
        assert!((c.accepted(1e-20, 1.0, false) - 6.0).abs() < 1e-12);
        assert!((c.rejected(1e20, 1.0) - 0.333).abs() < 1e-12);
        assert_eq!(c.accepted(1e-20, 1.0, true), 1.0);
        // At err = 1 the step shrinks by the safety factor: h 0.9 / 1^(1/8).
        assert!((c.accepted(1.0, 1.0, false) - 0.9).abs() < 1e-12);
    }

    /// dopri5's PI term remembers the last accepted error: after a large one the next step
    /// grows more (err_old^beta in the denominator).
    #[test]
    fn the_pi_term_remembers_the_last_error() {
        let base = Controller::new(0.17, 0.04, 0.9, 0.2, 10.0);
        let (mut fresh, mut after) = (base, base);
        after.accepted(0.9, 1.0, false);
        let h_fresh = fresh.accepted(0.5, 1.0, false);
        let h_after = after.accepted(0.5, 1.0, false);
        assert!(h_after > h_fresh, "{h_after} vs {h_fresh}");
        fresh.reset();
        assert_eq!(fresh.err_old, 1e-4);
    }
}
