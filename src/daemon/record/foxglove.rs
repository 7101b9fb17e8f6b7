//! The channels a recording carries for Foxglove, and any tool that reads JSON messages with
//! JSON schemas: `/scene` draws the state as a `foxglove.SceneUpdate`, `/tf` is the
//! `foxglove.FrameTransform` that stands the scene's y-up `world` frame upright in the z-up
//! `map` frame a 3D view expects, and `/stats` holds plottable figures (`particled.Stats`).
//! The writer thread builds them from a state, the scene's [`Look`] and, for `/stats`, the
//! [`Sample`] the stepping thread took with the state; replay never reads them.

use serde::ser::SerializeSeq;
use serde::{Deserialize, Serialize, Serializer};

use super::look::{self, Look, Rgba, Slab, Wire};
use crate::sim::{Energy, Method, Simulation, StepReport};

/// The message encoding of the Foxglove channels.
pub const JSON: &str = "json";
/// Their schema encoding.
pub const JSON_SCHEMA: &str = "jsonschema";

/// The frame every entity is drawn in: the scene's own coordinates.
pub const WORLD_FRAME: &str = "world";
/// The parent of [`WORLD_FRAME`], with z up: the scene's +y is its +z.
pub const VIEW_FRAME: &str = "map";

/// A channel's schema: its name and its JSON schema text.
#[derive(Debug, Clone, Copy)]
pub struct JsonSchema {
    pub name: &'static str,
    pub text: &'static str,
}

/// Foxglove's well-known type, with the JSON schema Foxglove publishes for it (whitespace
/// removed).
pub const SCENE_UPDATE: JsonSchema = JsonSchema {
    name: "foxglove.SceneUpdate",
    text: include_str!("schemas/SceneUpdate.json"),
};

/// Foxglove's well-known type, with the JSON schema Foxglove publishes for it (whitespace
/// removed).
pub const FRAME_TRANSFORM: JsonSchema = JsonSchema {
    name: "foxglove.FrameTransform",
    text: include_str!("schemas/FrameTransform.json"),
};

/// [`StatsMessage`]'s schema.
pub const STATS: JsonSchema = JsonSchema {
    name: "particled.Stats",
    text: include_str!("schemas/Stats.json"),
};

/// What the stepping thread takes from the simulation, with a state, for `/stats`: a copy,
/// so nothing is allocated and the energy is the only thing computed.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub dt: f64,
    pub method: Method,
    pub energy: Energy,
    /// The last step taken (all zeros before the first).
    pub report: StepReport,
}

impl Sample {
    pub fn of(sim: &Simulation) -> Sample {
        Sample {
            dt: sim.dt(),
            method: sim.method(),
            energy: sim.energy(),
            report: sim.last_report(),
        }
    }
}

/// `/stats`: the figures of one recorded state, every number plottable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatsMessage {
    pub tick: u64,
    pub t: f64,
    pub dt: f64,
    pub integrator: String,
    pub particles: u64,
    /// Simulated over wall-clock time since the previous stats message (pauses included);
    /// absent in the first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rtf: Option<f64>,
    pub energy: EnergyFigures,
    pub step: StepFigures,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EnergyFigures {
    pub kinetic: f64,
    pub potential: f64,
    pub total: f64,
}

/// What the step that made the state cost ([`StepReport`], `converged` as 0 or 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepFigures {
    pub deriv_evals: u32,
    pub substeps: u32,
    pub rejected: u32,
    pub newton_iters: u32,
    pub cg_iters: u32,
    pub cg_residual: f64,
    pub line_search_backtracks: u32,
    pub newton_residual: f64,
    pub converged: u8,
    pub contacts: u32,
    pub constraint_iters: u32,
    pub constraint_residual: f64,
}

impl StatsMessage {
    pub fn new(tick: u64, t: f64, particles: usize, sample: &Sample, rtf: Option<f64>) -> Self {
        let (e, r) = (&sample.energy, &sample.report);
        StatsMessage {
            tick,
            t,
            dt: sample.dt,
            integrator: sample.method.name().to_string(),
            particles: particles as u64,
            rtf,
            energy: EnergyFigures {
                kinetic: e.kinetic,
                potential: e.potential,
                total: e.total,
            },
            step: StepFigures {
                deriv_evals: r.deriv_evals,
                substeps: r.substeps,
                rejected: r.rejected,
                newton_iters: r.newton_iters,
                cg_iters: r.cg_iters,
                cg_residual: r.cg_residual,
                line_search_backtracks: r.line_search_backtracks,
                newton_residual: r.newton_residual,
                converged: u8::from(r.converged),
                contacts: r.contacts,
                constraint_iters: r.constraint_iters,
                constraint_residual: r.constraint_residual,
            },
        }
    }
}

