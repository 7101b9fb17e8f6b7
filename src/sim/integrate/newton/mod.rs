//! The Newton solver the implicit integrators share: Newton's method on the step's
//! incremental potential, with the definiteness-clamped Hessian, a backtracking line search,
//! and the best iterate taken (and the step marked) when it cannot converge.

mod search;

use super::cg::{Cg, CgError, CgReport, Filter, Start};
use super::contact::Contacts;
use super::{Curvature, Settings, StepError, StepReport, BDF2_ENERGY_SLACK};
use crate::sim::lanes::{Lanes, LanesError};
use crate::sim::matrix::SystemMatrix;
use crate::sim::system::ParticleSystem;
use crate::sim::Vec3;

/// Armijo's sufficient-decrease constant.
const ARMIJO: f64 = 1e-4;
/// Most backtracks (halvings or better) one line search makes before it gives up on a
/// direction: it tries at most this many points after the first.
const MAX_BACKTRACKS: u32 = 16;

/// What one evaluation at an iterate found.
#[derive(Clone, Copy, Debug)]
struct Point {
    /// |S R|: the residual on the free directions.
    r: f64,
    /// |g f|: the impulse the forces give there.
    hf: f64,
    /// The potential energy of the conservative forces there.
    potential: f64,
}

impl Point {
    fn is_finite(&self) -> bool {
        self.r.is_finite() && self.hf.is_finite() && self.potential.is_finite()
    }
}

/// A step is either one backward Euler step or, with a valid history and `two_step`, one
/// BDF2 step. With g = h (backward Euler) or 2h/3 (BDF2), v1 = v0 + dv and
/// x1 = x0 + h v1 (backward Euler) or x0 + o + g dv (BDF2), the step solves
///
///   R(dv) = M dv - m - g f(t + h, x1, v1) = 0   (m: BDF2's M (v0 - v_1) / 3, else 0)
///
/// on the free directions. R is the gradient in dv of the incremental potential
///
///   E(dv) = 1/2 dv^T M dv - m . dv + U(x1) + W(dv),
///
/// with U the potential of the conservative forces (gravity, springs, penalty forces,
/// attracting fields), counted exactly, and W the integral of -g f_nc along the path of the
/// iteration for the rest (damping, wind, swirl, user forces), integrated by the trapezoid
/// rule along each line search, which is exact for the forces linear in the state (all but
/// spring damping and the swirl). Newton's matrix M - g Jv - g^2 Jx uses the solver
/// Jacobians (`JacobianMode::Solver`), clamped so that it is symmetric positive definite at
/// every iterate: each Newton direction is then a descent direction for E, and a
/// backtracking line search (Armijo, quadratic interpolation) always makes progress.
#[derive(Clone, Debug)]
pub(super) struct Newton {
    /// BDF2 when the history allows it (else backward Euler every step).
    two_step: bool,
    /// Whether the current step is a BDF2 step.
    bdf2: bool,
    /// The state one step before the one this integrator left, and that one.
    prev_x: Vec<Vec3>,
    prev_v: Vec<Vec3>,
    left_x: Vec<Vec3>,
    left_v: Vec<Vec3>,
    /// The step size that produced `left_*` from `prev_*`; NaN when there is no history.
    history_h: f64,
    /// BDF2's o = (x0 - x_1) / 3 + g v0 and M (v0 - v_1) / 3, per particle.
    offset: Vec<Vec3>,
    memory: Vec<Vec3>,
    /// The step's matrix M - g Jv - g^2 Jx, and Jx w for the right-hand side.
    a: SystemMatrix,
    jxw: Vec<Vec3>,
    /// The last step's velocity change: where the next step's first solve starts.
    warm: Vec<Vec3>,
    has_warm: bool,
    lanes: Lanes,
    accel: Vec<Vec3>,
    /// The right-hand side of the current solve: b, then -R at the current iterate (all
    /// free rows, unfiltered: the normal rows of contacts hold their reaction).
    rhs: Vec<Vec3>,
    dv: Vec<Vec3>,
    /// The iterate a line search starts from.
    base: Vec<Vec3>,
    delta: Vec<Vec3>,
    x1: Vec<Vec3>,
    v1: Vec<Vec3>,
    /// Conservative and other forces at the current iterate.
    fc: Vec<Vec3>,
    fnc: Vec<Vec3>,
    filter: Filter,
    contacts: Contacts,
    cg: Cg,
    last: CgReport,
}

