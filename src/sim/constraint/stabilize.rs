//! The projection after the step ("post-stabilization"): the positions moved back onto the
//! hard constraints by Newton passes on C(x) = 0 in the mass metric, then the velocities
//! made tangent to them (C_dot = 0), as SHAKE and RATTLE do. Witkin's drift feedback alone
//! leaves an error of the integrator's order; this removes it, whatever the integrator.

use super::Constraints;
use crate::sim::Vec3;
use serde::Serialize;

/// The hard constraints' drift after a step, and what the projection did for it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Drift {
    /// The largest |C| of a hard row as the integrator left it (m).
    pub unprojected: f64,
    /// The largest |C| of a hard row after the projection (m): what the state holds.
    pub max: f64,
    /// The largest |C| of a hard row after the projection, relative to its length (a
    /// rod's length, a circle's radius, 1 m for a line, a plane or a target).
    pub relative: f64,
    /// Newton passes on the positions (0 when the step left them within tolerance, or the
    /// projection is off).
    pub passes: u32,
    /// Conjugate-gradient iterations of those passes and of the velocity projection.
    pub cg_iters: u32,
    /// Whether the projection ran, and stopped above its tolerance (its pass cap reached,
    /// or a solve that fell short): the step goes on with the state it reached.
    pub short: bool,
    /// Whether the projection moved the state.
    pub moved: bool,
}

/// How far the hard rows are from holding (see [`Constraints::violation`]).
#[derive(Clone, Copy, Debug, Default)]
struct Violation {
    max: f64,
    relative: f64,
    merit: f64,
}

/// Step fractions a projection pass tries, in turn, until one lowers the merit.
const FRACTIONS: [f64; 4] = [1.0, 0.5, 0.25, 0.125];

impl Constraints {
    /// Marks the rows the projection acts on (hard, alpha = 0, and able to move something)
    /// with their diagonal of J W J^T, at the rows as last evaluated.
    fn mark_hard(&mut self, inv_mass: &[f64]) {
        for (k, c) in self.list.iter().enumerate() {
            for r in self.starts[k]..self.starts[k + 1] {
                let w = self.rows[r].weight(inv_mass);
                self.hard[r] = c.alpha == 0.0 && w > 0.0 && w.is_finite();
                self.diag[r] = if self.hard[r] { w } else { 0.0 };
            }
        }
    }

    /// Over the hard rows as last evaluated: the largest |C|, the largest |C| / length, and
    /// the sum of (C / length)^2 (the merit a projection pass must lower). A row that is
    /// not finite makes all three NaN: it is the worst violation of all, not one for max
    /// to skip.
    fn violation(&self) -> Violation {
        let mut v = Violation::default();
        let mut finite = true;
        for ((row, &hard), &reach) in self.rows.iter().zip(&self.hard).zip(&self.reach) {
            if hard {
                let c = row.c.abs();
                finite &= c.is_finite();
                v.max = v.max.max(c);
                v.relative = v.relative.max(c / reach);
                v.merit += (c / reach) * (c / reach);
            }
        }
        if finite {
            v
        } else {
            Violation {
                max: f64::NAN,
                relative: f64::NAN,
                merit: f64::NAN,
            }
        }
    }

    /// The largest |C_dot| h / length over the hard rows as last evaluated: how far the
    /// velocities would carry the constraints off in a step of h, relative to their lengths.
    fn velocity_violation(&self, h: f64) -> f64 {
        self.rows
            .iter()
            .zip(&self.hard)
            .zip(&self.reach)
            .filter(|((_, &hard), _)| hard)
            .fold(0.0f64, |m, ((row, _), &reach)| {
                m.max(row.c_dot.abs() * h / reach)
            })
    }

    /// y_i += w_i sum_r J_ri lambda_r over the hard rows.
    fn move_along(&mut self, inv_mass: &[f64], y: &mut [Vec3]) {
        for &i in &self.touched {
            self.scratch[i as usize] = Vec3::zeros();
        }
        for (r, row) in self.rows.iter().enumerate() {
            if self.hard[r] {
                row.scatter(self.lambda[r], &mut self.scratch);
            }
        }
        for &i in &self.touched {
            let i = i as usize;
            y[i] += inv_mass[i] * self.scratch[i];
        }
    }

    /// b = -C (positions) or -C_dot (velocities) of the hard rows as last evaluated, and
    /// lambda = 0 to solve from.
    fn set_rhs(&mut self, velocities: bool) {
        for (r, row) in self.rows.iter().enumerate() {
            self.b[r] = match (self.hard[r], velocities) {
                (false, _) => 0.0,
                (true, false) => -row.c,
                (true, true) => -row.c_dot,
            };
            self.lambda[r] = 0.0;
        }
    }

    /// The drift of the hard constraints at (t, x, v), without projecting.
    pub fn drift(&mut self, t: f64, x: &[Vec3], v: &[Vec3], inv_mass: &[f64]) -> Drift {
        self.eval(t, x, v);
        self.mark_hard(inv_mass);
        let now = self.violation();
        Drift {
            unprojected: now.max,
            max: now.max,
            relative: now.relative,
            ..Drift::default()
        }
    }

