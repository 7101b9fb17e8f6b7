//! Scene descriptions (TOML text) turned into simulations, with validation.
//!
//! A scene lists particles (one by one, or generated as chains and grids), named force
//! objects and colliders, and how to run it. It holds only what it declares. Every
//! mistake is reported with the file, the field and the reason; see `config/scenes/` and
//! the README for the format.

use super::collide::Plane;
use super::force::{
    ConstantForce, Drag, Force, Gravity, MouseSpring, Penalty, PenaltyShape, Radial, Springs,
    Targets, Wind, MAX_MOUSE_STIFFNESS, MAX_STIFFNESS,
};
use super::integrate::{Method, Settings};
use super::particles::Particles;
use super::simulation::{Simulation, MAX_DT, RESERVED_NAMES};
use super::system::{NamedForce, NamedPlane, ParticleSystem};
use super::Vec3;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt;

/// Most particles a scene may hold.
pub const MAX_PARTICLES: usize = 1_000_000;
/// Most springs a scene may hold.
pub const MAX_SPRINGS: usize = 4_000_000;

/// A scene that failed to load: which file, which field, and why.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub struct SceneError {
    pub file: String,
    pub field: String,
    pub reason: String,
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            write!(f, "{}: {}", self.file, self.reason)
        } else {
            write!(f, "{}: {}: {}", self.file, self.field, self.reason)
        }
    }
}

type V3 = [f64; 3];

/// How to run the scene.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    #[serde(default = "default_integrator")]
    pub integrator: String,
    #[serde(default = "default_dt")]
    pub dt: f64,
    /// Real-time factor: simulated seconds per wall-clock second (0: as fast as possible).
    #[serde(default = "default_rtf")]
    pub rtf: f64,
    pub tol: Option<f64>,
    pub atol: Option<f64>,
    pub cg_tol: Option<f64>,
    pub cg_max_iter: Option<u32>,
    pub newton_tol: Option<f64>,
    pub newton_max_iter: Option<u32>,
}

fn default_integrator() -> String {
    "rk4".into()
}
fn default_dt() -> f64 {
    1e-3
}
fn default_rtf() -> f64 {
    1.0
}

