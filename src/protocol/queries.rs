//! The replies to the queryables: `P/info` (what this daemon simulates and how to talk to
//! it) and `P/snapshot` (the whole run at one tick).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{ForceCmd, Vec3, WireValue};

/// `P/info`: what this daemon simulates and how to talk to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// Always [`PROTOCOL_VERSION`](super::PROTOCOL_VERSION).
    pub protocol: u32,
    /// The `<sim>` key segment.
    pub name: String,
    pub version: String,
    pub particles: u32,
    pub integrators: Vec<String>,
    pub integrator: String,
    pub dt: f64,
    pub rtf_target: f64,
    pub params: Vec<ParamInfo>,
    pub keys: Keys,
    /// Protocol additions this daemon speaks ([`ADDITIONS`](super::ADDITIONS)); old clients ignore it.
    #[serde(default)]
    pub additions: Vec<String>,
    /// The daemon's Zenoh session id (a protocol addition, `info.session`): two daemons
    /// that share a name are told apart by it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session: Option<String>,
}

/// One entry of `info.params`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamInfo {
    /// Dotted path, e.g. `penalty.k`.
    pub name: String,
    #[serde(rename = "type")]
    pub kind: ParamKind,
    pub value: WireValue,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<WireValue>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<WireValue>,
    /// The value must be above `min`, not at it (a protocol addition, `info.min_exclusive`;
    /// absent means false): `dt` is in (0, 1].
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub min_exclusive: bool,
    pub doc: String,
}

/// The type of a parameter, as `info.params[].type` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ParamKind {
    Bool,
    Int,
    Float,
    String,
    Vec3,
}

/// `info.keys`: the concrete keys of one daemon.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Keys {
    pub state: String,
    pub stats: String,
    pub events: String,
    pub force: String,
    pub param: String,
    pub control: String,
    pub snapshot: String,
    /// `P/state/packed`, where the daemon speaks the addition `state.packed`; old clients
    /// ignore it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_packed: Option<String>,
    /// `P/state/packed/f32`, where the daemon speaks the addition `state.packed.f32`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_packed_f32: Option<String>,
}

/// `P/snapshot`: everything needed to look at (or restore) the run at one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub tick: u64,
    pub t: f64,
    pub x: Vec<Vec3>,
    pub v: Vec<Vec3>,
    pub params: BTreeMap<String, WireValue>,
    /// The active client forces, as the commands that would recreate them.
    pub forces: Vec<ForceCmd>,
}
