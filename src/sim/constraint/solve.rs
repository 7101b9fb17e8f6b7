//! Witkin's constraint force: solve J W J^T lambda = -J_dot q_dot - J W Q - ks C - kd C_dot
//! by conjugate gradient and add Q_hat = J^T lambda to the force accumulators, inside
//! derivEval, after the applied forces and before the gather.

use super::{Constraint, Feedback, NamedConstraint, Row};
use crate::sim::sparse::BlockSparse;
use crate::sim::Vec3;
use serde::Serialize;

/// `p^T A p` at or below this fraction of `|p|^2 max diag(A)` is a breakdown: the direction
/// lies (to rounding) in the null space of J W J^T, which a redundant or conflicting set
/// has. CG stops there instead of dividing by it.
const BREAKDOWN: f64 = 1e-13;

/// What the constraint solves did since the counters were last taken.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SolveStats {
    /// Solves (one per derivEval).
    pub solves: u32,
    /// CG iterations, summed.
    pub iters: u32,
    /// The largest final relative residual.
    pub residual: f64,
    /// Solves that stopped at a breakdown (p^T A p <= tiny: a singular J W J^T).
    pub breakdowns: u32,
    /// Solves that reached the iteration cap above tolerance.
    pub unconverged: u32,
}

impl SolveStats {
    /// Whether some solve fell short: the step used a constraint force that does not
    /// meet the tolerance.
    pub fn degraded(&self) -> bool {
        self.breakdowns > 0 || self.unconverged > 0
    }
}

/// A system's constraints with the solver's workspace, all allocated when built: solving
/// allocates nothing. Empty (and never visited by derivEval) when a scene declares none.
#[derive(Clone, Debug, Default)]
pub struct Constraints {
    pub(super) list: Vec<NamedConstraint>,
    /// The first row of each constraint, and the total at the end.
    pub(super) starts: Vec<usize>,
    pub(super) rows: Vec<Row>,
    /// Per row: solved for (hard, alpha = 0, and able to act), or not.
    pub(super) hard: Vec<bool>,
    pub(super) lambda: Vec<f64>,
    pub(super) b: Vec<f64>,
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    pub(super) diag: Vec<f64>,
    /// Per particle: J^T y during CG.
    pub(super) scratch: Vec<Vec3>,
    /// Per particle: the constraint force of the last solve (zero off `touched`).
    pub(super) force: Vec<Vec3>,
    /// The distinct particles any constraint touches.
    pub(super) touched: Vec<u32>,
    /// Per row: the length its violation is measured against (a rod's length, a circle's
    /// radius, 1 m for a line, a plane or a target), for the projection's tolerance and the
    /// drift relative to the scene.
    pub(super) reach: Vec<f64>,
    /// The dynamics' multipliers, kept while the projection solves with `lambda`.
    pub(super) held: Vec<f64>,
    /// Per particle: the positions a projection pass starts from, and its move.
    pub(super) base: Vec<Vec3>,
    pub(super) step: Vec<Vec3>,
    pub feedback: Feedback,
    stats: SolveStats,
}

/// What one CG solve of J W J^T lambda = b did.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Outcome {
    pub iters: u32,
    pub residual: f64,
    pub breakdown: bool,
    pub unconverged: bool,
}

/// The length row violations of `c` are measured against: its own length where it has one.
fn reach_of(c: &NamedConstraint, row_in_constraint: usize) -> f64 {
    match &c.constraint {
        Constraint::Rods(r) => r.lengths[row_in_constraint],
        Constraint::Distance(d) => d.length,
        Constraint::OnCircle(k) => k.radius,
        Constraint::OnLine(_) | Constraint::OnPlane(_) | Constraint::ToPoint(_) => 1.0,
    }
}

