//! Adaptive Dormand-Prince 8(5,3), Hairer's DOP853: twelve stages, the combined fifth- and
//! third-order error estimate of dop853.f, its step-size controller (no PI term: beta 0,
//! alpha 1/8, safety 0.9, factor in [0.333, 6]), the derivative at each accepted solution
//! reused as the next substep's first stage, and the continuous extension of order 7
//! (CONTD8), which costs three more derivative evaluations and is built only for a substep
//! a tick falls inside. The tick interpolates instead of truncating (see
//! [`super::adaptive`]).

mod tableau;

use super::adaptive::{self, combine, Controller, Scratch, Track, MAX_SUBSTEP_TICKS};
use super::{Settings, StepError, StepReport};
use crate::sim::system::ParticleSystem;
use crate::sim::Vec3;
use tableau::{A, ALL_STAGES, B, BHH, C, D, E5, STAGES};

/// dop853.f's controller.
const CONTROLLER: Controller = Controller::new(1.0 / 8.0, 0.0, 0.9, 0.333, 6.0);

/// Advances the system one outer step h: whole adaptive substeps until its own time passes
/// t + h, then the continuous extension at t + h. The trajectory, the controller's step size
/// and the first stage of the next substep carry over to the next outer step while the
/// system stays where the step left it, and until `restart`.
#[derive(Clone, Debug)]
pub struct Dop853 {
    /// Stage derivatives: kx[s] = stage velocity, kv[s] = stage acceleration. Stages 0..12
    /// are the method's, 12 the derivative at its solution, 13..16 the dense output's.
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

impl Dop853 {
    pub fn new(n: usize) -> Self {
        let z = vec![Vec3::zeros(); n];
        Dop853 {
            kx: vec![z.clone(); ALL_STAGES],
            kv: vec![z.clone(); ALL_STAGES],
            xs: z.clone(),
            vs: z.clone(),
            cx: vec![z.clone(); 8],
            cv: vec![z; 8],
            track: Track::new(n),
            h: None,
            controller: CONTROLLER,
        }
    }

    /// Drops the trajectory and the first stage: the next step starts from the system's
    /// state (its first substep no longer than that step), keeping the proposed step size.
    pub fn restart(&mut self) {
        self.track.drop_state();
        self.controller.reset();
    }

    /// A restart at a kink of the trajectory (a contact edited the state): also drops the
    /// proposed step, so the next step starts from Hairer's initial estimate at the new state
    /// (capped at that step's length).
    pub fn restart_after_contact(&mut self) {
        self.restart();
        self.h = None;
    }

    /// The step size the controller would try next, if it has one.
    pub fn proposed_step(&self) -> Option<f64> {
        self.h
    }

    /// Stage s's state y0 + h sum_j A[s][j] k_j from `base` into xs, vs, and its derivative.
    fn stage(&mut self, sys: &mut ParticleSystem, s: usize, t: f64, h: f64, from_out: bool) {
        let base = if from_out {
            (&self.cx[0][..], &self.cv[0][..])
        } else {
            (&self.track.x[..], &self.track.v[..])
        };
        combine(
            base,
            (&self.kx, &self.kv),
            A[s],
            h,
            (&mut self.xs, &mut self.vs),
        );
        self.kx[s].copy_from_slice(&self.vs);
        sys.derive(t + C[s] * h, &self.xs, &self.vs, &mut self.kv[s]);
    }

    /// The eighth-order solution of a substep of `h` into xs, vs (stages 0..12 evaluated),
    /// and dop853.f's error: with the scaled sums of squares err5 and err3 of the fifth- and
    /// third-order estimates, h err5 / sqrt((err5 + 0.01 err3) n).
    fn candidate(&mut self, h: f64, settings: &Settings) -> f64 {
        let (x0, v0) = (&self.track.x, &self.track.v);
        let (mut sum5, mut sum3) = (0.0, 0.0);
        for i in 0..x0.len() {
            let (mut bx, mut bv) = (Vec3::zeros(), Vec3::zeros());
            for &(j, b) in B {
                bx += b * self.kx[j][i];
                bv += b * self.kv[j][i];
            }
            let (mut ex5, mut ev5) = (Vec3::zeros(), Vec3::zeros());
            for &(j, e) in E5 {
                ex5 += e * self.kx[j][i];
                ev5 += e * self.kv[j][i];
            }
            let (mut ex3, mut ev3) = (bx, bv);
            for &(j, b) in &BHH {
                ex3 -= b * self.kx[j][i];
                ev3 -= b * self.kv[j][i];
            }
            let (x1, v1) = (x0[i] + h * bx, v0[i] + h * bv);
            self.xs[i] = x1;
            self.vs[i] = v1;
            for c in 0..3 {
                let sx = settings.atol + settings.rtol * x0[i][c].abs().max(x1[c].abs());
                let sv = settings.atol + settings.rtol * v0[i][c].abs().max(v1[c].abs());
                sum5 += (ex5[c] / sx).powi(2) + (ev5[c] / sv).powi(2);
                sum3 += (ex3[c] / sx).powi(2) + (ev3[c] / sv).powi(2);
            }
        }
        let dim = (6 * x0.len()).max(1) as f64;
        let mut deno = sum5 + 0.01 * sum3;
        if deno <= 0.0 {
            deno = 1.0;
        }
        h.abs() * sum5 * (1.0 / (deno * dim)).sqrt()
    }

