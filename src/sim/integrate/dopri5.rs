//! Adaptive Dormand-Prince 5(4) with FSAL, Hairer's error norm and a PI step controller.

use super::{Settings, StepError, StepReport};
use crate::sim::system::ParticleSystem;
use crate::sim::Vec3;

const C: [f64; 7] = [0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
const A: [[f64; 6]; 7] = [
    [0.0; 6],
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
        0.0,
        0.0,
    ],
    [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
        0.0,
    ],
    // The fifth-order solution (FSAL: stage 7 is evaluated at it).
    [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
    ],
];
/// Fifth-order minus embedded fourth-order weights.
const E: [f64; 7] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];

// PI controller (Hairer, Norsett & Wanner, DOPRI5).
const BETA: f64 = 0.04;
const ALPHA: f64 = 0.2 - 0.75 * BETA; // 0.17
const SAFETY: f64 = 0.9;
const FAC_MIN: f64 = 0.2;
const FAC_MAX: f64 = 10.0;

/// Advances one outer step h in as many adaptive substeps as the tolerance asks, landing
/// exactly on t + h; the controller's step size and the last stage carry over to the next
/// outer step until `restart`.
#[derive(Clone, Debug)]
pub struct Dopri5 {
    /// Stage derivatives: kx[s] = stage velocity, kv[s] = stage acceleration.
    kx: Vec<Vec<Vec3>>,
    kv: Vec<Vec<Vec3>>,
    x0: Vec<Vec3>,
    v0: Vec<Vec3>,
    xs: Vec<Vec3>,
    vs: Vec<Vec3>,
    /// The step size the controller proposes next.
    h: Option<f64>,
    /// Whether kx[0], kv[0] hold the derivative at the current state (FSAL).
    fsal: bool,
    err_old: f64,
}

impl Dopri5 {
    pub fn new(n: usize) -> Self {
        let z = vec![Vec3::zeros(); n];
        Dopri5 {
            kx: vec![z.clone(); 7],
            kv: vec![z.clone(); 7],
            x0: z.clone(),
            v0: z.clone(),
            xs: z.clone(),
            vs: z,
            h: None,
            fsal: false,
            err_old: 1e-4,
        }
    }

    pub fn restart(&mut self) {
        self.fsal = false;
        self.err_old = 1e-4;
    }

    /// A restart at a kink of the trajectory (a contact edited the state): also drops the
    /// proposed step, so the next step starts from Hairer's initial estimate at the new state
    /// (capped at that step's length) instead of the step the motion before the contact
    /// allowed.
    pub fn restart_after_contact(&mut self) {
        self.restart();
        self.h = None;
    }

    /// The step size the controller would try next, if it has one.
    pub fn proposed_step(&self) -> Option<f64> {
        self.h
    }

    /// The stage state y0 + h sum_j A[s][j] k_j into xs, vs.
    fn stage_state(&mut self, s: usize, h: f64) {
        for i in 0..self.x0.len() {
            let mut x = self.x0[i];
            let mut v = self.v0[i];
            for (j, &a) in A[s].iter().enumerate().take(s) {
                if a != 0.0 {
                    x += (h * a) * self.kx[j][i];
                    v += (h * a) * self.kv[j][i];
                }
            }
            self.xs[i] = x;
            self.vs[i] = v;
        }
    }

    /// Hairer's scaled RMS norm of the error estimate, between y0 and the candidate in xs, vs.
    fn error_norm(&self, h: f64, settings: &Settings) -> f64 {
        let mut sum = 0.0;
        let scaled = |y0: f64, y1: f64, e: f64| {
            let sc = settings.atol + settings.rtol * y0.abs().max(y1.abs());
            (e / sc) * (e / sc)
        };
        for i in 0..self.x0.len() {
            let mut ex = Vec3::zeros();
            let mut ev = Vec3::zeros();
            for (s, &e) in E.iter().enumerate() {
                ex += e * self.kx[s][i];
                ev += e * self.kv[s][i];
            }
            for c in 0..3 {
                sum += scaled(self.x0[i][c], self.xs[i][c], h * ex[c]);
                sum += scaled(self.v0[i][c], self.vs[i][c], h * ev[c]);
            }
        }
        let dim = (6 * self.x0.len()).max(1) as f64;
        (sum / dim).sqrt()
    }