impl Newton {
    pub(super) fn new(system: &ParticleSystem, two_step: bool) -> Self {
        let n = system.len();
        let z = vec![Vec3::zeros(); n];
        // Only BDF2 keeps a history: implicit Euler's buffers stay empty.
        let history = if two_step { z.clone() } else { Vec::new() };
        Newton {
            two_step,
            bdf2: false,
            prev_x: history.clone(),
            prev_v: history.clone(),
            left_x: history.clone(),
            left_v: history.clone(),
            history_h: f64::NAN,
            offset: history.clone(),
            memory: history,
            a: system.system_matrix(),
            jxw: z.clone(),
            warm: z.clone(),
            has_warm: false,
            lanes: Lanes::serial(),
            accel: z.clone(),
            rhs: z.clone(),
            dv: z.clone(),
            base: z.clone(),
            delta: z.clone(),
            x1: z.clone(),
            v1: z.clone(),
            fc: z.clone(),
            fnc: z,
            filter: Filter::pinned(&system.particles.pinned),
            contacts: Contacts::new(system),
            cg: Cg::new(n),
            last: CgReport::default(),
        }
    }

    pub(super) fn last_cg(&self) -> CgReport {
        self.last
    }

    /// Runs the solves on `threads` threads (1: the stepping thread alone). The result is
    /// the same bit for bit on any number.
    pub(super) fn set_threads(&mut self, threads: u32) -> Result<(), LanesError> {
        if threads != self.lanes.threads() {
            self.lanes = Lanes::new(threads)?;
        }
        Ok(())
    }

    pub(super) fn threads(&self) -> u32 {
        self.lanes.threads()
    }

    /// The (particle, plane) contacts held during the last step, if any were.
    pub(super) fn solve_contacts(&self) -> Option<&[bool]> {
        self.contacts.held()
    }

    /// Takes the system's state for the one this integrator left (the projection onto the
    /// constraints moved it after the step), keeping the history.
    pub(super) fn adopt(&mut self, sys: &ParticleSystem) {
        if self.two_step && self.history_h.is_finite() {
            self.left_x.copy_from_slice(&sys.particles.x);
            self.left_v.copy_from_slice(&sys.particles.v);
        }
    }

    /// True when the system is exactly where this integrator left it, after a step of h.
    fn history_valid(&self, sys: &ParticleSystem, h: f64) -> bool {
        let p = &sys.particles;
        self.history_h == h && p.x == self.left_x && p.v == self.left_v
    }

    /// One step: BDF2 where the history allows it, otherwise backward Euler.
    ///
    /// BDF2 is not energy-diminishing step by step (it damps in its own two-step norm), so a
    /// BDF2 step that raises the mechanical energy of a system no force does external work
    /// on by more than [`BDF2_ENERGY_SLACK`] of its scale is retaken as backward Euler from
    /// the same start: an implicit step never makes energy from nowhere. The report says so
    /// (`backward_euler`), with the work of both.
    pub(super) fn step(
        &mut self,
        sys: &mut ParticleSystem,
        h: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        let bdf2 = self.two_step && self.history_valid(sys, h);
        let watch = bdf2 && !sys.has_external_work();
        let before = if watch { sys.energy().total } else { 0.0 };
        let mut report = self.take(sys, h, settings, bdf2)?;
        if watch {
            let after = sys.energy().total;
            let slack = BDF2_ENERGY_SLACK * sys.energy_magnitude();
            if after > before + slack {
                // prev_* hold the step's start.
                sys.particles.x.copy_from_slice(&self.prev_x);
                sys.particles.v.copy_from_slice(&self.prev_v);
                let retaken = self.take(sys, h, settings, false)?;
                report = StepReport {
                    deriv_evals: report.deriv_evals + retaken.deriv_evals,
                    newton_iters: report.newton_iters + retaken.newton_iters,
                    cg_iters: report.cg_iters + retaken.cg_iters,
                    line_search_backtracks: report.line_search_backtracks
                        + retaken.line_search_backtracks,
                    ..retaken
                };
            }
        }
        Ok(report)
    }