impl Constraints {
    /// The constraints of a system of `n` particles (indices already checked).
    pub fn new(list: Vec<NamedConstraint>, n: usize) -> Self {
        if list.is_empty() {
            return Constraints::default();
        }
        let mut starts = Vec::with_capacity(list.len() + 1);
        let mut m = 0;
        for c in &list {
            starts.push(m);
            m += c.constraint.rows();
        }
        starts.push(m);
        let mut seen = vec![false; n];
        let mut touched = Vec::new();
        for c in &list {
            for i in c.constraint.particles() {
                if !std::mem::replace(&mut seen[i as usize], true) {
                    touched.push(i);
                }
            }
        }
        touched.sort_unstable();
        let mut constraints = Constraints {
            list,
            starts,
            rows: vec![Row::zero(); m],
            hard: vec![false; m],
            lambda: vec![0.0; m],
            b: vec![0.0; m],
            r: vec![0.0; m],
            z: vec![0.0; m],
            p: vec![0.0; m],
            q: vec![0.0; m],
            diag: vec![0.0; m],
            scratch: vec![Vec3::zeros(); n],
            force: vec![Vec3::zeros(); n],
            touched,
            reach: vec![1.0; m],
            held: vec![0.0; m],
            base: vec![Vec3::zeros(); n],
            step: vec![Vec3::zeros(); n],
            feedback: Feedback::default(),
            stats: SolveStats::default(),
        };
        constraints.measure_reach();
        constraints
    }

    /// Fills [`Constraints::reach`] from the constraints' lengths and radii.
    pub(super) fn measure_reach(&mut self) {
        for (k, c) in self.list.iter().enumerate() {
            for (j, r) in (self.starts[k]..self.starts[k + 1]).enumerate() {
                self.reach[r] = reach_of(c, j);
            }
        }
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    /// The constraint objects, in order.
    pub fn list(&self) -> &[NamedConstraint] {
        &self.list
    }

    pub fn get(&self, name: &str) -> Option<&NamedConstraint> {
        self.list.iter().find(|c| c.name == name)
    }

    /// Scalar rows in all.
    pub fn rows(&self) -> usize {
        self.rows.len()
    }

    /// The rows as last evaluated.
    pub fn last_rows(&self) -> &[Row] {
        &self.rows
    }

    /// The multipliers of the constraint named `name` from the last solve (for a
    /// compliant one, -C / alpha): its force is J^T lambda.
    pub fn lambda(&self, name: &str) -> Option<&[f64]> {
        let k = self.list.iter().position(|c| c.name == name)?;
        Some(&self.lambda[self.starts[k]..self.starts[k + 1]])
    }

    /// The constraint force Q_hat on every particle from the last solve.
    pub fn force(&self) -> &[Vec3] {
        &self.force
    }

    /// |Q_hat| over all particles from the last solve.
    pub fn force_norm(&self) -> f64 {
        self.touched
            .iter()
            .map(|&i| self.force[i as usize].norm_squared())
            .sum::<f64>()
            .sqrt()
    }

    /// Whether some constraint moves on its own (and so does work).
    pub fn has_moving(&self) -> bool {
        self.list.iter().any(|c| c.constraint.is_moving())
    }

    /// The work the moving constraints do over a step of `h`: for each moving `to_point`,
    /// the force it holds its particle with (the last solve's multipliers, J = I) times the
    /// target's displacement, lambda . velocity h. That is all the work a constraint force
    /// does from outside: on a fixed constraint it does none (Q_hat . q_dot = lambda . C_dot
    /// = 0 on the constraint), and what it does off it (the drift feedback's) is drift.
    pub fn target_work(&self, h: f64) -> f64 {
        let mut work = 0.0;
        for (k, c) in self.list.iter().enumerate() {
            if let Constraint::ToPoint(target) = &c.constraint {
                let l = &self.lambda[self.starts[k]..self.starts[k + 1]];
                work += Vec3::new(l[0], l[1], l[2]).dot(&target.velocity) * h;
            }
        }
        work
    }

    /// The clock jumps from `from` to `to` (a reset, a restored state): moving targets keep
    /// where they are now and move on from there at the new time.
    pub fn retime(&mut self, from: f64, to: f64) {
        for c in &mut self.list {
            if let super::Constraint::ToPoint(k) = &mut c.constraint {
                k.point = k.target(from);
                k.since = to;
            }
        }
    }

    /// The solves' counters since the last call, which resets them.
    pub fn take_stats(&mut self) -> SolveStats {
        std::mem::take(&mut self.stats)
    }

    /// Evaluates every row at (t, x, v).
    pub fn eval(&mut self, t: f64, x: &[Vec3], v: &[Vec3]) {
        for (k, c) in self.list.iter().enumerate() {
            let rows = &mut self.rows[self.starts[k]..self.starts[k + 1]];
            c.constraint.eval(t, x, v, rows);
        }
    }

    /// derivEval's constraint pass at (t, x, v), with `f` holding the applied forces Q:
    /// adds the compliant constraints' forces -J^T C / alpha, then solves for the hard
    /// constraints' lambda against the total and adds J^T lambda. `f` ends holding
    /// Q + Q_hat; [`Constraints::force`] holds Q_hat.
    pub fn apply(&mut self, t: f64, x: &[Vec3], v: &[Vec3], inv_mass: &[f64], f: &mut [Vec3]) {
        self.eval(t, x, v);
        for &i in &self.touched {
            self.force[i as usize] = Vec3::zeros();
        }
        let mut any_hard = false;
        for (k, c) in self.list.iter().enumerate() {
            for r in self.starts[k]..self.starts[k + 1] {
                let row = &self.rows[r];
                let w = row.weight(inv_mass);
                if c.alpha > 0.0 {
                    self.hard[r] = false;
                    self.diag[r] = 0.0;
                    self.lambda[r] = -row.c / c.alpha;
                    row.scatter(self.lambda[r], &mut self.force);
                } else {
                    // A row on pinned particles alone cannot act: it is left out, not
                    // divided by (scenes refuse it; a parameter change cannot make one).
                    self.hard[r] = w > 0.0;
                    self.diag[r] = w;
                    any_hard |= self.hard[r];
                    if !self.hard[r] {
                        self.lambda[r] = 0.0;
                    }
                }
            }
        }
        for &i in &self.touched {
            f[i as usize] += self.force[i as usize];
        }
        if !any_hard {
            return;
        }
        let fb = self.feedback;
        for (r, row) in self.rows.iter().enumerate() {
            self.b[r] = if self.hard[r] {
                let jwq: f64 = row.entries().map(|(i, j)| inv_mass[i] * j.dot(&f[i])).sum();
                -row.jdot_qdot - jwq - fb.ks * row.c - fb.kd * row.c_dot
            } else {
                0.0
            };
        }
        let outcome = self.solve(inv_mass);
        self.stats.solves += 1;
        self.stats.iters += outcome.iters;
        self.stats.residual = self.stats.residual.max(outcome.residual);
        self.stats.breakdowns += u32::from(outcome.breakdown);
        self.stats.unconverged += u32::from(outcome.unconverged);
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
            f[i] += self.scratch[i];
            self.force[i] += self.scratch[i];
        }
    }

