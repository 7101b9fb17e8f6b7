//! The scene's constraints: each `[constraints.<name>]` table checked field by field and
//! built, and the set checked for redundancy and conflict at the initial state.

use super::check::{Check, SceneError};
use super::spec::{ConstraintSpec, FeedbackSpec};
use crate::sim::constraint::{
    Constraint, ConstraintError, Distance, Feedback, NamedConstraint, OnCircle, OnLine, OnPlane,
    Rods, ToPoint, MAX_COMPLIANCE,
};
use crate::sim::particles::Particles;
use crate::sim::system::ParticleSystem;
use std::collections::BTreeMap;

/// Appends the constraints of `specs` to `out` (a rod-linked chain's, so far) for these
/// `particles`; their names go into `taken`.
pub(super) fn add_constraints(
    c: &Check,
    specs: &BTreeMap<String, ConstraintSpec>,
    particles: &Particles,
    out: &mut Vec<NamedConstraint>,
    taken: &mut Vec<String>,
) -> Result<(), SceneError> {
    let n = particles.len();
    // A single-particle constraint on particle `i` of field `f`: it exists and is free.
    let free = |f: &str, i: u32| -> Result<usize, SceneError> {
        c.ids(f, &[i], n)?;
        if particles.pinned[i as usize] {
            return Err(c.err(
                f,
                format!("particle {i} is pinned: the constraint can never act"),
            ));
        }
        Ok(i as usize)
    };
    for (name, cs) in specs {
        let f = format!("constraints.{name}");
        c.name(&f, name, taken)?;
        let field = |s: &str| format!("{f}.{s}");
        let (constraint, alpha) = match cs {
            ConstraintSpec::OnLine {
                particle,
                point,
                direction,
                alpha,
            } => {
                free(&field("particle"), *particle)?;
                let point = c.vec(&field("point"), *point)?;
                let direction = c.unit(&field("direction"), *direction)?;
                (
                    Constraint::OnLine(OnLine::new(*particle, point, direction)),
                    *alpha,
                )
            }
            ConstraintSpec::OnPlane {
                particle,
                point,
                normal,
                alpha,
            } => {
                free(&field("particle"), *particle)?;
                let on = OnPlane {
                    particle: *particle,
                    point: c.vec(&field("point"), *point)?,
                    normal: c.unit(&field("normal"), *normal)?,
                };
                (Constraint::OnPlane(on), *alpha)
            }
            ConstraintSpec::OnCircle {
                particle,
                center,
                normal,
                radius,
                alpha,
            } => {
                let i = free(&field("particle"), *particle)?;
                let center = c.vec(&field("center"), *center)?;
                let normal = c.unit(&field("normal"), *normal)?;
                let radius = c.positive(&field("radius"), *radius)?;
                let d = particles.x[i] - center;
                if (d - normal * normal.dot(&d)).norm() < 1e-9 * radius {
                    return Err(c.err(
                        field("particle"),
                        format!("particle {i} starts on the circle's axis, where the direction to the wire is undefined"),
                    ));
                }
                let on = OnCircle {
                    particle: *particle,
                    center,
                    normal,
                    radius,
                };
                (Constraint::OnCircle(on), *alpha)
            }
            ConstraintSpec::Distance {
                particles: pair,
                length,
                alpha,
            } => {
                let length = rod(
                    c,
                    &field("particles"),
                    &field("length"),
                    particles,
                    *pair,
                    *length,
                )?;
                let rod = Distance {
                    particles: *pair,
                    length,
                };
                (Constraint::Distance(rod), *alpha)
            }
            ConstraintSpec::Rods {
                pairs,
                lengths,
                alpha,
            } => {
                if pairs.is_empty() {
                    return Err(c.err(field("pairs"), "must list at least one pair"));
                }
                if let Some(lengths) = lengths {
                    if lengths.len() != pairs.len() {
                        return Err(c.err(
                            field("lengths"),
                            format!("has {} lengths for {} pairs", lengths.len(), pairs.len()),
                        ));
                    }
                }
                let mut ls = Vec::with_capacity(pairs.len());
                for (k, pair) in pairs.iter().enumerate() {
                    let given = lengths.as_ref().map(|l| l[k]);
                    let pf = format!("{f}.pairs[{k}]");
                    ls.push(rod(
                        c,
                        &pf,
                        &format!("{f}.lengths[{k}]"),
                        particles,
                        *pair,
                        given,
                    )?);
                }
                let rods = Rods {
                    pairs: pairs.clone(),
                    lengths: ls,
                };
                (Constraint::Rods(rods), *alpha)
            }
            ConstraintSpec::ToPoint {
                particle,
                point,
                velocity,
                alpha,
            } => {
                let i = free(&field("particle"), *particle)?;
                let point = match point {
                    Some(p) => c.vec(&field("point"), *p)?,
                    None => particles.x[i],
                };
                let to = ToPoint {
                    particle: *particle,
                    point,
                    velocity: c.vec(&field("velocity"), *velocity)?,
                    since: 0.0,
                };
                (Constraint::ToPoint(to), *alpha)
            }
        };
        let alpha = c.stiffness(&field("alpha"), alpha, MAX_COMPLIANCE)?;
        out.push(NamedConstraint {
            name: name.clone(),
            constraint,
            alpha,
        });
    }
    Ok(())
}

