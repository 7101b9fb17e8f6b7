//! The scene's named objects: its force objects and its colliders.

use super::check::{Check, SceneError};
use super::spec::{ColliderSpec, ForceSpec};
use crate::sim::collide::Plane;
use crate::sim::force::{
    ConstantForce, Drag, Force, Gravity, MouseSpring, Penalty, PenaltyShape, Radial, Springs, Wind,
    MAX_MOUSE_STIFFNESS, MAX_STIFFNESS,
};
use crate::sim::particles::Particles;
use crate::sim::system::{NamedForce, NamedPlane};
use std::collections::BTreeMap;

/// Most springs a scene may hold.
pub const MAX_SPRINGS: usize = 4_000_000;

/// Appends the force objects of `specs` to `forces` (the generated springs, so far) for
/// these `particles`; their names go into `taken`.
pub(super) fn add_forces(
    c: &Check,
    specs: &BTreeMap<String, ForceSpec>,
    particles: &Particles,
    forces: &mut Vec<NamedForce>,
    taken: &mut Vec<String>,
) -> Result<(), SceneError> {
    let n = particles.len();
    let mut springs_total: usize = forces.iter().map(|f| f.force.edges().len()).sum();
    for (name, fs) in specs {
        let f = format!("forces.{name}");
        c.name(&f, name, taken)?;
        let force = match fs {
            ForceSpec::Gravity { g } => Force::Gravity(Gravity {
                g: c.vec(&format!("{f}.g"), *g)?,
            }),
            ForceSpec::Drag { kd, particles: ids } => Force::Drag(Drag {
                kd: c.non_negative(&format!("{f}.kd"), *kd)?,
                targets: c.targets(&format!("{f}.particles"), ids, n)?,
            }),
            ForceSpec::Springs {
                ks,
                kd,
                pairs,
                rest,
            } => {
                let ks = c.stiffness(&format!("{f}.ks"), *ks, MAX_STIFFNESS)?;
                let kd = c.non_negative(&format!("{f}.kd"), *kd)?;
                if pairs.is_empty() {
                    return Err(c.err(format!("{f}.pairs"), "must list at least one pair"));
                }
                springs_total = springs_total.saturating_add(pairs.len());
                if springs_total > MAX_SPRINGS {
                    return Err(c.err(
                        format!("{f}.pairs"),
                        format!("more than the limit of {MAX_SPRINGS} springs"),
                    ));
                }
                if let Some(rest) = rest {
                    if rest.len() != pairs.len() {
                        return Err(c.err(
                            format!("{f}.rest"),
                            format!("has {} lengths for {} pairs", rest.len(), pairs.len()),
                        ));
                    }
                }
                let p = particles;
                let mut lengths = Vec::with_capacity(pairs.len());
                for (k, &[a, b]) in pairs.iter().enumerate() {
                    let pf = format!("{f}.pairs[{k}]");
                    for end in [a, b] {
                        if end as usize >= n {
                            return Err(c.err(
                                &pf,
                                format!("spring to missing particle {end} (the scene has {n})"),
                            ));
                        }
                    }
                    if a == b {
                        return Err(c.err(&pf, format!("spring from particle {a} to itself")));
                    }
                    if p.pinned[a as usize] && p.pinned[b as usize] {
                        return Err(c.err(
                            &pf,
                            format!("spring between two pinned particles ({a}, {b}) can never act"),
                        ));
                    }
                    let start = (p.x[a as usize] - p.x[b as usize]).norm();
                    let r = match rest {
                        Some(rest) => c.non_negative(&format!("{f}.rest[{k}]"), rest[k])?,
                        None => start,
                    };
                    // A spring of rest length 0 is -ks d, defined at any length; one of
                    // positive rest length has no direction with its ends together.
                    if r > 0.0 && start < 1e-12 {
                        return Err(c.err(&pf, format!("particles {a} and {b} start at the same point: a spring of rest length {r} has no direction there")));
                    }
                    lengths.push(r);
                }
                Force::Springs(Springs {
                    ks,
                    kd,
                    pairs: pairs.clone(),
                    rest: lengths,
                    edge_base: 0,
                })
            }
            ForceSpec::Penalty {
                k,
                kd,
                line,
                plane,
                particles: ids,
            } => {
                let shape = match (line, plane) {
                    (Some(l), None) => PenaltyShape::Line {
                        point: c.vec(&format!("{f}.line.point"), l.point)?,
                        direction: c.unit(&format!("{f}.line.direction"), l.direction)?,
                    },
                    (None, Some(pl)) => PenaltyShape::Plane {
                        point: c.vec(&format!("{f}.plane.point"), pl.point)?,
                        normal: c.unit(&format!("{f}.plane.normal"), pl.normal)?,
                    },
                    _ => {
                        return Err(
                            c.err(&f, "a penalty force needs exactly one of 'line' or 'plane'")
                        )
                    }
                };
                Force::Penalty(Penalty {
                    k: c.stiffness(&format!("{f}.k"), *k, MAX_STIFFNESS)?,
                    kd: c.non_negative(&format!("{f}.kd"), *kd)?,
                    shape,
                    targets: c.targets(&format!("{f}.particles"), ids, n)?,
                })
            }
            ForceSpec::Wind {
                k,
                velocity,
                gust,
                frequency,
                particles: ids,
            } => Force::Wind(Wind {
                k: c.non_negative(&format!("{f}.k"), *k)?,
                velocity: c.vec(&format!("{f}.velocity"), *velocity)?,
                gust: c.vec(&format!("{f}.gust"), *gust)?,
                frequency: c.non_negative(&format!("{f}.frequency"), *frequency)?,
                targets: c.targets(&format!("{f}.particles"), ids, n)?,
            }),
            ForceSpec::Radial {
                center,
                axis,
                attract,
                swirl,
                softening,
                particles: ids,
            } => Force::Radial(Radial {
                center: c.vec(&format!("{f}.center"), *center)?,
                axis: c.unit(&format!("{f}.axis"), *axis)?,
                attract: c.finite(&format!("{f}.attract"), *attract)?,
                swirl: c.finite(&format!("{f}.swirl"), *swirl)?,
                softening: c.positive(&format!("{f}.softening"), *softening)?,
                targets: c.targets(&format!("{f}.particles"), ids, n)?,
            }),
            ForceSpec::Constant {
                particles: ids,
                force,
            } => Force::Constant(ConstantForce {
                particles: c.ids(&format!("{f}.particles"), ids, n)?,
                force: c.vec(&format!("{f}.force"), *force)?,
            }),
            ForceSpec::MouseSpring {
                particle,
                target,
                stiffness,
                damping_ratio,
            } => {
                c.ids(&format!("{f}.particle"), &[*particle], n)?;
                Force::MouseSpring(MouseSpring {
                    particle: *particle,
                    target: c.vec(&format!("{f}.target"), *target)?,
                    stiffness: c.stiffness(
                        &format!("{f}.stiffness"),
                        *stiffness,
                        MAX_MOUSE_STIFFNESS,
                    )?,
                    damping_ratio: c.non_negative(&format!("{f}.damping_ratio"), *damping_ratio)?,
                })
            }
        };
        forces.push(NamedForce {
            name: name.clone(),
            force,
        });
    }
    Ok(())
}

/// The colliders of `specs`; their names go into `taken`.
pub(super) fn planes(
    c: &Check,
    specs: &BTreeMap<String, ColliderSpec>,
    taken: &mut Vec<String>,
) -> Result<Vec<NamedPlane>, SceneError> {
    let mut planes = Vec::new();
    for (name, cs) in specs {
        let f = format!("colliders.{name}");
        c.name(&f, name, taken)?;
        let ColliderSpec::Plane {
            point,
            normal,
            restitution,
            friction,
            rest_speed,
        } = cs;
        let restitution = c.non_negative(&format!("{f}.restitution"), *restitution)?;
        if restitution > 1.0 {
            return Err(c.err(
                format!("{f}.restitution"),
                format!("must be in [0, 1], got {restitution}"),
            ));
        }
        planes.push(NamedPlane {
            name: name.clone(),
            plane: Plane {
                point: c.vec(&format!("{f}.point"), *point)?,
                normal: c.unit(&format!("{f}.normal"), *normal)?,
                restitution,
                friction: c.non_negative(&format!("{f}.friction"), *friction)?,
                rest_speed: c.non_negative(&format!("{f}.rest_speed"), *rest_speed)?,
            },
        });
    }
    Ok(planes)
}