    /// Adds the implicit solve's approximation of the constraint forces' derivatives at
    /// (t, x, v) to the diagonal blocks of `jx` and `jv`, row by row on each free particle
    /// i a row touches:
    /// - hard rows: the drift feedback's -ks M_c and -kd M_c, M_c = J^T (J W J^T)^-1 J
    ///   replaced by its row-by-row (Jacobi) part J_i^T J_i / (J W J^T)_rr;
    /// - compliant rows: the penalty's -J_i^T J_i / alpha.
    ///
    /// Exact for a particle's own rows when their gradients are orthogonal (a line, a
    /// circle, a target), the diagonal blocks only for rods. Symmetric negative
    /// semidefinite, so the implicit matrix stays positive definite. What it leaves out
    /// (the cross blocks of rods, the projection of the applied forces' derivatives, the
    /// derivative of J itself and of J_dot q_dot) only slows Newton: its residual uses the
    /// constraint force itself.
    pub fn feedback_blocks(
        &self,
        t: f64,
        x: &[Vec3],
        v: &[Vec3],
        inv_mass: &[f64],
        jx: &mut BlockSparse,
        jv: &mut BlockSparse,
    ) {
        let fb = self.feedback;
        let mut rows = [Row::zero(); 3];
        for c in &self.list {
            let k = c.constraint.group_rows();
            for g in 0..c.constraint.groups() {
                c.constraint.eval_group(g, t, x, v, &mut rows[..k]);
                for row in &rows[..k] {
                    let w = row.weight(inv_mass);
                    if !(w > 0.0 && w.is_finite()) {
                        continue;
                    }
                    for (i, j) in row.entries().filter(|(i, _)| inv_mass[*i] > 0.0) {
                        let b = j * j.transpose();
                        if c.alpha > 0.0 {
                            jx.diag[i] -= b / c.alpha;
                        } else {
                            jx.diag[i] -= (fb.ks / w) * b;
                            jv.diag[i] -= (fb.kd / w) * b;
                        }
                    }
                }
            }
        }
    }