    /// One step from the system's state: BDF2 when `bdf2`, otherwise backward Euler.
    fn take(
        &mut self,
        sys: &mut ParticleSystem,
        h: f64,
        settings: &Settings,
        bdf2: bool,
    ) -> Result<StepReport, StepError> {
        self.bdf2 = bdf2;
        // The impulse coefficient: h for backward Euler, 2h/3 for BDF2.
        let g = if self.bdf2 { 2.0 * h / 3.0 } else { h };
        // The linearized step at (t, x0, v0). f0 is left in the accumulators by derivEval.
        sys.derive_current(&mut self.accel);
        self.contacts.find(sys, &mut self.filter);
        let p = &sys.particles;
        if self.bdf2 {
            for i in 0..p.len() {
                if p.pinned[i] {
                    self.offset[i] = Vec3::zeros();
                    self.memory[i] = Vec3::zeros();
                } else {
                    self.offset[i] = (p.x[i] - self.prev_x[i]) / 3.0 + g * p.v[i];
                    self.memory[i] = p.mass[i] * (p.v[i] - self.prev_v[i]) / 3.0;
                }
            }
            // A held particle's position history keeps only its motion along the plane, so
            // that it ends the step on it: x1 = x0 + S (x0 - x_1) / 3 + g v1, with n.v1 = 0.
            for (i, s) in self.filter.contacts() {
                self.offset[i] = s * (p.x[i] - self.prev_x[i]) / 3.0 + g * p.v[i];
            }
        }
        // A, and df/dx w with w = o (BDF2) or v0 (backward Euler).
        sys.counters.jacobians += 1;
        let p = &sys.particles;
        let w = if self.bdf2 { &self.offset } else { &p.v };
        sys.assemble_system(
            (sys.t, &p.x, &p.v),
            g,
            false,
            Some((w, &mut self.jxw)),
            &mut self.a,
            &self.lanes,
        );
        if self.bdf2 {
            // rhs = M (v0 - v_1) / 3 + g (f0 + df/dx o)
            for (((r, f), m), j) in self
                .rhs
                .iter_mut()
                .zip(&p.f)
                .zip(&self.memory)
                .zip(&self.jxw)
            {
                *r = m + g * (f + j);
            }
        } else {
            // rhs = h (f0 + h df/dx v0)
            for ((r, f), j) in self.rhs.iter_mut().zip(&p.f).zip(&self.jxw) {
                *r = h * (f + h * j);
            }
        }
        // The start: dv = z, the velocity change that stops the contacts' normal motion
        // (zero elsewhere). The first direction is the linearized step from there:
        // S A S delta = S (b - A z).
        self.dv.fill(Vec3::zeros());
        if !self.contacts.is_empty() {
            self.contacts
                .stop_normal_motion(&self.filter, &p.v, &mut self.dv);
            self.a.mul(&self.dv, &mut self.delta, &self.lanes);
            for (r, d) in self.rhs.iter_mut().zip(&self.delta) {
                *r -= d;
            }
        }
        let mut report = StepReport {
            substeps: 1,
            backward_euler: self.two_step && !self.bdf2,
            solve_contacts: self.contacts.len() as u32,
            ..StepReport::default()
        };
        let b = self.filtered_norm(&self.rhs, &p.pinned);
        // The first solve starts from the last step's velocity change (filtered): between
        // steps of a smooth motion it is most of the answer.
        let start = if self.has_warm {
            self.delta.copy_from_slice(&self.warm);
            self.filter.apply(&mut self.delta);
            Start::Given
        } else {
            Start::Zero
        };
        self.solve(settings.cg_tol, start, settings, &mut report)?;
        report.deriv_evals = 1;
        if settings.newton_max_iter <= 1 {
            for (d, e) in self.dv.iter_mut().zip(&self.delta) {
                *d += e;
            }
            if self.contacts.has_friction(sys) {
                // The reaction the linearized step needed: -R = b - A dv.
                self.a.mul(&self.delta, &mut self.x1, &self.lanes);
                for (r, d) in self.rhs.iter_mut().zip(&self.x1) {
                    *r -= d;
                }
            }
        } else {
            self.iterate(sys, h, b, settings, &mut report)?;
        }
        self.contacts.apply_friction(sys, &self.rhs, &mut self.dv);
        if self.two_step {
            self.prev_x.copy_from_slice(&sys.particles.x);
            self.prev_v.copy_from_slice(&sys.particles.v);
        }
        // The same arithmetic as `evaluate`, so the state is the iterate the residual judged
        // (with friction's change to the held particles' tangential velocity in dv).
        let p = &mut sys.particles;
        for (i, ((x, v), dv)) in p.x.iter_mut().zip(p.v.iter_mut()).zip(&self.dv).enumerate() {
            if p.pinned[i] {
                continue;
            }
            if self.bdf2 {
                *x += self.offset[i] + g * dv;
                *v += dv;
            } else {
                *v += dv;
                *x += h * *v;
            }
        }
        if self.two_step {
            self.left_x.copy_from_slice(&p.x);
            self.left_v.copy_from_slice(&p.v);
            self.history_h = h;
        }
        self.warm.copy_from_slice(&self.dv);
        self.has_warm = true;
        Ok(report)
    }