    /// Projects the state at time `t`, after a step of `h` from the positions `x0`, onto
    /// the hard constraints:
    ///
    /// 1. positions, by Newton passes from x_1 = x: J W J^T d_lambda = -C(x_k),
    ///    x_{k+1} = x_k + W J^T d_lambda, with J at the
    ///    step's start x0 in the first pass (SHAKE's direction; if that pass cannot lower
    ///    the violation, the constraints turned too far in the step, and it is retaken with
    ///    J at x) and at x_k after it, until
    ///    every hard row has |C| at most `project_tol` times its length, or
    ///    `project_max_iter` passes. Each move also changes the velocity by dx / h, so that
    ///    x1 = x0 + h v1 still holds (SHAKE's velocity). A pass must lower the merit
    ///    sum (C / length)^2: if the full move does not, half of it is tried, and so on
    ///    three times; if none does, the pass is undone and the projection stops there
    ///    (short), so that it never leaves the constraints worse than it found them. A pass
    ///    whose solve falls short of its tolerance (CG's cap or a breakdown: J W J^T is
    ///    singular on a redundant set, a cloth of hard rods with shear links) is not
    ///    taken, and the projection stops there (short);
    /// 2. velocities, once, at the projected positions: J W J^T mu = -C_dot,
    ///    v += W J^T mu, so that C_dot = 0 (for a moving target, the particle moves with
    ///    it), unless |C_dot| h is already within the tolerance.
    ///
    /// Why SHAKE's direction and velocity: on a bead going round its wire at speed u, a
    /// symplectic Euler step ends inside the circle by about h^2 u^2 / 2r; moved back
    /// along the radius at the step's end (and its velocity made tangent there), the bead
    /// is put a little ahead of where it should be and gains speed by a factor
    /// 1 + (h u / r)^2 / 2 a step, explicit Euler's growth; moved along the radius at the
    /// step's start, with the velocity that reaches the corrected point, it keeps its
    /// speed to fourth order: for symplectic Euler this is the RATTLE scheme, which is
    /// symplectic, so the energy stays bounded.
    ///
    /// Each pass is the mass-weighted least change that meets the linearized constraints,
    /// so pinned particles never move and the velocity projection only removes kinetic
    /// energy. Compliant rows (alpha > 0) are springs and are left alone. The multipliers
    /// and constraint force of the dynamics' last solve are kept (the solve's warm start).
    /// Nothing is allocated.
    pub fn stabilize(
        &mut self,
        t: f64,
        h: f64,
        x0: &[Vec3],
        x: &mut [Vec3],
        v: &mut [Vec3],
        inv_mass: &[f64],
    ) -> Drift {
        let mut drift = self.drift(t, x, v, inv_mass);
        let fb = self.feedback;
        let tol = fb.project_tol;
        if drift.relative <= tol && self.velocity_violation(h) <= tol {
            return drift;
        }
        self.held.copy_from_slice(&self.lambda);
        let mut now = self.violation();
        let mut short = false;
        let mut solved = true;
        let mut from_start = true;
        // A state that is not finite is left to the guard.
        while now.relative > tol && now.relative.is_finite() {
            if drift.passes >= fb.project_max_iter {
                short = true;
                break;
            }
            self.set_rhs(false);
            if from_start {
                // The first pass moves along the gradients at the step's start.
                self.eval(t, x0, v);
                self.mark_hard(inv_mass);
                for (b, &hard) in self.b.iter_mut().zip(&self.hard) {
                    if !hard {
                        *b = 0.0;
                    }
                }
            }
            let outcome = self.solve(inv_mass);
            drift.cg_iters += outcome.iters;
            if outcome.breakdown || outcome.unconverged {
                // Not a Newton step: its multipliers may be anything along J W J^T's
                // smallest directions (a redundant set), so it is not taken, nor is the
                // velocity projection, whose solve has the same matrix.
                solved = false;
                break;
            }
            for &i in &self.touched {
                let i = i as usize;
                self.base[i] = x[i];
                self.step[i] = Vec3::zeros();
            }
            let mut step = std::mem::take(&mut self.step);
            self.move_along(inv_mass, &mut step);
            self.step = step;
            drift.passes += 1;
            let mut better = None;
            for fraction in FRACTIONS {
                for &i in &self.touched {
                    let i = i as usize;
                    x[i] = self.base[i] + fraction * self.step[i];
                }
                self.eval(t, x, v);
                self.mark_hard(inv_mass);
                let trial = self.violation();
                if trial.merit < now.merit {
                    better = Some((fraction, trial));
                    break;
                }
            }
            let Some((fraction, trial)) = better else {
                for &i in &self.touched {
                    let i = i as usize;
                    x[i] = self.base[i];
                }
                if std::mem::take(&mut from_start) {
                    // The constraints turned too far in the step for the start's
                    // gradients: on with the current ones.
                    self.eval(t, x, v);
                    self.mark_hard(inv_mass);
                    continue;
                }
                short = true;
                break;
            };
            from_start = false;
            for &i in &self.touched {
                let i = i as usize;
                v[i] += (fraction / h) * self.step[i];
            }
            now = trial;
            drift.moved = true;
        }
        // The rows at the state reached, for the velocities' projection.
        self.eval(t, x, v);
        self.mark_hard(inv_mass);
        drift.max = now.max;
        drift.relative = now.relative;
        short |= !solved || now.relative.is_nan() || now.relative > tol;
        if solved && now.relative.is_finite() && self.velocity_violation(h) > tol {
            self.set_rhs(true);
            let outcome = self.solve(inv_mass);
            drift.cg_iters += outcome.iters;
            if outcome.breakdown || outcome.unconverged {
                short = true;
            } else {
                self.move_along(inv_mass, v);
                drift.moved = true;
            }
        }
        drift.short = short;
        self.lambda.copy_from_slice(&self.held);
        drift
    }
}
