//! The scene file's schema: what a scene's TOML may say, as written, before validation.

use serde::Deserialize;
use std::collections::BTreeMap;

/// A vector as written in the file.
pub(super) type V3 = [f64; 3];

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
    pub threads: Option<u32>,
    pub newton_curvature: Option<String>,
    /// XPBD's substeps per step.
    pub substeps: Option<u32>,
    /// Witkin's constraint solve: drift feedback and CG limits (`constraints.*`).
    pub constraints: Option<FeedbackSpec>,
    /// Integrators that cannot hold the scene at its step, each with what goes wrong: the
    /// warning given when one is chosen.
    #[serde(default)]
    pub cannot_hold: BTreeMap<String, String>,
}

/// The constraint solve's scene-wide settings; the parameters `constraints.ks` and so on.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FeedbackSpec {
    pub ks: Option<f64>,
    pub kd: Option<f64>,
    pub tol: Option<f64>,
    pub max_iter: Option<u32>,
    /// The projection after the step: on or off, its tolerance and pass cap.
    pub project: Option<bool>,
    pub project_tol: Option<f64>,
    pub project_max_iter: Option<u32>,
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
            threads: None,
            newton_curvature: None,
            substeps: None,
            constraints: None,
            cannot_hold: BTreeMap::new(),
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

/// What joins a chain's consecutive particles.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Links {
    /// Damped springs of stiffness `ks`: a force object named after the chain.
    #[default]
    Springs,
    /// Rods of the spacing's length: a `rods` constraint named after the chain.
    Rods,
}

/// `count` particles evenly from `start` to `end`, joined by springs (or rods) of their
/// spacing.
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
    #[serde(default)]
    pub links: Links,
    /// Spring stiffness (spring links only, and required for them).
    pub ks: Option<f64>,
    #[serde(default)]
    pub kd: f64,
    /// The rods' compliance (rod links only).
    pub alpha: Option<f64>,
}

/// A rows x cols grid of particles at origin + r row_step + c col_step, with structural
/// springs, and shear (diagonal) and bend (skip-one) springs when asked; or the same links
/// as rods (`links = "rods"`, compliant with `alpha`), e.g. for a cloth stepped by xpbd.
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
    #[serde(default)]
    pub links: Links,
    /// Spring stiffness (spring links only, and required for them).
    pub ks: Option<f64>,
    #[serde(default)]
    pub kd: f64,
    /// The rods' compliance (rod links only).
    pub alpha: Option<f64>,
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

/// A named constraint.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ConstraintSpec {
    OnLine {
        particle: u32,
        point: V3,
        direction: V3,
        #[serde(default)]
        alpha: f64,
    },
    OnPlane {
        particle: u32,
        point: V3,
        normal: V3,
        #[serde(default)]
        alpha: f64,
    },
    OnCircle {
        particle: u32,
        center: V3,
        normal: V3,
        radius: f64,
        #[serde(default)]
        alpha: f64,
    },
    Distance {
        particles: [u32; 2],
        /// The starting distance when absent.
        length: Option<f64>,
        #[serde(default)]
        alpha: f64,
    },
    Rods {
        pairs: Vec<[u32; 2]>,
        /// The starting distances when absent.
        lengths: Option<Vec<f64>>,
        #[serde(default)]
        alpha: f64,
    },
    ToPoint {
        particle: u32,
        /// The particle's starting position when absent.
        point: Option<V3>,
        #[serde(default)]
        velocity: V3,
        #[serde(default)]
        alpha: f64,
    },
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
    #[serde(default)]
    pub constraints: BTreeMap<String, ConstraintSpec>,
}
