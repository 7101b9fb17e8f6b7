//! XPBD's constraint projection: one Gauss-Seidel pass over the constraints' groups,
//! moving positions by d_lambda = (-C - alpha_tilde lambda) / (grad C W grad C^T + alpha_tilde).

use super::Constraints;
use crate::sim::Vec3;

impl Constraints {
    /// One Gauss-Seidel pass at time `t` over every group of rows, with the multipliers
    /// started at zero (one pass per substep, as in "small steps" XPBD): each row takes
    ///
    ///   d_lambda = (-C - alpha_tilde lambda) / (sum_i w_i |grad_i C|^2 + alpha_tilde),
    ///   x_i += w_i grad_i C d_lambda,   alpha_tilde = alpha / h^2,
    ///
    /// with C and its gradient evaluated at the positions the pass has reached (the rows of
    /// one group, a line's or a circle's or a target's, have orthogonal gradients on one
    /// particle, so moving along one leaves the others' C as it was). Afterwards
    /// [`Constraints::lambda`] and [`Constraints::force`] hold lambda / h^2 and
    /// J^T lambda / h^2, the force the projection stands for. `v` only fills the rows'
    /// velocity terms, which the projection does not use.
    pub fn project(&mut self, t: f64, x: &mut [Vec3], v: &[Vec3], inv_mass: &[f64], h: f64) {
        let h2 = h * h;
        for &i in &self.touched {
            self.force[i as usize] = Vec3::zeros();
        }
        for (k, c) in self.list.iter().enumerate() {
            let alpha_tilde = c.alpha / h2;
            if let super::Constraint::Rods(rods) = &c.constraint {
                // A cloth's or a rope's thousands of rods: the same projection without the
                // general row (C = |x_a - x_b| - L, gradient u and -u).
                let lambda = &mut self.lambda[self.starts[k]..self.starts[k + 1]];
                for ((&[a, b], &length), l) in rods.pairs.iter().zip(&rods.lengths).zip(lambda) {
                    let (a, b) = (a as usize, b as usize);
                    let d = x[a] - x[b];
                    let len = d.norm();
                    let (wa, wb) = (inv_mass[a], inv_mass[b]);
                    let denominator = wa + wb + alpha_tilde;
                    if !(len > 0.0 && denominator > 0.0 && denominator.is_finite()) {
                        *l = 0.0;
                        continue;
                    }
                    let u = d / len;
                    let d_lambda = (length - len) / denominator;
                    *l = d_lambda;
                    x[a] += (wa * d_lambda) * u;
                    x[b] -= (wb * d_lambda) * u;
                    let f = (d_lambda / h2) * u;
                    self.force[a] += f;
                    self.force[b] -= f;
                }
                continue;
            }
            let per = c.constraint.group_rows();
            for g in 0..c.constraint.groups() {
                let first = self.starts[k] + g * per;
                let rows = &mut self.rows[first..first + per];
                c.constraint.eval_group(g, t, x, v, rows);
                for (r, row) in rows.iter().enumerate() {
                    let w = row.weight(inv_mass);
                    let denominator = w + alpha_tilde;
                    // Rows on pinned particles alone cannot move anything.
                    if denominator <= 0.0 || !denominator.is_finite() || !row.c.is_finite() {
                        self.lambda[first + r] = 0.0;
                        continue;
                    }
                    let d_lambda = -row.c / denominator;
                    self.lambda[first + r] = d_lambda;
                    for (i, j) in row.entries() {
                        x[i] += inv_mass[i] * d_lambda * j;
                        self.force[i] += (d_lambda / h2) * j;
                    }
                }
            }
        }
        for l in &mut self.lambda {
            *l /= h2;
        }
    }
}