impl Default for RunSpec {
    fn default() -> Self {
        RunSpec {
            integrator: default_integrator(),
            dt: default_dt(),
            rtf: default_rtf(),
            tol: None,
            atol: None,
            cg_tol: None,
            cg_max_iter: None,
            newton_tol: None,
            newton_max_iter: None,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ParticleSpec {
    pub x: V3,
    #[serde(default)]
    pub v: V3,
    pub mass: f64,
    #[serde(default)]
    pub pinned: bool,
}

/// `count` particles evenly from `start` to `end`, joined by springs of their spacing.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ChainSpec {
    pub id: String,
    pub count: usize,
    pub start: V3,
    pub end: V3,
    /// Mass of each particle.
    pub mass: f64,
    /// Indices within the chain of the pinned particles.
    #[serde(default)]
    pub pinned: Vec<usize>,
    pub ks: f64,
    #[serde(default)]
    pub kd: f64,
}

/// A rows x cols grid of particles at origin + r row_step + c col_step, with structural
/// springs, and shear (diagonal) and bend (skip-one) springs when asked.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    pub id: String,
    pub rows: usize,
    pub cols: usize,
    #[serde(default)]
    pub origin: V3,
    pub row_step: V3,
    pub col_step: V3,
    /// Mass of each particle.
    pub mass: f64,
    /// [row, col] of each pinned particle.
    #[serde(default)]
    pub pinned: Vec<[usize; 2]>,
    pub ks: f64,
    #[serde(default)]
    pub kd: f64,
    #[serde(default = "yes")]
    pub shear: bool,
    #[serde(default)]
    pub bend: bool,
}

fn yes() -> bool {
    true
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LineSpec {
    pub point: V3,
    pub direction: V3,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PlaneSpec {
    pub point: V3,
    pub normal: V3,
}

/// A named force object.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ForceSpec {
    Gravity {
        g: V3,
    },
    Drag {
        kd: f64,
        particles: Option<Vec<u32>>,
    },
    Springs {
        ks: f64,
        #[serde(default)]
        kd: f64,
        pairs: Vec<[u32; 2]>,
        /// Rest lengths; the starting distances when absent.
        rest: Option<Vec<f64>>,
    },
    Penalty {
        k: f64,
        #[serde(default)]
        kd: f64,
        line: Option<LineSpec>,
        plane: Option<PlaneSpec>,
        particles: Option<Vec<u32>>,
    },
    Wind {
        k: f64,
        velocity: V3,
        #[serde(default)]
        gust: V3,
        #[serde(default)]
        frequency: f64,
        particles: Option<Vec<u32>>,
    },
    Radial {
        center: V3,
        #[serde(default = "z_axis")]
        axis: V3,
        #[serde(default)]
        attract: f64,
        #[serde(default)]
        swirl: f64,
        #[serde(default = "default_softening")]
        softening: f64,
        particles: Option<Vec<u32>>,
    },
    Constant {
        particles: Vec<u32>,
        force: V3,
    },
    MouseSpring {
        particle: u32,
        target: V3,
        stiffness: f64,
        #[serde(default = "one")]
        damping_ratio: f64,
    },
}

fn z_axis() -> V3 {
    [0.0, 0.0, 1.0]
}
fn default_softening() -> f64 {
    0.1
}
fn one() -> f64 {
    1.0
}

/// A named collider.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ColliderSpec {
    Plane {
        point: V3,
        normal: V3,
        restitution: f64,
        #[serde(default)]
        friction: f64,
        #[serde(default = "default_rest_speed")]
        rest_speed: f64,
    },
}

fn default_rest_speed() -> f64 {
    1e-3
}

/// A scene as written in its file.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub run: RunSpec,
    #[serde(default)]
    pub particles: Vec<ParticleSpec>,
    #[serde(default)]
    pub chains: Vec<ChainSpec>,
    #[serde(default)]
    pub grids: Vec<GridSpec>,
    #[serde(default)]
    pub forces: BTreeMap<String, ForceSpec>,
    #[serde(default)]
    pub colliders: BTreeMap<String, ColliderSpec>,
}

/// A validated scene, ready to build simulations from (as often as needed: each build is
/// the scene at t = 0).
#[derive(Clone, Debug)]
pub struct Scene {
    pub name: String,
    pub description: String,
    pub method: Method,
    pub dt: f64,
    pub rtf: f64,
    pub settings: Settings,
    system: ParticleSystem,
}

/// Collects the file name for errors.
struct Check<'a> {
    file: &'a str,
}

