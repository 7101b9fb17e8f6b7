//! The check a constraint set must pass when a scene is built: J W J^T at the initial
//! state has full rank on the hard rows, or the set is redundant (consistent but
//! dependent) or conflicting (no state meets it), named by its constraints.

use super::{NamedConstraint, Row};
use crate::sim::Vec3;
use nalgebra::{DMatrix, SymmetricEigen};

/// Most hard rows checked by an eigendecomposition of the dense J W J^T; above it the
/// check is structural (more than three single-particle rows on one particle) and a
/// singular set shows at run time as a CG breakdown, reported in the step.
pub const DENSE_RANK_MAX: usize = 600;

/// An eigenvalue of J W J^T at or below this fraction of the largest is a null direction.
const RANK_TOL: f64 = 1e-10;
/// A null direction z with |z . C| above this (m) is one no state can meet.
const CONFLICT_TOL: f64 = 1e-9;
/// A row takes part in a null direction when its entry there is at least this.
const PART: f64 = 1e-3;

/// Why a constraint set cannot be solved.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ConstraintError {
    /// Dependent rows that the state can meet: J W J^T is singular, the multipliers are
    /// not unique.
    #[error("redundant constraints {names:?}: {detail}")]
    Redundant { names: Vec<String>, detail: String },
    /// Dependent rows the state does not meet in a way no motion can mend.
    #[error("conflicting constraints {names:?}: {detail}")]
    Conflicting { names: Vec<String>, detail: String },
    /// A constraint whose rows cannot be evaluated or cannot act at the initial state.
    #[error("constraint '{name}': {detail}")]
    Degenerate { name: String, detail: String },
}

/// Checks the hard constraints of `list` at the state (t, x) with inverse masses
/// `inv_mass`.
pub fn check_rank(
    list: &[NamedConstraint],
    t: f64,
    x: &[Vec3],
    inv_mass: &[f64],
) -> Result<(), ConstraintError> {
    let v = vec![Vec3::zeros(); x.len()];
    // (owner index, row) for every hard row.
    let mut rows: Vec<(usize, Row)> = Vec::new();
    for (k, c) in list.iter().enumerate() {
        let mut own = vec![Row::zero(); c.constraint.rows()];
        c.constraint.eval(t, x, &v, &mut own);
        for row in own {
            let finite =
                row.c.is_finite() && row.entries().all(|(_, j)| j.iter().all(|e| e.is_finite()));
            if !finite {
                return Err(ConstraintError::Degenerate {
                    name: c.name.clone(),
                    detail: "its gradient is undefined at the initial state".into(),
                });
            }
            if c.alpha > 0.0 {
                continue;
            }
            if row.weight(inv_mass) == 0.0 {
                return Err(ConstraintError::Degenerate {
                    name: c.name.clone(),
                    detail: "it acts only on pinned particles and can never act".into(),
                });
            }
            rows.push((k, row));
        }
    }
    if rows.len() > DENSE_RANK_MAX {
        return structural(list, &rows);
    }
    let m = rows.len();
    let mut a = DMatrix::<f64>::zeros(m, m);
    for r in 0..m {
        for s in r..m {
            let mut sum = 0.0;
            for (i, ji) in rows[r].1.entries() {
                for (k, jk) in rows[s].1.entries() {
                    if i == k {
                        sum += inv_mass[i] * ji.dot(jk);
                    }
                }
            }
            a[(r, s)] = sum;
            a[(s, r)] = sum;
        }
    }
    if m == 0 {
        return Ok(());
    }
    let eigen = SymmetricEigen::new(a);
    let largest = eigen
        .eigenvalues
        .iter()
        .fold(0.0f64, |a, &e| a.max(e.abs()));
    let mut worst: Option<(bool, Vec<String>, f64)> = None;
    for (e, &value) in eigen.eigenvalues.iter().enumerate() {
        if value > RANK_TOL * largest {
            continue;
        }
        let z = eigen.eigenvectors.column(e);
        let mut names: Vec<String> = Vec::new();
        for (r, (k, _)) in rows.iter().enumerate() {
            if z[r].abs() >= PART && !names.contains(&list[*k].name) {
                names.push(list[*k].name.clone());
            }
        }
        let gap: f64 = rows
            .iter()
            .enumerate()
            .map(|(r, (_, row))| z[r] * row.c)
            .sum();
        let conflict = gap.abs() > CONFLICT_TOL;
        // A conflict is the worse finding: report it over a redundancy.
        if worst.as_ref().is_none_or(|(c, _, _)| conflict && !c) {
            worst = Some((conflict, names, gap));
        }
    }
    match worst {
        None => Ok(()),
        Some((true, names, gap)) => Err(ConstraintError::Conflicting {
            names,
            detail: format!(
                "their rows are dependent and the initial state misses them by {:.3e} m \
                 along the dependent direction: no state meets them all",
                gap.abs()
            ),
        }),
        Some((false, names, _)) => Err(ConstraintError::Redundant {
            names,
            detail: "their rows are dependent (J W J^T is singular at the initial state): \
                     remove one"
                .into(),
        }),
    }
}

/// The check for large sets: a particle with more than three single-particle rows has
/// dependent rows whatever the state.
fn structural(list: &[NamedConstraint], rows: &[(usize, Row)]) -> Result<(), ConstraintError> {
    let mut per: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (k, row) in rows {
        if row.len == 1 {
            per.entry(row.ids[0] as usize).or_default().push(*k);
        }
    }
    for (i, owners) in per {
        if owners.len() > 3 {
            let mut names: Vec<String> = owners.iter().map(|&k| list[k].name.clone()).collect();
            names.dedup();
            return Err(ConstraintError::Redundant {
                names,
                detail: format!(
                    "{} rows hold particle {i}, which has three degrees of freedom",
                    owners.len()
                ),
            });
        }
    }
    Ok(())
}