    /// Hairer's starting step guess (one extra derivative evaluation).
    fn initial_step(
        &mut self,
        sys: &mut ParticleSystem,
        t: f64,
        h_max: f64,
        settings: &Settings,
    ) -> f64 {
        let norm = |x: &[Vec3], v: &[Vec3], x0: &[Vec3], v0: &[Vec3]| {
            let mut sum = 0.0;
            for i in 0..x.len() {
                for c in 0..3 {
                    let sx = settings.atol + settings.rtol * x0[i][c].abs();
                    let sv = settings.atol + settings.rtol * v0[i][c].abs();
                    sum += (x[i][c] / sx).powi(2) + (v[i][c] / sv).powi(2);
                }
            }
            (sum / (6 * x.len()).max(1) as f64).sqrt()
        };
        let d0 = norm(&self.x0, &self.v0, &self.x0, &self.v0);
        let d1 = norm(&self.kx[0], &self.kv[0], &self.x0, &self.v0);
        let h0 = if d0 < 1e-5 || d1 < 1e-5 {
            1e-6
        } else {
            0.01 * d0 / d1
        };
        let h0 = h0.min(h_max);
        for i in 0..self.x0.len() {
            self.xs[i] = self.x0[i] + h0 * self.kx[0][i];
            self.vs[i] = self.v0[i] + h0 * self.kv[0][i];
        }
        sys.derive(t + h0, &self.xs, &self.vs, &mut self.kv[1]);
        for i in 0..self.x0.len() {
            self.kx[1][i] = self.vs[i] - self.kx[0][i];
            let a0 = self.kv[0][i];
            self.kv[1][i] -= a0;
        }
        let d2 = norm(&self.kx[1], &self.kv[1], &self.x0, &self.v0) / h0;
        let dmax = d1.max(d2);
        let h1 = if dmax <= 1e-15 {
            (h0 * 1e-3).max(1e-6)
        } else {
            (0.01 / dmax).powf(1.0 / 5.0)
        };
        (100.0 * h0).min(h1).min(h_max)
    }

    pub fn step(
        &mut self,
        sys: &mut ParticleSystem,
        h_outer: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        let mut report = StepReport::default();
        let t_start = sys.t;
        let t_end = t_start + h_outer;
        self.x0.copy_from_slice(&sys.particles.x);
        self.v0.copy_from_slice(&sys.particles.v);
        if !self.fsal {
            self.kx[0].copy_from_slice(&self.v0);
            sys.derive(t_start, &self.x0, &self.v0, &mut self.kv[0]);
            report.deriv_evals += 1;
        }
        let mut h = match self.h {
            Some(h) => h,
            None => {
                report.deriv_evals += 1;
                self.initial_step(sys, t_start, h_outer, settings)
            }
        };
        let mut t = t_start;
        let mut last_rejected = false;
        loop {
            if report.substeps + report.rejected >= settings.max_substeps {
                self.fsal = false;
                return Err(StepError::TooManySubsteps {
                    limit: settings.max_substeps,
                });
            }
            let remaining = t_end - t;
            // Land on t_end when h reaches it, or falls short of it by no more than t's own
            // rounding (else the next substep would be of length zero far from t = 0).
            let lands = h >= remaining * (1.0 - 1e-12)
                || remaining - h <= 16.0 * f64::EPSILON * t_end.abs();
            let h_try = if lands { remaining } else { h };
            if h_try <= 1e-14 * t.abs().max(1.0) {
                self.fsal = false;
                return Err(StepError::StepSizeUnderflow { t, h: h_try });
            }
            for (s, &c) in C.iter().enumerate().skip(1) {
                self.stage_state(s, h_try);
                self.kx[s].copy_from_slice(&self.vs);
                sys.derive(t + c * h_try, &self.xs, &self.vs, &mut self.kv[s]);
            }
            report.deriv_evals += 6;
            // xs, vs now hold the fifth-order solution (stage 7's state).
            let err = self.error_norm(h_try, settings);
            if !err.is_finite() {
                self.fsal = false;
                return Err(StepError::NonFinite);
            }
            let fac11 = err.powf(ALPHA);
            if err <= 1.0 {
                report.substeps += 1;
                let mut fac = fac11 / self.err_old.powf(BETA);
                fac = (fac / SAFETY).clamp(1.0 / FAC_MAX, 1.0 / FAC_MIN);
                let mut h_new = h_try / fac;
                if last_rejected {
                    h_new = h_new.min(h_try);
                }
                self.err_old = err.max(1e-4);
                last_rejected = false;
                t = if lands { t_end } else { t + h_try };
                self.x0.copy_from_slice(&self.xs);
                self.v0.copy_from_slice(&self.vs);
                self.kx.swap(0, 6);
                self.kv.swap(0, 6);
                if lands {
                    // A truncated last substep says little about the step size to come.
                    self.h = Some(if h_try < h { h.max(h_new) } else { h_new });
                    break;
                }
                h = h_new;
            } else {
                report.rejected += 1;
                h = h_try / (1.0 / FAC_MIN).min(fac11 / SAFETY);
                last_rejected = true;
            }
        }
        let p = &mut sys.particles;
        p.x.copy_from_slice(&self.x0);
        p.v.copy_from_slice(&self.v0);
        self.fsal = true;
        Ok(report)
    }
}