/// Writes the `/scene` message for the state `x` at `tick`, `log_time` (ns).
pub fn write_scene_update(
    out: &mut Vec<u8>,
    look: &Look,
    log_time: u64,
    tick: u64,
    x: &[[f64; 3]],
) -> serde_json::Result<()> {
    let update = SceneUpdate {
        deletions: Empty,
        entities: Entities {
            look,
            time: Time::of_ns(log_time),
            tick,
            x,
        },
    };
    serde_json::to_writer(out, &update)
}

/// Writes the `/tf` message: `world` in `map`, turned a quarter about x.
pub fn write_frame_transform(out: &mut Vec<u8>, log_time: u64) -> serde_json::Result<()> {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let transform = FrameTransform {
        timestamp: Time::of_ns(log_time),
        parent_frame_id: VIEW_FRAME,
        child_frame_id: WORLD_FRAME,
        translation: V3::from([0.0; 3]),
        rotation: Quat::from([h, 0.0, 0.0, h]),
    };
    serde_json::to_writer(out, &transform)
}

/// Writes a `/stats` message.
pub fn write_stats(out: &mut Vec<u8>, stats: &StatsMessage) -> serde_json::Result<()> {
    serde_json::to_writer(out, stats)
}

/// `foxglove.Time` and `foxglove.Duration`.
#[derive(Debug, Clone, Copy, Serialize)]
struct Time {
    sec: u64,
    nsec: u32,
}

impl Time {
    const ZERO: Time = Time { sec: 0, nsec: 0 };

    fn of_ns(ns: u64) -> Time {
        Time {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `foxglove.Vector3` and `foxglove.Point3`.
#[derive(Serialize)]
struct V3 {
    x: f64,
    y: f64,
    z: f64,
}

impl From<[f64; 3]> for V3 {
    fn from([x, y, z]: [f64; 3]) -> V3 {
        V3 { x, y, z }
    }
}

#[derive(Serialize)]
struct Quat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

impl From<[f64; 4]> for Quat {
    fn from([x, y, z, w]: [f64; 4]) -> Quat {
        Quat { x, y, z, w }
    }
}

const IDENTITY: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

#[derive(Serialize)]
struct Pose {
    position: V3,
    orientation: Quat,
}

/// `foxglove.SpherePrimitive` and `foxglove.CubePrimitive`, which have the same fields.
#[derive(Serialize)]
struct Solid {
    pose: Pose,
    size: V3,
    color: Rgba,
}

impl Solid {
    fn slab(s: &Slab) -> Solid {
        Solid {
            pose: Pose {
                position: s.center.into(),
                orientation: s.orientation.into(),
            },
            size: s.size.into(),
            color: s.color,
        }
    }
}

/// `foxglove.LineType`.
const LINE_STRIP: u8 = 0;
const LINE_LOOP: u8 = 1;
const LINE_LIST: u8 = 2;

/// `foxglove.LinePrimitive`; `indices` into `points` (empty: the points in order).
#[derive(Serialize)]
struct Line<P, I> {
    #[serde(rename = "type")]
    kind: u8,
    pose: Pose,
    thickness: f64,
    scale_invariant: bool,
    points: P,
    color: Rgba,
    colors: Empty,
    indices: I,
}

impl<P, I> Line<P, I> {
    fn new(kind: u8, (points, indices): (P, I), color: Rgba, px: f64) -> Line<P, I> {
        Line {
            kind,
            pose: Pose {
                position: [0.0; 3].into(),
                orientation: IDENTITY.into(),
            },
            thickness: px,
            scale_invariant: true,
            points,
            color,
            colors: Empty,
            indices,
        }
    }
}

/// An empty array.
struct Empty;

impl Serialize for Empty {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(std::iter::empty::<()>())
    }
}

#[derive(Serialize)]
struct KeyValue {
    key: &'static str,
    value: String,
}

/// `foxglove.SceneEntity`.
#[derive(Serialize)]
struct Entity<'a, S, C, L> {
    timestamp: Time,
    frame_id: &'static str,
    id: &'static str,
    lifetime: Time,
    frame_locked: bool,
    metadata: &'a [KeyValue],
    arrows: Empty,
    cubes: C,
    spheres: S,
    cylinders: Empty,
    lines: L,
    triangles: Empty,
    texts: Empty,
    models: Empty,
}

fn entity<'a, S, C, L>(
    id: &'static str,
    time: Time,
    metadata: &'a [KeyValue],
    (spheres, cubes, lines): (S, C, L),
) -> Entity<'a, S, C, L> {
    Entity {
        timestamp: time,
        frame_id: WORLD_FRAME,
        id,
        lifetime: Time::ZERO,
        frame_locked: false,
        metadata,
        arrows: Empty,
        cubes,
        spheres,
        cylinders: Empty,
        lines,
        triangles: Empty,
        texts: Empty,
        models: Empty,
    }
}