/// A rod between the pair at field `f`: both particles exist, differ and are not both
/// pinned; its length (`given`, or the starting distance) is positive.
fn rod(
    c: &Check,
    f: &str,
    length_field: &str,
    particles: &Particles,
    [a, b]: [u32; 2],
    given: Option<f64>,
) -> Result<f64, SceneError> {
    let n = particles.len();
    for end in [a, b] {
        if end as usize >= n {
            return Err(c.err(
                f,
                format!("rod to missing particle {end} (the scene has {n})"),
            ));
        }
    }
    if a == b {
        return Err(c.err(f, format!("rod from particle {a} to itself")));
    }
    if particles.pinned[a as usize] && particles.pinned[b as usize] {
        return Err(c.err(
            f,
            format!("rod between two pinned particles ({a}, {b}) can never act"),
        ));
    }
    let start = (particles.x[a as usize] - particles.x[b as usize]).norm();
    if start < 1e-12 {
        return Err(c.err(
            f,
            format!("particles {a} and {b} start at the same point: the rod has no direction"),
        ));
    }
    match given {
        Some(l) => c.positive(length_field, l),
        None => Ok(start),
    }
}

/// The solve's scene-wide settings from `[run.constraints]`.
pub(super) fn feedback(c: &Check, spec: &Option<FeedbackSpec>) -> Result<Feedback, SceneError> {
    let mut fb = Feedback::default();
    let Some(spec) = spec else {
        return Ok(fb);
    };
    // The same ranges as the parameters constraints.ks, .kd, .tol, .max_iter.
    if let Some(ks) = spec.ks {
        fb.ks = c.stiffness("run.constraints.ks", ks, 1e8)?;
    }
    if let Some(kd) = spec.kd {
        fb.kd = c.stiffness("run.constraints.kd", kd, 1e4)?;
    }
    if let Some(tol) = spec.tol {
        c.finite("run.constraints.tol", tol)?;
        if !(1e-16..=0.1).contains(&tol) {
            return Err(c.err(
                "run.constraints.tol",
                format!("must be in [1e-16, 0.1], got {tol}"),
            ));
        }
        fb.tol = tol;
    }
    if let Some(it) = spec.max_iter {
        if !(1..=1_000_000).contains(&it) {
            return Err(c.err(
                "run.constraints.max_iter",
                format!("must be in [1, 1000000], got {it}"),
            ));
        }
        fb.max_iter = it;
    }
    // The same ranges as the parameters constraints.project_tol, .project_max_iter.
    if let Some(project) = spec.project {
        fb.project = project;
    }
    if let Some(tol) = spec.project_tol {
        c.finite("run.constraints.project_tol", tol)?;
        if !(1e-15..=0.1).contains(&tol) {
            return Err(c.err(
                "run.constraints.project_tol",
                format!("must be in [1e-15, 0.1], got {tol}"),
            ));
        }
        fb.project_tol = tol;
    }
    if let Some(it) = spec.project_max_iter {
        if !(1..=1000).contains(&it) {
            return Err(c.err(
                "run.constraints.project_max_iter",
                format!("must be in [1, 1000], got {it}"),
            ));
        }
        fb.project_max_iter = it;
    }
    Ok(fb)
}

/// Gives `system` its constraints, with the rank check's error as a scene error: on the
/// constraint when one is named, else on the table.
pub(super) fn attach(
    c: &Check,
    system: &mut ParticleSystem,
    list: Vec<NamedConstraint>,
    feedback: Feedback,
) -> Result<(), SceneError> {
    if list.is_empty() {
        return Ok(());
    }
    system.constraints_mut().feedback = feedback;
    system.set_constraints(list).map_err(|e| {
        let field = match &e {
            ConstraintError::Degenerate { name, .. } => format!("constraints.{name}"),
            ConstraintError::Redundant { names, .. }
            | ConstraintError::Conflicting { names, .. } => match names.as_slice() {
                [one] => format!("constraints.{one}"),
                _ => "constraints".to_string(),
            },
        };
        c.err(field, e.to_string())
    })
}