    /// Newton's iteration from dv = z along the linearized step's direction (already in
    /// `delta`): line search, acceptance test, a new direction at the iterate, until the
    /// residual is within tolerance, the iterate cap is reached, or the line search can make
    /// no more progress. The last two take the current iterate, which is the best found
    /// (every accepted point lowers the incremental potential, up to what rounding can
    /// tell), and mark the step.
    ///
    /// Acceptance: |S R| <= `newton_tol` * s + rounding. s = max(|b|, |g f| at the first
    /// iterate) is the step's impulse scale (a force that varies in time can make b
    /// vanish); the start iterate itself is accepted against max(|b|, |g f| there); the
    /// rounding term, 16 eps g max|Jx_ii| max|x_i| sqrt(n_free), is the residual that
    /// rounding x1 alone produces, so a system at rest in equilibrium is accepted instead of
    /// chasing round-off.
    fn iterate(
        &mut self,
        sys: &mut ParticleSystem,
        h: f64,
        b: f64,
        settings: &Settings,
        report: &mut StepReport,
    ) -> Result<(), StepError> {
        let g = if self.bdf2 { 2.0 * h / 3.0 } else { h };
        let rounding = self.rounding_residual(sys, g);
        let t1 = sys.t + h;
        // The start's residual replaces b in `rhs` (the first direction is already solved).
        let mut current = self.evaluate(sys, h, t1);
        report.deriv_evals += 1;
        if !current.is_finite() {
            return Err(StepError::NonFinite);
        }
        let mut scale = b;
        let start = current.r;
        let relative = |r: f64, scale: f64| if scale > 0.0 { r / scale } else { 0.0 };
        if current.r <= settings.newton_tol * b.max(current.hf) + rounding {
            // The start iterate (x0 + h v0, contacts stopped) already solves the step to
            // tolerance: a system at rest in equilibrium, or lying on a plane.
            report.newton_residual = relative(current.r, b.max(current.hf));
            return Ok(());
        }
        let mut accepted_any = false;
        // How far each correction's CG solve goes (inexact Newton): its relative residual
        // is the progress so far |R_k| / |R_0|, at most 0.1. (A lower bound at what acceptance
        // still asks, newton_tol s / |R_k| / 2, saved a fifth of the CG iterations on a
        // folding cloth but doubled the marked steps of a dragged cloth on a floor.)
        let forcing = |r: f64| (r / start).min(0.1);
        // The first direction was solved with the Jacobian at the step's start, not at the
        // start iterate: where it is no descent direction, one solved there replaces it.
        let mut stale = true;
        // With `Curvature::Exact`, the corrections use the exact curvature (see
        // `direction`): on a folding cloth, clamping the compressed springs' transverse
        // stiffness makes every Newton step too short (the residual fell by about 10 % an
        // iterate). Not while particles are held in resting contact: there the exact
        // directions were rejected by the line search at most steps (a dragged cloth on a
        // floor: 198 backtracks in 360 steps, against 2), and the clamped ones converge.
        let curvature_exact = settings.curvature == Curvature::Exact && self.contacts.is_empty();
        // Whether the last direction used the exact curvature: where it fails, the
        // clamped one (always a descent direction) is tried before giving up.
        let mut exact = false;
        loop {
            match self.line_search(sys, h, t1, &current, report) {
                Some(point) => current = point,
                None if stale && report.newton_iters < settings.newton_max_iter => {
                    stale = false;
                    exact = curvature_exact;
                    self.direction(sys, t1, g, forcing(current.r), exact, settings, report)?;
                    continue;
                }
                None if exact && report.newton_iters < settings.newton_max_iter => {
                    exact = false;
                    self.direction(sys, t1, g, forcing(current.r), false, settings, report)?;
                    continue;
                }
                None => {
                    report.converged = current.r <= settings.newton_tol * scale + rounding;
                    report.newton_residual = relative(current.r, scale);
                    return Ok(());
                }
            }
            stale = false;
            if !accepted_any {
                // The scale is fixed at the first accepted iterate.
                accepted_any = true;
                scale = scale.max(current.hf);
            }
            report.newton_residual = relative(current.r, scale);
            if current.r <= settings.newton_tol * scale + rounding {
                return Ok(());
            }
            if report.newton_iters >= settings.newton_max_iter {
                report.converged = false;
                return Ok(());
            }
            exact = curvature_exact;
            self.direction(sys, t1, g, forcing(current.r), exact, settings, report)?;
        }
    }

