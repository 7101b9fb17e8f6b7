//! The scene's particles: the listed ones, then the chains and grids it generates (with
//! their springs, or a chain's rods), in file order.

use super::check::{Check, SceneError};
use super::spec::{Links, SceneSpec};
use crate::sim::constraint::{Constraint, NamedConstraint, Rods, MAX_COMPLIANCE};
use crate::sim::force::{Force, Springs, MAX_STIFFNESS};
use crate::sim::particles::Particles;
use crate::sim::system::NamedForce;
use crate::sim::Vec3;

/// Most particles a scene may hold.
pub const MAX_PARTICLES: usize = 1_000_000;

/// The generated bodies: particles, the springs of chains and grids (one named force each)
/// and the rods of chains with rod links (one named constraint each).
pub(super) struct Bodies {
    pub(super) particles: Particles,
    pub(super) forces: Vec<NamedForce>,
    pub(super) constraints: Vec<NamedConstraint>,
}

/// The particles of `spec`, with the springs of its chains and grids and the rods of its
/// rod-linked chains. The chains' and grids' ids go into `taken`.
pub(super) fn bodies(
    c: &Check,
    spec: &SceneSpec,
    taken: &mut Vec<String>,
) -> Result<Bodies, SceneError> {
    // Particles: listed ones first, then chains, then grids, in file order.
    let mut total = spec.particles.len();
    for (k, ch) in spec.chains.iter().enumerate() {
        if ch.count < 2 {
            return Err(c.err(
                format!("chains[{k}].count"),
                "a chain needs at least 2 particles",
            ));
        }
        total = total.saturating_add(ch.count);
    }
    for (k, g) in spec.grids.iter().enumerate() {
        if g.rows < 2 || g.cols < 2 {
            return Err(c.err(
                format!("grids[{k}]"),
                "a grid needs at least 2 rows and 2 columns",
            ));
        }
        total = total.saturating_add(g.rows.saturating_mul(g.cols));
    }
    if total == 0 {
        return Err(c.err("particles", "the scene has no particles"));
    }
    if total > MAX_PARTICLES {
        return Err(c.err(
            "particles",
            format!("{total} particles is more than the limit of {MAX_PARTICLES}"),
        ));
    }
    let mut particles = Particles::with_capacity(total);
    for (k, p) in spec.particles.iter().enumerate() {
        let f = format!("particles[{k}]");
        let x = c.vec(&format!("{f}.x"), p.x)?;
        let v = c.vec(&format!("{f}.v"), p.v)?;
        let m = c.positive(&format!("{f}.mass"), p.mass)?;
        particles.push(x, v, m, p.pinned);
    }
    let mut forces = Vec::new();
    let mut constraints = Vec::new();
    for (k, ch) in spec.chains.iter().enumerate() {
        let f = format!("chains[{k}]");
        c.name(&format!("{f}.id"), &ch.id, taken)?;
        let start = c.vec(&format!("{f}.start"), ch.start)?;
        let end = c.vec(&format!("{f}.end"), ch.end)?;
        let m = c.positive(&format!("{f}.mass"), ch.mass)?;
        let (ks, alpha) = link_params(c, &f, ch.links, ch.ks, ch.alpha, ch.kd)?;
        let kd = c.non_negative(&format!("{f}.kd"), ch.kd)?;
        if let Some(&bad) = ch.pinned.iter().find(|&&i| i >= ch.count) {
            return Err(c.err(
                format!("{f}.pinned"),
                format!("index {bad} is outside the chain of {}", ch.count),
            ));
        }
        let step = (end - start) / (ch.count - 1) as f64;
        if step.norm() < 1e-12 {
            return Err(c.err(
                format!("{f}.end"),
                "start and end coincide: the springs would have zero rest length",
            ));
        }
        let pinned = pin_mask(ch.count, ch.pinned.iter().copied());
        let base = particles.len() as u32;
        for (i, &pin) in pinned.iter().enumerate() {
            particles.push(start + step * i as f64, Vec3::zeros(), m, pin);
        }
        let pairs: Vec<[u32; 2]> = (0..ch.count as u32 - 1)
            .map(|i| [base + i, base + i + 1])
            .collect();
        let rest = vec![step.norm(); pairs.len()];
        let links = LinkSet {
            id: &ch.id,
            kind: ch.links,
            ks,
            kd,
            alpha,
        };
        links.push(
            c,
            &f,
            pairs,
            rest,
            &particles.pinned,
            &mut forces,
            &mut constraints,
        )?;
    }
    for (k, g) in spec.grids.iter().enumerate() {
        let f = format!("grids[{k}]");
        c.name(&format!("{f}.id"), &g.id, taken)?;
        let origin = c.vec(&format!("{f}.origin"), g.origin)?;
        let dr = c.vec(&format!("{f}.row_step"), g.row_step)?;
        let dc = c.vec(&format!("{f}.col_step"), g.col_step)?;
        if dr.cross(&dc).norm() < 1e-12 * (dr.norm() * dc.norm()).max(1e-300)
            || dr.norm() < 1e-12
            || dc.norm() < 1e-12
        {
            return Err(c.err(
                format!("{f}.row_step"),
                "row_step and col_step must be non-zero and not parallel",
            ));
        }
        let m = c.positive(&format!("{f}.mass"), g.mass)?;
        let (ks, alpha) = link_params(c, &f, g.links, g.ks, g.alpha, g.kd)?;
        let kd = c.non_negative(&format!("{f}.kd"), g.kd)?;
        if let Some(bad) = g
            .pinned
            .iter()
            .find(|[r, col]| *r >= g.rows || *col >= g.cols)
        {
            return Err(c.err(
                format!("{f}.pinned"),
                format!("{bad:?} is outside the {} x {} grid", g.rows, g.cols),
            ));
        }
        let pinned = pin_mask(
            g.rows * g.cols,
            g.pinned.iter().map(|&[r, col]| r * g.cols + col),
        );
        let base = particles.len() as u32;
        for r in 0..g.rows {
            for col in 0..g.cols {
                let x = origin + dr * r as f64 + dc * col as f64;
                particles.push(x, Vec3::zeros(), m, pinned[r * g.cols + col]);
            }
        }
        let at = |r: usize, col: usize| base + (r * g.cols + col) as u32;
        let mut pairs = Vec::new();
        for r in 0..g.rows {
            for col in 0..g.cols {
                if col + 1 < g.cols {
                    pairs.push([at(r, col), at(r, col + 1)]);
                }
                if r + 1 < g.rows {
                    pairs.push([at(r, col), at(r + 1, col)]);
                }
                if g.shear && r + 1 < g.rows && col + 1 < g.cols {
                    pairs.push([at(r, col), at(r + 1, col + 1)]);
                    pairs.push([at(r, col + 1), at(r + 1, col)]);
                }
                if g.bend && col + 2 < g.cols {
                    pairs.push([at(r, col), at(r, col + 2)]);
                }
                if g.bend && r + 2 < g.rows {
                    pairs.push([at(r, col), at(r + 2, col)]);
                }
            }
        }
        pairs.retain(|&[a, b]| !(particles.pinned[a as usize] && particles.pinned[b as usize]));
        let rest = pairs
            .iter()
            .map(|&[a, b]| (particles.x[a as usize] - particles.x[b as usize]).norm())
            .collect();
        let links = LinkSet {
            id: &g.id,
            kind: g.links,
            ks,
            kd,
            alpha,
        };
        links.push(
            c,
            &f,
            pairs,
            rest,
            &particles.pinned,
            &mut forces,
            &mut constraints,
        )?;
    }
    Ok(Bodies {
        particles,
        forces,
        constraints,
    })
}