    /// Accepts the substep of `h` from `t` whose solution is in xs, vs: evaluates the
    /// derivative there (the next substep's first stage), builds the continuous extension
    /// when `dense`, and moves the trajectory on. Returns the derivative evaluations.
    fn accept(&mut self, sys: &mut ParticleSystem, t: f64, h: f64, dense: bool) -> u32 {
        self.kx[STAGES].copy_from_slice(&self.vs);
        sys.derive(t + h, &self.xs, &self.vs, &mut self.kv[STAGES]);
        let mut evals = 1;
        if dense {
            let (x0, v0) = (&self.track.x, &self.track.v);
            for i in 0..x0.len() {
                for (c, y0, y1, k) in [
                    (&mut self.cx, x0, &self.xs, &self.kx),
                    (&mut self.cv, v0, &self.vs, &self.kv),
                ] {
                    let ydiff = y1[i] - y0[i];
                    let bspl = h * k[0][i] - ydiff;
                    c[0][i] = y0[i];
                    c[1][i] = ydiff;
                    c[2][i] = bspl;
                    c[3][i] = ydiff - h * k[STAGES][i] - bspl;
                }
            }
        }
        self.track.advance(h, &self.xs, &self.vs);
        if dense {
            // The three extra stages, from the substep's start (now in cx[0], cv[0]).
            for s in STAGES + 1..ALL_STAGES {
                self.stage(sys, s, t, h, true);
            }
            evals += 3;
            for i in 0..self.xs.len() {
                for (r, row) in D.iter().enumerate() {
                    let (mut dx, mut dv) = (Vec3::zeros(), Vec3::zeros());
                    for &(j, d) in *row {
                        dx += d * self.kx[j][i];
                        dv += d * self.kv[j][i];
                    }
                    self.cx[4 + r][i] = h * dx;
                    self.cv[4 + r][i] = h * dv;
                }
            }
        }
        self.kx.swap(0, STAGES);
        self.kv.swap(0, STAGES);
        evals
    }

    /// The continuous extension at `theta` of the last substep into the output (CONTD8).
    fn interpolate(&mut self, theta: f64) {
        let theta1 = 1.0 - theta;
        for (c, out) in [
            (&self.cx, &mut self.track.out_x),
            (&self.cv, &mut self.track.out_v),
        ] {
            for (i, y) in out.iter_mut().enumerate() {
                let par = c[4][i] + theta * (c[5][i] + theta1 * (c[6][i] + theta * c[7][i]));
                *y = c[0][i]
                    + theta * (c[1][i] + theta1 * (c[2][i] + theta * (c[3][i] + theta1 * par)));
            }
        }
    }

    /// The first stage at the trajectory's state.
    fn first_stage(&mut self, sys: &mut ParticleSystem) {
        self.kx[0].copy_from_slice(&self.track.v);
        sys.derive(self.track.t, &self.track.x, &self.track.v, &mut self.kv[0]);
    }

    /// One DOP853 substep of exactly `h` from the system's state, with no error control,
    /// written into the system (time is the caller's): the method as a fixed-step scheme,
    /// for order checks. Drops the trajectory.
    pub fn fixed_substep(&mut self, sys: &mut ParticleSystem, h: f64) -> StepReport {
        self.restart();
        self.track.start(sys);
        self.first_stage(sys);
        let t = sys.t;
        for s in 1..STAGES {
            self.stage(sys, s, t, h, false);
        }
        self.candidate(h, &Settings::default());
        sys.particles.x.copy_from_slice(&self.xs);
        sys.particles.v.copy_from_slice(&self.vs);
        StepReport {
            deriv_evals: STAGES as u32,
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
            self.first_stage(sys);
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
            adaptive::initial_step(sys, t, (x0, v0, a0), scratch, h_outer, 8.0, settings)
        });
        let h_max = MAX_SUBSTEP_TICKS * h_outer;
        let mut last_rejected = false;
        while self.track.t < t_end {
            let t = self.track.t;
            adaptive::check_substep(&report, settings, t, h, &mut self.track)?;
            for s in 1..STAGES {
                self.stage(sys, s, t, h, false);
            }
            report.deriv_evals += (STAGES - 1) as u32;
            let err = self.candidate(h, settings);
            if !err.is_finite() {
                self.track.drop_state();
                return Err(StepError::NonFinite);
            }
            if err <= 1.0 {
                report.substeps += 1;
                let h_new = self.controller.accepted(err, h, last_rejected).min(h_max);
                last_rejected = false;
                // Only a substep a tick falls inside needs its continuous extension.
                report.deriv_evals += self.accept(sys, t, h, t + h > t_end);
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