    /// The Newton direction at the current iterate: the solver Jacobians there, and the
    /// correction solved only as far as the iteration has come (inexact Newton: the forcing
    /// term |R_k| / |R_0|, at most 0.1, never below cg_tol).
    ///
    /// With `exact`, the matrix keeps the compressed springs' negative transverse
    /// stiffness: the true Hessian of the incremental potential (but for the damping's
    /// position derivative), under which Newton converges fast where the clamped one
    /// crawls (a folded cloth). It may be indefinite: CG stops at the first direction of
    /// non-positive curvature (Steihaug) with its iterate, which is still a descent
    /// direction; when that happens at once, the direction is solved with the clamped
    /// matrix instead.
    #[allow(clippy::too_many_arguments)]
    fn direction(
        &mut self,
        sys: &mut ParticleSystem,
        t1: f64,
        g: f64,
        forcing: f64,
        exact: bool,
        settings: &Settings,
        report: &mut StepReport,
    ) -> Result<(), StepError> {
        let forcing = forcing.max(settings.cg_tol);
        sys.counters.jacobians += 1;
        sys.assemble_system(
            (t1, &self.x1, &self.v1),
            g,
            exact,
            None,
            &mut self.a,
            &self.lanes,
        );
        self.solve(forcing, Start::Zero, settings, report)?;
        if exact && self.last.breakdown && self.last.iters == 0 {
            sys.counters.jacobians += 1;
            sys.assemble_system(
                (t1, &self.x1, &self.v1),
                g,
                false,
                None,
                &mut self.a,
                &self.lanes,
            );
            self.solve(forcing, Start::Zero, settings, report)?;
        }
        Ok(())
    }

    /// One linear solve S A S delta = S rhs by CG, counted as one Newton iterate. A solve
    /// that stops early leaves its last iterate, still a descent direction; one that has
    /// none (a breakdown at the first iteration) leaves the filtered residual scaled by the
    /// largest diagonal block, S rhs / max|A_ii|, whose slope -|S rhs|^2 / c is negative
    /// whatever the matrix.
    fn solve(
        &mut self,
        tol: f64,
        start: Start,
        settings: &Settings,
        report: &mut StepReport,
    ) -> Result<(), StepError> {
        let cg = self
            .cg
            .solve(
                &mut self.a,
                &self.rhs,
                &mut self.delta,
                start,
                &self.filter,
                tol,
                settings.cg_max_iter,
                &self.lanes,
            )
            .map_err(|CgError::NonFinite { .. }| StepError::NonFinite)?;
        if cg.breakdown && cg.iters == 0 && !cg.converged {
            let c = self.a.max_diagonal();
            for (d, r) in self.delta.iter_mut().zip(&self.rhs) {
                *d = r / c;
            }
            self.filter.apply(&mut self.delta);
        }
        report.newton_iters += 1;
        report.cg_iters += cg.iters;
        report.cg_residual = cg.residual;
        self.last = cg;
        Ok(())
    }
}