/// Which of `count` particles are pinned, from their indices (already checked to be below
/// `count`): one pass over the list, where a search of it per particle would cost
/// count x pinned.
fn pin_mask(count: usize, pinned: impl Iterator<Item = usize>) -> Vec<bool> {
    let mut mask = vec![false; count];
    for i in pinned {
        mask[i] = true;
    }
    mask
}

/// A chain's or grid's links, checked: springs (a force object) or rods (a constraint).
struct LinkSet<'a> {
    id: &'a str,
    kind: Links,
    ks: f64,
    kd: f64,
    alpha: f64,
}

impl LinkSet<'_> {
    /// Adds the links between `pairs` of rest lengths `rest`, named after the body: springs
    /// as they are; rods without those between two pins (which can never act, and would
    /// make J W J^T singular), an error if none is left.
    #[allow(clippy::too_many_arguments)]
    fn push(
        &self,
        c: &Check,
        f: &str,
        pairs: Vec<[u32; 2]>,
        rest: Vec<f64>,
        pinned: &[bool],
        forces: &mut Vec<NamedForce>,
        constraints: &mut Vec<NamedConstraint>,
    ) -> Result<(), SceneError> {
        match self.kind {
            Links::Springs => forces.push(NamedForce {
                name: self.id.to_string(),
                force: Force::Springs(Springs {
                    ks: self.ks,
                    kd: self.kd,
                    pairs,
                    rest,
                    edge_base: 0,
                }),
            }),
            Links::Rods => {
                let (pairs, lengths): (Vec<[u32; 2]>, Vec<f64>) = pairs
                    .into_iter()
                    .zip(rest)
                    .filter(|&([a, b], _)| !(pinned[a as usize] && pinned[b as usize]))
                    .unzip();
                if pairs.is_empty() {
                    return Err(c.err(
                        format!("{f}.pinned"),
                        "every rod joins two pinned particles",
                    ));
                }
                constraints.push(NamedConstraint {
                    name: self.id.to_string(),
                    constraint: Constraint::Rods(Rods { pairs, lengths }),
                    alpha: self.alpha,
                });
            }
        }
        Ok(())
    }
}

/// The stiffness (springs) or compliance (rods) of a chain's or grid's links, checked: springs
/// need `ks` and take no `alpha`; rods take no `ks` and no damping, and an optional `alpha`.
fn link_params(
    c: &Check,
    f: &str,
    links: Links,
    ks: Option<f64>,
    alpha: Option<f64>,
    kd: f64,
) -> Result<(f64, f64), SceneError> {
    match (links, ks, alpha) {
        (Links::Springs, Some(ks), None) => {
            Ok((c.stiffness(&format!("{f}.ks"), ks, MAX_STIFFNESS)?, 0.0))
        }
        (Links::Springs, None, _) => {
            Err(c.err(format!("{f}.ks"), "spring links need a stiffness ks"))
        }
        (Links::Springs, Some(_), Some(_)) => Err(c.err(
            format!("{f}.alpha"),
            "alpha is for rod links (links = \"rods\")",
        )),
        (Links::Rods, Some(_), _) => Err(c.err(
            format!("{f}.ks"),
            "rod links have no stiffness (give a compliance alpha for soft rods)",
        )),
        (Links::Rods, None, alpha) => {
            let alpha = c.stiffness(&format!("{f}.alpha"), alpha.unwrap_or(0.0), MAX_COMPLIANCE)?;
            if kd != 0.0 {
                return Err(c.err(format!("{f}.kd"), "rod links have no damping"));
            }
            Ok((0.0, alpha))
        }
    }
}