impl Check<'_> {
    fn err(&self, field: impl Into<String>, reason: impl Into<String>) -> SceneError {
        SceneError {
            file: self.file.to_string(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    fn finite(&self, field: &str, x: f64) -> Result<f64, SceneError> {
        if x.is_finite() {
            Ok(x)
        } else {
            Err(self.err(field, format!("must be a finite number, got {x}")))
        }
    }

    fn positive(&self, field: &str, x: f64) -> Result<f64, SceneError> {
        self.finite(field, x)?;
        if x > 0.0 {
            Ok(x)
        } else {
            Err(self.err(field, format!("must be > 0, got {x}")))
        }
    }

    /// A stiffness: finite, >= 0 and at most `max`.
    fn stiffness(&self, field: &str, x: f64, max: f64) -> Result<f64, SceneError> {
        let x = self.non_negative(field, x)?;
        if x <= max {
            Ok(x)
        } else {
            Err(self.err(field, format!("must be <= {max:e}, got {x}")))
        }
    }

    fn non_negative(&self, field: &str, x: f64) -> Result<f64, SceneError> {
        self.finite(field, x)?;
        if x >= 0.0 {
            Ok(x)
        } else {
            Err(self.err(field, format!("must be >= 0, got {x}")))
        }
    }

    fn vec(&self, field: &str, v: V3) -> Result<Vec3, SceneError> {
        if v.iter().all(|c| c.is_finite()) {
            Ok(Vec3::from(v))
        } else {
            Err(self.err(field, format!("must be finite, got {v:?}")))
        }
    }

    fn unit(&self, field: &str, v: V3) -> Result<Vec3, SceneError> {
        let v = self.vec(field, v)?;
        let n = v.norm();
        if n > 1e-12 {
            Ok(v / n)
        } else {
            Err(self.err(field, "must be a non-zero vector"))
        }
    }

    fn name(&self, field: &str, name: &str, taken: &mut Vec<String>) -> Result<(), SceneError> {
        let valid = !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !valid {
            return Err(self.err(
                field,
                format!("name '{name}' must be non-empty letters, digits, '_' or '-'"),
            ));
        }
        if RESERVED_NAMES.contains(&name) {
            return Err(self.err(field, format!("name '{name}' is reserved")));
        }
        if taken.iter().any(|t| t == name) {
            return Err(self.err(field, format!("name '{name}' is used twice")));
        }
        taken.push(name.to_string());
        Ok(())
    }

    fn targets(
        &self,
        field: &str,
        ids: &Option<Vec<u32>>,
        n: usize,
    ) -> Result<Targets, SceneError> {
        match ids {
            None => Ok(Targets::All),
            Some(ids) => Ok(Targets::Some(self.ids(field, ids, n)?)),
        }
    }

    fn ids(&self, field: &str, ids: &[u32], n: usize) -> Result<Vec<u32>, SceneError> {
        if ids.is_empty() {
            return Err(self.err(field, "must list at least one particle"));
        }
        if let Some(bad) = ids.iter().find(|&&i| i as usize >= n) {
            return Err(self.err(
                field,
                format!("particle {bad} does not exist (the scene has {n})"),
            ));
        }
        Ok(ids.to_vec())
    }
}

impl Scene {
    /// Parses and validates scene text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Scene, SceneError> {
        let check = Check { file };
        let de = toml::Deserializer::parse(text).map_err(|e| {
            check.err(
                "",
                format!("{} ({})", e.message(), location(text, e.span())),
            )
        })?;
        let spec: SceneSpec = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            let inner = e.into_inner();
            let field = if field == "." { String::new() } else { field };
            check.err(field, inner.message().to_string())
        })?;
        Scene::from_spec(&spec, file)
    }

    /// Validates a parsed description.
    pub fn from_spec(spec: &SceneSpec, file: &str) -> Result<Scene, SceneError> {
        let c = Check { file };
        let mut taken = Vec::new();
        if spec.name.is_empty()
            || !spec
                .name
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-')
        {
            return Err(c.err(
                "name",
                "must be non-empty letters, digits, '_' or '-' (it becomes a key segment)",
            ));
        }
        let run = &spec.run;
        let method: Method = run
            .integrator
            .parse()
            .map_err(|e: super::integrate::UnknownMethod| c.err("run.integrator", e.to_string()))?;
        let dt = c.positive("run.dt", run.dt)?;
        if dt > MAX_DT {
            return Err(c.err("run.dt", format!("must be <= {MAX_DT} s, got {dt}")));
        }
        let rtf = c.non_negative("run.rtf", run.rtf)?;
        let mut settings = Settings::default();
        if let Some(tol) = run.tol {
            settings.rtol = c.positive("run.tol", tol)?;
        }
        if let Some(atol) = run.atol {
            settings.atol = c.positive("run.atol", atol)?;
        }
        if let Some(cg_tol) = run.cg_tol {
            settings.cg_tol = c.positive("run.cg_tol", cg_tol)?;
        }
        if let Some(it) = run.cg_max_iter {
            if it == 0 {
                return Err(c.err("run.cg_max_iter", "must be >= 1"));
            }
            settings.cg_max_iter = it;
        }
        // The same ranges as the parameters integrator.newton_tol / newton_max_iter.
        if let Some(tol) = run.newton_tol {
            c.finite("run.newton_tol", tol)?;
            if !(1e-16..=0.1).contains(&tol) {
                return Err(c.err(
                    "run.newton_tol",
                    format!("must be in [1e-16, 0.1], got {tol}"),
                ));
            }
            settings.newton_tol = tol;
        }
        if let Some(it) = run.newton_max_iter {
            if !(1..=1000).contains(&it) {
                return Err(c.err(
                    "run.newton_max_iter",
                    format!("must be in [1, 1000], got {it}"),
                ));
            }
            settings.newton_max_iter = it;
        }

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
        for (k, ch) in spec.chains.iter().enumerate() {
            let f = format!("chains[{k}]");
            c.name(&format!("{f}.id"), &ch.id, &mut taken)?;
            let start = c.vec(&format!("{f}.start"), ch.start)?;
            let end = c.vec(&format!("{f}.end"), ch.end)?;
            let m = c.positive(&format!("{f}.mass"), ch.mass)?;
            let ks = c.stiffness(&format!("{f}.ks"), ch.ks, MAX_STIFFNESS)?;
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
            forces.push(NamedForce {
                name: ch.id.clone(),
                force: Force::Springs(Springs {
                    ks,
                    kd,
                    pairs,
                    rest,
                    edge_base: 0,
                }),
            });
        }
        for (k, g) in spec.grids.iter().enumerate() {
            let f = format!("grids[{k}]");
            c.name(&format!("{f}.id"), &g.id, &mut taken)?;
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
            let ks = c.stiffness(&format!("{f}.ks"), g.ks, MAX_STIFFNESS)?;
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
            forces.push(NamedForce {
                name: g.id.clone(),
                force: Force::Springs(Springs {
                    ks,
                    kd,
                    pairs,
                    rest,
                    edge_base: 0,
                }),
            });
        }
        let n = particles.len();

        let mut springs_total: usize = forces.iter().map(|f| f.force.edges().len()).sum();
        for (name, fs) in &spec.forces {
            let f = format!("forces.{name}");
            c.name(&f, name, &mut taken)?;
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
                    let p = &particles;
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
                                format!(
                                    "spring between two pinned particles ({a}, {b}) can never act"
                                ),
                            ));
                        }
                        let start = (p.x[a as usize] - p.x[b as usize]).norm();
                        let r = match rest {
                            Some(rest) => c.non_negative(&format!("{f}.rest[{k}]"), rest[k])?,
                            None => start,
                        };
                        if r == 0.0 && start < 1e-12 {
                            return Err(c.err(&pf, format!("zero-length spring at rest between particles {a} and {b}: it has no direction")));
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
                        damping_ratio: c
                            .non_negative(&format!("{f}.damping_ratio"), *damping_ratio)?,
                    })
                }
            };
            forces.push(NamedForce {
                name: name.clone(),
                force,
            });
        }

        let mut planes = Vec::new();
        for (name, cs) in &spec.colliders {
            let f = format!("colliders.{name}");
            c.name(&f, name, &mut taken)?;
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

        Ok(Scene {
            name: spec.name.clone(),
            description: spec.description.clone(),
            method,
            dt,
            rtf,
            settings,
            system: ParticleSystem::new(particles, forces, planes),
        })
    }

    /// The particle system at t = 0.
    pub fn system(&self) -> &ParticleSystem {
        &self.system
    }

    /// A fresh simulation of the scene at t = 0 with its own integrator and step.
    pub fn build(&self) -> Simulation {
        Simulation::new(self.system.clone(), self.method, self.dt, self.settings)
    }

    /// The same, with another integrator or step.
    pub fn build_with(&self, method: Option<Method>, dt: Option<f64>) -> Simulation {
        Simulation::new(
            self.system.clone(),
            method.unwrap_or(self.method),
            dt.unwrap_or(self.dt),
            self.settings,
        )
    }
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

/// "line L, column C" for a byte span in `text`.
fn location(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    match span {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
            format!("line {line}, column {col}")
        }
        None => "unknown position".into(),
    }
}