    /// out = J W J^T y over the hard rows (zero on the others).
    fn mul(&mut self, inv_mass: &[f64], which: Vector) {
        for &i in &self.touched {
            self.scratch[i as usize] = Vec3::zeros();
        }
        let y = match which {
            Vector::Lambda => &self.lambda,
            Vector::P => &self.p,
        };
        for (r, row) in self.rows.iter().enumerate() {
            if self.hard[r] {
                row.scatter(y[r], &mut self.scratch);
            }
        }
        for &i in &self.touched {
            self.scratch[i as usize] *= inv_mass[i as usize];
        }
        for (r, row) in self.rows.iter().enumerate() {
            self.q[r] = if self.hard[r] {
                row.dot(&self.scratch)
            } else {
                0.0
            };
        }
    }

    /// Jacobi-preconditioned CG for the hard rows' lambda in J W J^T lambda = b (`b`,
    /// `hard` and `diag` set by the caller), warm-started from `lambda` as it is. Never
    /// divides by a vanishing p^T A p: it stops there and says so, keeping the iterate it
    /// has.
    pub(super) fn solve(&mut self, inv_mass: &[f64]) -> Outcome {
        let fb = self.feedback;
        let mut outcome = Outcome::default();
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let b_norm = dot(&self.b, &self.b).sqrt();
        if b_norm == 0.0 {
            for (l, &h) in self.lambda.iter_mut().zip(&self.hard) {
                if h {
                    *l = 0.0;
                }
            }
            return outcome;
        }
        if !self.lambda.iter().all(|l| l.is_finite()) {
            self.lambda.fill(0.0);
        }
        let d_max = self.diag.iter().fold(0.0f64, |a, &d| a.max(d));
        self.mul(inv_mass, Vector::Lambda);
        for r in 0..self.rows.len() {
            self.r[r] = if self.hard[r] {
                self.b[r] - self.q[r]
            } else {
                0.0
            };
            self.z[r] = if self.hard[r] {
                self.r[r] / self.diag[r]
            } else {
                0.0
            };
            self.p[r] = self.z[r];
        }
        let mut rz = dot(&self.r, &self.z);
        let mut r_norm = dot(&self.r, &self.r).sqrt();
        let mut iters = 0;
        let mut converged = r_norm <= fb.tol * b_norm;
        while !converged && iters < fb.max_iter {
            self.mul(inv_mass, Vector::P);
            let pap = dot(&self.p, &self.q);
            let pp = dot(&self.p, &self.p);
            // NaN fails the comparisons too.
            let healthy = pap > BREAKDOWN * pp * d_max && rz > 0.0;
            if !healthy {
                outcome.breakdown = true;
                break;
            }
            iters += 1;
            let a = rz / pap;
            for r in 0..self.rows.len() {
                self.lambda[r] += a * self.p[r];
                self.r[r] -= a * self.q[r];
            }
            r_norm = dot(&self.r, &self.r).sqrt();
            converged = r_norm <= fb.tol * b_norm;
            if converged {
                break;
            }
            for r in 0..self.rows.len() {
                self.z[r] = if self.hard[r] {
                    self.r[r] / self.diag[r]
                } else {
                    0.0
                };
            }
            let rz_next = dot(&self.r, &self.z);
            let beta = rz_next / rz;
            rz = rz_next;
            for r in 0..self.rows.len() {
                self.p[r] = self.z[r] + beta * self.p[r];
            }
        }
        outcome.iters = iters;
        outcome.residual = r_norm / b_norm;
        outcome.unconverged = !converged && iters >= fb.max_iter;
        outcome
    }
}

/// Which vector [`Constraints::mul`] multiplies.
#[derive(Clone, Copy)]
enum Vector {
    Lambda,
    P,
}
