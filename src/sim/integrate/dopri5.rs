//! Adaptive Dormand-Prince 5(4) with FSAL, Hairer's error norm, a PI step controller and
//! Hairer's continuous extension of order 4 (dopri5.f's CONTD5), which the tick reads
//! instead of truncating the substep it falls in (see [`super::adaptive`]).

use super::adaptive::{self, Controller, Scratch, Track, MAX_SUBSTEP_TICKS};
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
/// The dense output's weights (dopri5.f's D1 to D7).
const D: [f64; 7] = [
    -12715105075.0 / 11282082432.0,
    0.0,
    87487479700.0 / 32700410799.0,
    -10690763975.0 / 1880347072.0,
    701980252875.0 / 199316789632.0,
    -1453857185.0 / 822651844.0,
    69997945.0 / 29380423.0,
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
const CONTROLLER: Controller = Controller::new(0.2 - 0.75 * BETA, BETA, 0.9, 0.2, 10.0);

/// Advances the system one outer step h: whole adaptive substeps until its own time passes
/// t + h, then the continuous extension at t + h. The trajectory, the controller's step size
/// and the last stage (FSAL) carry over to the next outer step while the system stays where
/// the step left it, and until `restart`.
#[derive(Clone, Debug)]
pub struct Dopri5 {
    /// Stage derivatives: kx[s] = stage velocity, kv[s] = stage acceleration.
    kx: Vec<Vec<Vec3>>,
    kv: Vec<Vec<Vec3>>,
    /// The stage state, then the candidate.
    xs: Vec<Vec3>,
    vs: Vec<Vec3>,
    /// The dense output of the last accepted substep, for positions and velocities.
    cx: Vec<Vec<Vec3>>,
    cv: Vec<Vec<Vec3>>,
    track: Track,
    /// The step size the controller proposes next.
    h: Option<f64>,
    controller: Controller,
}

impl Dopri5 {
    pub fn new(n: usize) -> Self {
        let z = vec![Vec3::zeros(); n];
        Dopri5 {
            kx: vec![z.clone(); 7],
            kv: vec![z.clone(); 7],
            xs: z.clone(),
            vs: z.clone(),
            cx: vec![z.clone(); 5],
            cv: vec![z; 5],
            track: Track::new(n),
            h: None,
            controller: CONTROLLER,
        }
    }

    /// Drops the trajectory and the last stage: the next step starts from the system's state
    /// (its first substep no longer than that step), keeping the proposed step size.
    pub fn restart(&mut self) {
        self.track.drop_state();
        self.controller.reset();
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
        let (x0, v0) = (&self.track.x, &self.track.v);
        for i in 0..x0.len() {
            let mut x = x0[i];
            let mut v = v0[i];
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

    /// The six stages after the first of a substep of `h` from the trajectory's state at `t`;
    /// xs, vs then hold the fifth-order solution.
    fn stages(&mut self, sys: &mut ParticleSystem, t: f64, h: f64) {
        for (s, &c) in C.iter().enumerate().skip(1) {
            self.stage_state(s, h);
            self.kx[s].copy_from_slice(&self.vs);
            sys.derive(t + c * h, &self.xs, &self.vs, &mut self.kv[s]);
        }
    }

    /// Hairer's scaled RMS norm of the error estimate, between y0 and the candidate in xs, vs.
    fn error_norm(&self, h: f64, settings: &Settings) -> f64 {
        let mut sum = 0.0;
        let scaled = |y0: f64, y1: f64, e: f64| {
            let sc = settings.atol + settings.rtol * y0.abs().max(y1.abs());
            (e / sc) * (e / sc)
        };
        let (x0, v0) = (&self.track.x, &self.track.v);
        for i in 0..x0.len() {
            let mut ex = Vec3::zeros();
            let mut ev = Vec3::zeros();
            for (s, &e) in E.iter().enumerate() {
                ex += e * self.kx[s][i];
                ev += e * self.kv[s][i];
            }
            for c in 0..3 {
                sum += scaled(x0[i][c], self.xs[i][c], h * ex[c]);
                sum += scaled(v0[i][c], self.vs[i][c], h * ev[c]);
            }
        }
        let dim = (6 * x0.len()).max(1) as f64;
        (sum / dim).sqrt()
    }

    /// The continuous extension of the substep of `h` from the trajectory's state to the
    /// candidate in xs, vs (dopri5.f's CONT, stage 7 being the derivative at the candidate).
    fn dense(&mut self, h: f64) {
        let (x0, v0) = (&self.track.x, &self.track.v);
        for i in 0..x0.len() {
            let (mut dx, mut dv) = (Vec3::zeros(), Vec3::zeros());
            for (s, &d) in D.iter().enumerate() {
                if d != 0.0 {
                    dx += d * self.kx[s][i];
                    dv += d * self.kv[s][i];
                }
            }
            for (c, y0, y1, k, d) in [
                (&mut self.cx, x0, &self.xs, &self.kx, dx),
                (&mut self.cv, v0, &self.vs, &self.kv, dv),
            ] {
                let ydiff = y1[i] - y0[i];
                let bspl = h * k[0][i] - ydiff;
                c[0][i] = y0[i];
                c[1][i] = ydiff;
                c[2][i] = bspl;
                c[3][i] = ydiff - h * k[6][i] - bspl;
                c[4][i] = h * d;
            }
        }
    }

    /// The continuous extension at `theta` of the last substep into the output (CONTD5).
    fn interpolate(&mut self, theta: f64) {
        let theta1 = 1.0 - theta;
        for (c, out) in [
            (&self.cx, &mut self.track.out_x),
            (&self.cv, &mut self.track.out_v),
        ] {
            for (i, y) in out.iter_mut().enumerate() {
                *y = c[0][i]
                    + theta * (c[1][i] + theta1 * (c[2][i] + theta * (c[3][i] + theta1 * c[4][i])));
            }
        }
    }

    /// One Dormand-Prince substep of exactly `h` from the system's state, with no error
    /// control, written into the system (time is the caller's): the method as a fixed-step
    /// scheme, for order and stability checks. Drops the trajectory.
    pub fn fixed_substep(&mut self, sys: &mut ParticleSystem, h: f64) -> StepReport {
        self.restart();
        self.track.start(sys);
        let t = sys.t;
        self.kx[0].copy_from_slice(&self.track.v);
        sys.derive(t, &self.track.x, &self.track.v, &mut self.kv[0]);
        self.stages(sys, t, h);
        sys.particles.x.copy_from_slice(&self.xs);
        sys.particles.v.copy_from_slice(&self.vs);
        StepReport {
            deriv_evals: 7,
            substeps: 1,
            ..StepReport::default()
        }
    }

    /// One step of `h_outer` from the system's time t, to t + h_outer.
    pub fn step(
        &mut self,
        sys: &mut ParticleSystem,
        h_outer: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        let t_end = sys.t + h_outer;
        self.step_to(sys, h_outer, t_end, settings)
    }

    /// One step of nominally `h_outer` from the system's time to `t_end`, the tick's time
    /// as the simulation's clock gives it (t + h_outer to rounding): the output is the
    /// trajectory's state at `t_end` exactly, so that the next step, from there, continues it.
    pub fn step_to(
        &mut self,
        sys: &mut ParticleSystem,
        h_outer: f64,
        t_end: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        let mut report = StepReport::default();
        if h_outer.is_nan() || h_outer <= 0.0 || !t_end.is_finite() {
            return Err(StepError::StepSizeUnderflow {
                t: sys.t,
                h: h_outer,
            });
        }
        let resumed = self.track.resumes(sys);
        if !resumed {
            self.restart();
            self.track.start(sys);
            self.kx[0].copy_from_slice(&self.track.v);
            sys.derive(sys.t, &self.track.x, &self.track.v, &mut self.kv[0]);
            report.deriv_evals += 1;
        }
        let carried = self.h;
        let mut h = adaptive::first_substep(carried, resumed, h_outer, || {
            report.deriv_evals += 1;
            let (first, rest) = self.kv.split_at_mut(1);
            let (x0, v0, a0) = (&self.track.x, &self.track.v, &first[0]);
            let scratch = Scratch {
                x: &mut self.xs,
                v: &mut self.vs,
                a: &mut rest[0],
            };
            let t = self.track.t;
            adaptive::initial_step(sys, t, (x0, v0, a0), scratch, h_outer, 5.0, settings)
        });
        let h_max = MAX_SUBSTEP_TICKS * h_outer;
        let mut last_rejected = false;
        while self.track.t < t_end {
            let t = self.track.t;
            adaptive::check_substep(&report, settings, t, h, &mut self.track)?;
            self.stages(sys, t, h);
            report.deriv_evals += 6;
            let err = self.error_norm(h, settings);
            if !err.is_finite() {
                self.track.drop_state();
                return Err(StepError::NonFinite);
            }
            if err <= 1.0 {
                report.substeps += 1;
                let h_new = self.controller.accepted(err, h, last_rejected).min(h_max);
                last_rejected = false;
                // Only a substep a tick falls inside needs its continuous extension.
                if t + h > t_end {
                    self.dense(h);
                }
                self.track.advance(h, &self.xs, &self.vs);
                self.kx.swap(0, 6);
                self.kv.swap(0, 6);
                h = h_new;
            } else {
                report.rejected += 1;
                h = self.controller.rejected(err, h);
                last_rejected = true;
            }
        }
        match self.track.theta(t_end) {
            None => self.track.output_state(),
            Some(theta) => self.interpolate(theta),
        }
        self.track.publish(sys, t_end)?;
        self.h = Some(h);
        Ok(report)
    }
}