#[derive(Serialize)]
struct SceneUpdate<'a> {
    deletions: Empty,
    entities: Entities<'a>,
}

/// The entities of one frame: `particles` (a sphere per particle), and, each only if the
/// scene has any, `links` (springs and rods), `colliders` (plane colliders) and `wires`
/// (what constraints and penalty forces hold particles to).
struct Entities<'a> {
    look: &'a Look,
    time: Time,
    tick: u64,
    x: &'a [[f64; 3]],
}

impl Serialize for Entities<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let (look, time) = (self.look, self.time);
        let mut seq = s.serialize_seq(None)?;
        let metadata = [KeyValue {
            key: "tick",
            value: self.tick.to_string(),
        }];
        let spheres = Spheres { look, x: self.x };
        seq.serialize_element(&entity(
            "particles",
            time,
            &metadata,
            (spheres, Empty, Empty),
        ))?;
        if !look.springs.is_empty() || !look.rods.is_empty() {
            let links = Links { look, x: self.x };
            seq.serialize_element(&entity("links", time, &[], (Empty, Empty, links)))?;
        }
        if !look.colliders.is_empty() {
            let cubes = Slabs(&look.colliders);
            seq.serialize_element(&entity("colliders", time, &[], (Empty, cubes, Empty)))?;
        }
        if !look.wires.is_empty() || !look.wire_planes.is_empty() {
            let parts = (Empty, Slabs(&look.wire_planes), Wires(&look.wires));
            seq.serialize_element(&entity("wires", time, &[], parts))?;
        }
        seq.end()
    }
}

struct Spheres<'a> {
    look: &'a Look,
    x: &'a [[f64; 3]],
}

impl Serialize for Spheres<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let d = 2.0 * self.look.radius;
        s.collect_seq(self.x.iter().enumerate().map(|(i, &x)| {
            let pinned = self.look.pinned.get(i).copied().unwrap_or(false);
            Solid {
                pose: Pose {
                    position: x.into(),
                    orientation: IDENTITY.into(),
                },
                size: [d; 3].into(),
                color: if pinned { look::PINNED } else { look::PARTICLE },
            }
        }))
    }
}

struct Slabs<'a>(&'a [Slab]);

impl Serialize for Slabs<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0.iter().map(Solid::slab))
    }
}

/// The springs' line list and the rods', each only if there are any: every particle's
/// position as the points, and the pairs as indices into them, which is a third of the size
/// of both ends of every pair written out for a cloth's springs.
struct Links<'a> {
    look: &'a Look,
    x: &'a [[f64; 3]],
}

impl Serialize for Links<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut seq = s.serialize_seq(None)?;
        let kinds = [
            (&self.look.springs, look::SPRING, look::SPRING_PX),
            (&self.look.rods, look::ROD, look::ROD_PX),
        ];
        for (pairs, color, px) in kinds {
            if !pairs.is_empty() {
                let list = (
                    Points(self.x),
                    Pairs {
                        pairs,
                        n: self.x.len(),
                    },
                );
                seq.serialize_element(&Line::new(LINE_LIST, list, color, px))?;
            }
        }
        seq.end()
    }
}

/// Both ends of every pair, in order: a line list's indices. A pair naming a particle the
/// state does not have is left out.
struct Pairs<'a> {
    pairs: &'a [[u32; 2]],
    n: usize,
}

impl Serialize for Pairs<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let n = self.n;
        s.collect_seq(
            self.pairs
                .iter()
                .filter(|&&[a, b]| (a as usize) < n && (b as usize) < n)
                .flatten(),
        )
    }
}

struct Wires<'a>(&'a [Wire]);

impl Serialize for Wires<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0.iter().map(|w| {
            let kind = if w.closed { LINE_LOOP } else { LINE_STRIP };
            Line::new(kind, (Points(&w.points), Empty), look::WIRE, look::WIRE_PX)
        }))
    }
}

struct Points<'a>(&'a [[f64; 3]]);

impl Serialize for Points<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0.iter().copied().map(V3::from))
    }
}

/// `foxglove.FrameTransform`.
#[derive(Serialize)]
struct FrameTransform {
    timestamp: Time,
    parent_frame_id: &'static str,
    child_frame_id: &'static str,
    translation: V3,
    rotation: Quat,
}
