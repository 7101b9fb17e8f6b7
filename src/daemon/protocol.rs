//! The wire messages of protocol version 1 (PROTOCOL.md) and their MessagePack encoding.

use std::collections::BTreeMap;
use std::fmt;

use serde::de::{self, DeserializeOwned, IgnoredAny, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The protocol version `info` reports.
pub const PROTOCOL_VERSION: u32 = 1;

/// The Zenoh encoding string every payload is sent with.
pub const MSGPACK_ENCODING: &str = "application/msgpack";

/// How deeply nested a decoded payload may be; commands are at most three levels deep.
const MAX_DEPTH: usize = 32;

/// A vector on the wire: `[x, y, z]`.
pub type Vec3 = [f64; 3];

/// A loosely typed MessagePack value, used where the protocol carries arbitrary data (the
/// command echoed in an [`Event`], an event's `detail`). Non-string map keys and binary blobs
/// do not fit in it.
pub type Document = serde_json::Value;

// ---------------------------------------------------------------------------------------------
// Published messages
// ---------------------------------------------------------------------------------------------

/// `P/state`: positions (and velocities) of every particle at one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct State {
    pub tick: u64,
    pub t: f64,
    pub x: Vec<Vec3>,
    /// Present unless `publish.velocities = false`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v: Option<Vec<Vec3>>,
}

/// `P/stats`: how the stepping loop is doing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub tick: u64,
    pub t: f64,
    pub paused: bool,
    pub integrator: String,
    pub dt: f64,
    pub rtf_target: f64,
    /// Real-time factor measured over the last second of wall time.
    pub rtf: f64,
    /// Compute time of one step, microseconds.
    pub step_us: Quantiles,
    /// How late steps started against the schedule, microseconds.
    pub late_us: Quantiles,
    /// Steps that started a full period late.
    pub missed: u64,
    /// Derivative evaluations in the last step.
    pub deriv_evals: u64,
    /// Implicit integrators only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cg: Option<Cg>,
    /// Implicit integrators only (a protocol addition, announced in `info.additions`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub newton: Option<Newton>,
    pub energy: Energy,
    pub particles: u32,
}

/// Median, 99th percentile and maximum over a recent window.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Quantiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// Conjugate-gradient work in the last implicit step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cg {
    pub iters: u32,
    pub residual: f64,
}

/// Newton's work in the last implicit step, and how many steps so far ended unconverged.
/// An unconverged step is the best iterate Newton found when it reached its iterate cap or
/// its line search could make no more progress: the simulation goes on from it, and the
/// blow-up guard, not Newton, decides whether the state is a blow-up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Newton {
    /// Newton iterates (linear solves) in the last step.
    pub iters: u32,
    /// Line-search trial points rejected in the last step.
    pub backtracks: u32,
    /// Whether the last step met `integrator.newton_tol`.
    pub converged: bool,
    /// The last step's residual relative to its impulse scale.
    pub residual: f64,
    /// Unconverged steps since the daemon started.
    pub unconverged: u64,
}

/// The protocol additions beyond the core contract that this daemon speaks, as
/// `info.additions` lists them.
pub const ADDITIONS: [&str; 1] = ["stats.newton"];

/// Energy of the system.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Energy {
    pub kinetic: f64,
    pub potential: f64,
    pub total: f64,
}

/// `P/events`: one per applied or rejected command and per incident.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub tick: u64,
    pub t: f64,
    pub kind: EventKind,
    /// The key the command arrived on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key: Option<String>,
    /// The command as received.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cmd: Option<Document>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<BTreeMap<String, Document>>,
}

/// What an [`Event`] reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    Applied,
    Rejected,
    Paused,
    Resumed,
    Reset,
    Blowup,
    Released,
}

impl Event {
    /// An event with only the time and the kind set.
    pub fn new(tick: u64, t: f64, kind: EventKind) -> Self {
        Event {
            tick,
            t,
            kind,
            key: None,
            cmd: None,
            reason: None,
            detail: None,
        }
    }

    /// The key the command arrived on.
    pub fn with_key(mut self, key: impl Into<String>) -> Self {
        self.key = Some(key.into());
        self
    }

    /// The command as received. A command that cannot be represented as a [`Document`] (a
    /// non-finite float becomes `null`, which is still a value) is left out.
    pub fn with_cmd<T: Serialize + ?Sized>(mut self, cmd: &T) -> Self {
        self.cmd = serde_json::to_value(cmd).ok();
        self
    }

    pub fn with_reason(mut self, reason: impl Into<String>) -> Self {
        self.reason = Some(reason.into());
        self
    }

    pub fn with_detail(mut self, name: impl Into<String>, value: impl Into<Document>) -> Self {
        self.detail
            .get_or_insert_with(BTreeMap::new)
            .insert(name.into(), value.into());
        self
    }
}

// ---------------------------------------------------------------------------------------------
// Errors on the wire
// ---------------------------------------------------------------------------------------------

/// The payload of a `reply_err`: why a command or query failed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[error("{code}: {message}")]
pub struct Error {
    pub code: Code,
    pub message: String,
}

/// The class of an [`Error`], so that a client can act on it without parsing the message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Code {
    /// The payload does not decode, or a field has the wrong shape.
    BadRequest,
    /// A particle, force or parameter named by the command does not exist.
    NotFound,
    /// A value is outside its valid range, or not finite.
    OutOfRange,
    /// The command does not apply now (e.g. `step` while running).
    IncorrectState,
    /// The command is valid but this daemon does not do it (e.g. a parameter of an integrator
    /// that is not in use).
    Unsupported,
    /// A fault in the daemon.
    Internal,
}

impl Code {
    /// The name on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            Code::BadRequest => "bad_request",
            Code::NotFound => "not_found",
            Code::OutOfRange => "out_of_range",
            Code::IncorrectState => "incorrect_state",
            Code::Unsupported => "unsupported",
            Code::Internal => "internal",
        }
    }
}

impl fmt::Display for Code {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Error {
    pub fn new(code: Code, message: impl Into<String>) -> Self {
        Error {
            code,
            message: message.into(),
        }
    }

    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(Code::BadRequest, message)
    }

    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(Code::NotFound, message)
    }

    pub fn out_of_range(message: impl Into<String>) -> Self {
        Self::new(Code::OutOfRange, message)
    }

    pub fn incorrect_state(message: impl Into<String>) -> Self {
        Self::new(Code::IncorrectState, message)
    }

    pub fn unsupported(message: impl Into<String>) -> Self {
        Self::new(Code::Unsupported, message)
    }

    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(Code::Internal, message)
    }
}

// ---------------------------------------------------------------------------------------------
// Commands
// ---------------------------------------------------------------------------------------------

/// `P/cmd/force`: user forces on particles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum ForceCmd {
    /// A persistent constant force on each listed particle, until cleared or replaced (the same
    /// `id` replaces).
    Set {
        id: String,
        particles: Vec<u32>,
        force: Vec3,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        client: Option<String>,
    },
    /// A mouse spring: `f = -m (k (x - target) + 2 zeta sqrt(k) v)`, `k` per unit mass (1/s^2).
    /// Re-sending with the same `id` moves the target.
    Drag {
        id: String,
        particle: u32,
        target: Vec3,
        stiffness: f64,
        #[serde(default = "critical_damping")]
        damping_ratio: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        client: Option<String>,
    },
    /// A force applied for exactly one step.
    Impulse { particles: Vec<u32>, force: Vec3 },
    /// One force by id, or every client force when `id` is absent.
    Clear {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
    },
}

fn critical_damping() -> f64 {
    1.0
}

impl ForceCmd {
    /// The id of the force this command creates, moves or clears.
    pub fn id(&self) -> Option<&str> {
        match self {
            ForceCmd::Set { id, .. } | ForceCmd::Drag { id, .. } => Some(id),
            ForceCmd::Clear { id } => id.as_deref(),
            ForceCmd::Impulse { .. } => None,
        }
    }

    /// The client whose liveliness token keeps this force alive.
    pub fn client(&self) -> Option<&str> {
        match self {
            ForceCmd::Set { client, .. } | ForceCmd::Drag { client, .. } => client.as_deref(),
            ForceCmd::Impulse { .. } | ForceCmd::Clear { .. } => None,
        }
    }

    /// Checks what can be checked without the particle system: non-empty ids and particle
    /// lists, finite vectors, a positive stiffness, a non-negative damping ratio, a client name
    /// that fits in one key segment. Particle indices are the system's to check.
    pub fn validate(&self) -> Result<(), Error> {
        match self {
            ForceCmd::Set {
                id,
                particles,
                force,
                client,
            } => {
                non_empty_id(id)?;
                non_empty_particles(particles)?;
                finite_vec3("force", force)?;
                valid_client(client.as_deref())
            }
            ForceCmd::Drag {
                id,
                target,
                stiffness,
                damping_ratio,
                client,
                ..
            } => {
                non_empty_id(id)?;
                finite_vec3("target", target)?;
                if !(stiffness.is_finite() && *stiffness > 0.0) {
                    return Err(Error::out_of_range(format!(
                        "stiffness must be positive and finite, got {stiffness}"
                    )));
                }
                if !(damping_ratio.is_finite() && *damping_ratio >= 0.0) {
                    return Err(Error::out_of_range(format!(
                        "damping_ratio must be non-negative and finite, got {damping_ratio}"
                    )));
                }
                valid_client(client.as_deref())
            }
            ForceCmd::Impulse { particles, force } => {
                non_empty_particles(particles)?;
                finite_vec3("force", force)
            }
            ForceCmd::Clear { id } => match id {
                Some(id) => non_empty_id(id),
                None => Ok(()),
            },
        }
    }
}

fn non_empty_id(id: &str) -> Result<(), Error> {
    if id.is_empty() {
        Err(Error::bad_request("id must not be empty"))
    } else {
        Ok(())
    }
}

fn non_empty_particles(particles: &[u32]) -> Result<(), Error> {
    if particles.is_empty() {
        Err(Error::bad_request(
            "particles must list at least one particle",
        ))
    } else {
        Ok(())
    }
}

fn finite_vec3(field: &str, v: &Vec3) -> Result<(), Error> {
    if v.iter().all(|c| c.is_finite()) {
        Ok(())
    } else {
        Err(Error::out_of_range(format!(
            "{field} must be finite, got {v:?}"
        )))
    }
}

fn valid_client(client: Option<&str>) -> Result<(), Error> {
    match client {
        None => Ok(()),
        Some(name) => {
            check_key_segment(name).map_err(|e| Error::bad_request(format!("client: {e}")))
        }
    }
}

/// `P/cmd/param`: named parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum ParamCmd {
    /// Applied together at one step boundary, or none is.
    Set { values: BTreeMap<String, WireValue> },
    /// Current values (as a query only); every parameter when `names` is absent.
    Get {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        names: Option<Vec<String>>,
    },
}

impl ParamCmd {
    /// Checks the shape: a `set` names at least one parameter. Names, types and ranges are the
    /// parameter table's to check.
    pub fn validate(&self) -> Result<(), Error> {
        match self {
            ParamCmd::Set { values } if values.is_empty() => {
                Err(Error::bad_request("set needs at least one value"))
            }
            _ => Ok(()),
        }
    }
}

/// `P/cmd/control`: run control.
///
/// The argument-less commands are empty struct variants rather than unit variants on purpose:
/// serde ignores extra fields next to the tag of an internally tagged unit variant, so
/// `{op: "pause", typo: 1}` would pass unnoticed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum ControlCmd {
    Pause {},
    Resume {},
    /// Back to the scene's `t = 0`.
    Reset {},
    /// Only while paused.
    Step {
        #[serde(default = "one_step")]
        n: u64,
    },
    /// Run, then pause at the first tick with time `>= t`.
    RunUntil {
        t: f64,
    },
}

fn one_step() -> u64 {
    1
}

impl ControlCmd {
    /// Checks what can be checked without the loop's state: `n >= 1`, a finite `t`.
    pub fn validate(&self) -> Result<(), Error> {
        match self {
            ControlCmd::Step { n: 0 } => Err(Error::out_of_range("n must be at least 1")),
            ControlCmd::RunUntil { t } if !t.is_finite() => {
                Err(Error::out_of_range(format!("t must be finite, got {t}")))
            }
            _ => Ok(()),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Parameter values
// ---------------------------------------------------------------------------------------------

/// A parameter value on the wire: a bool, an integer, a float, a string or an `[x, y, z]`.
///
/// Integers and floats stay apart (`1` is `Int`, `1.0` is `Float`); use [`WireValue::as_f64`]
/// to read a float parameter that a client may have written as an integer. An array of three
/// numbers, integers or floats, is a `Vec3`.
#[derive(Debug, Clone, PartialEq)]
pub enum WireValue {
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Vec3(Vec3),
}

impl WireValue {
    /// The name of the value's type, for error messages.
    pub fn type_name(&self) -> &'static str {
        match self {
            WireValue::Bool(_) => "bool",
            WireValue::Int(_) => "integer",
            WireValue::Float(_) => "float",
            WireValue::Str(_) => "string",
            WireValue::Vec3(_) => "vector",
        }
    }

    /// A float, or an integer read as a float.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            WireValue::Float(x) => Some(x),
            WireValue::Int(i) => Some(i as f64),
            _ => None,
        }
    }

    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            WireValue::Int(i) => Some(i),
            _ => None,
        }
    }

    pub fn as_bool(&self) -> Option<bool> {
        match *self {
            WireValue::Bool(b) => Some(b),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            WireValue::Str(s) => Some(s),
            _ => None,
        }
    }

    pub fn as_vec3(&self) -> Option<Vec3> {
        match *self {
            WireValue::Vec3(v) => Some(v),
            _ => None,
        }
    }

    /// False for a NaN or infinite float or vector component.
    pub fn is_finite(&self) -> bool {
        match self {
            WireValue::Float(x) => x.is_finite(),
            WireValue::Vec3(v) => v.iter().all(|c| c.is_finite()),
            _ => true,
        }
    }
}

impl From<bool> for WireValue {
    fn from(b: bool) -> Self {
        WireValue::Bool(b)
    }
}

impl From<i64> for WireValue {
    fn from(i: i64) -> Self {
        WireValue::Int(i)
    }
}

impl From<f64> for WireValue {
    fn from(x: f64) -> Self {
        WireValue::Float(x)
    }
}

impl From<&str> for WireValue {
    fn from(s: &str) -> Self {
        WireValue::Str(s.to_owned())
    }
}

impl From<String> for WireValue {
    fn from(s: String) -> Self {
        WireValue::Str(s)
    }
}

impl From<Vec3> for WireValue {
    fn from(v: Vec3) -> Self {
        WireValue::Vec3(v)
    }
}

impl Serialize for WireValue {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            WireValue::Bool(b) => serializer.serialize_bool(*b),
            WireValue::Int(i) => serializer.serialize_i64(*i),
            WireValue::Float(x) => serializer.serialize_f64(*x),
            WireValue::Str(s) => serializer.serialize_str(s),
            WireValue::Vec3(v) => v.serialize(serializer),
        }
    }
}

// Written by hand rather than `#[serde(untagged)]`: an untagged enum reports every mismatch as
// "data did not match any variant", and a three-element check needs the exact length.
impl<'de> Deserialize<'de> for WireValue {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_any(WireValueVisitor)
    }
}

struct WireValueVisitor;

impl<'de> Visitor<'de> for WireValueVisitor {
    type Value = WireValue;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a bool, an integer, a float, a string or an [x, y, z] array of numbers")
    }

    fn visit_bool<E: de::Error>(self, b: bool) -> Result<WireValue, E> {
        Ok(WireValue::Bool(b))
    }

    fn visit_i64<E: de::Error>(self, i: i64) -> Result<WireValue, E> {
        Ok(WireValue::Int(i))
    }

    fn visit_u64<E: de::Error>(self, u: u64) -> Result<WireValue, E> {
        i64::try_from(u)
            .map(WireValue::Int)
            .map_err(|_| E::invalid_value(de::Unexpected::Unsigned(u), &"an integer below 2^63"))
    }

    fn visit_f64<E: de::Error>(self, x: f64) -> Result<WireValue, E> {
        Ok(WireValue::Float(x))
    }

    fn visit_str<E: de::Error>(self, s: &str) -> Result<WireValue, E> {
        Ok(WireValue::Str(s.to_owned()))
    }

    fn visit_string<E: de::Error>(self, s: String) -> Result<WireValue, E> {
        Ok(WireValue::Str(s))
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<WireValue, A::Error> {
        const EXPECTED: &str = "an [x, y, z] array of 3 numbers";
        let mut v = [0.0; 3];
        for (i, c) in v.iter_mut().enumerate() {
            *c = seq
                .next_element::<f64>()?
                .ok_or_else(|| de::Error::invalid_length(i, &EXPECTED))?;
        }
        let mut len = 3;
        while seq.next_element::<IgnoredAny>()?.is_some() {
            len += 1;
        }
        if len != 3 {
            return Err(de::Error::invalid_length(len, &EXPECTED));
        }
        Ok(WireValue::Vec3(v))
    }
}

// ---------------------------------------------------------------------------------------------
// Queries
// ---------------------------------------------------------------------------------------------

/// `P/info`: what this daemon simulates and how to talk to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// Always [`PROTOCOL_VERSION`].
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
    /// Protocol additions this daemon speaks ([`ADDITIONS`]); old clients ignore it.
    #[serde(default)]
    pub additions: Vec<String>,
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

// ---------------------------------------------------------------------------------------------
// Key space
// ---------------------------------------------------------------------------------------------

/// The keys of one daemon: `P = <prefix>/<sim>` and everything under it (PROTOCOL.md, "Key
/// space").
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeySpace {
    root: String,
    state: String,
    stats: String,
    events: String,
    force: String,
    param: String,
    control: String,
    info: String,
    snapshot: String,
    alive: String,
    clients: String,
}

impl KeySpace {
    /// `prefix` may have several segments (`lab/particled`); `sim` is exactly one. Neither may
    /// hold wildcards or characters Zenoh reserves.
    pub fn new(prefix: &str, sim: &str) -> Result<Self, ProtocolError> {
        check_key_prefix(prefix)?;
        check_key_segment(sim)?;
        let root = format!("{prefix}/{sim}");
        let key = |suffix: &str| format!("{root}/{suffix}");
        Ok(KeySpace {
            state: key("state"),
            stats: key("stats"),
            events: key("events"),
            force: key("cmd/force"),
            param: key("cmd/param"),
            control: key("cmd/control"),
            info: key("info"),
            snapshot: key("snapshot"),
            alive: key("alive"),
            clients: key("clients/*"),
            root,
        })
    }

    /// `P` itself.
    pub fn root(&self) -> &str {
        &self.root
    }

    pub fn state(&self) -> &str {
        &self.state
    }

    pub fn stats(&self) -> &str {
        &self.stats
    }

    pub fn events(&self) -> &str {
        &self.events
    }

    pub fn force(&self) -> &str {
        &self.force
    }

    pub fn param(&self) -> &str {
        &self.param
    }

    pub fn control(&self) -> &str {
        &self.control
    }

    pub fn info(&self) -> &str {
        &self.info
    }

    pub fn snapshot(&self) -> &str {
        &self.snapshot
    }

    /// The daemon's liveliness token.
    pub fn alive(&self) -> &str {
        &self.alive
    }

    /// `P/clients/*`: what the daemon's liveliness subscriber watches.
    pub fn clients(&self) -> &str {
        &self.clients
    }

    /// `P/clients/<client>`: the liveliness token a client declares.
    pub fn client(&self, client: &str) -> Result<String, ProtocolError> {
        check_key_segment(client)?;
        Ok(format!("{}/clients/{client}", self.root))
    }

    /// The client named by a key under [`KeySpace::clients`], if it is one.
    pub fn client_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let rest = key.strip_prefix(self.root.as_str())?;
        let name = rest.strip_prefix("/clients/")?;
        (!name.is_empty() && !name.contains('/')).then_some(name)
    }

    /// `info.keys`.
    pub fn keys(&self) -> Keys {
        Keys {
            state: self.state.clone(),
            stats: self.stats.clone(),
            events: self.events.clone(),
            force: self.force.clone(),
            param: self.param.clone(),
            control: self.control.clone(),
            snapshot: self.snapshot.clone(),
        }
    }
}

/// Checks that `prefix` can start a key: one or more segments, no wildcards, nothing Zenoh
/// reserves.
pub fn check_key_prefix(prefix: &str) -> Result<(), ProtocolError> {
    let bad = |reason: &str| ProtocolError::BadKey {
        key: prefix.to_owned(),
        reason: reason.to_owned(),
    };
    zenoh::key_expr::nonwild_keyexpr::new(prefix).map_err(|e| bad(&e.to_string()))?;
    if prefix.starts_with('@') {
        return Err(bad("`@` starts Zenoh's reserved key space"));
    }
    Ok(())
}

/// Checks that `segment` is exactly one key segment (a sim or client name).
pub fn check_key_segment(segment: &str) -> Result<(), ProtocolError> {
    check_key_prefix(segment)?;
    if segment.contains('/') {
        return Err(ProtocolError::BadKey {
            key: segment.to_owned(),
            reason: "must be a single key segment, without `/`".to_owned(),
        });
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Encoding and decoding
// ---------------------------------------------------------------------------------------------

/// A top-level protocol message: what [`decode`] accepts.
///
/// Every message on the wire is a map with string keys. A command is also tagged: its `op` is
/// a string. [`decode`] checks this shape before the derived deserializer runs, because the
/// derived one is more lenient than the protocol: it takes a field's or a variant's position
/// for its name (`{"op": 3}` is the fourth variant, `{"op": "run_until", 0: 5.0}` sets `t`) and
/// a MessagePack array for a map (`["pause"]` is a pause).
pub trait Message: Serialize + DeserializeOwned {
    /// The message's name in error messages.
    const NAME: &'static str;
    /// Whether the message is internally tagged by `op`.
    const TAGGED: bool = false;
}

macro_rules! messages {
    ($($ty:ident $(tagged $tagged:literal)?),* $(,)?) => {$(
        impl Message for $ty {
            const NAME: &'static str = stringify!($ty);
            $(const TAGGED: bool = $tagged;)?
        }
    )*};
}

messages! {
    State, Stats, Event, Error, Info, Snapshot,
    ForceCmd tagged true, ParamCmd tagged true, ControlCmd tagged true,
}

/// Why a payload could not be turned into a message, or a message into a payload.
///
/// Every variant is the client's fault except [`ProtocolError::Unencodable`]; [`Error::from`]
/// turns one into the `bad_request` (or `internal`) error a client receives.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error("empty payload, expected a msgpack-encoded {expected}")]
    Empty { expected: &'static str },

    #[error("payload of {size} bytes exceeds the limit of {limit} bytes")]
    TooLarge { size: usize, limit: usize },

    #[error("malformed {expected}: {error}")]
    Malformed {
        expected: &'static str,
        error: rmp_serde::decode::Error,
    },

    #[error("{count} unexpected bytes after the {expected} message")]
    TrailingBytes {
        expected: &'static str,
        count: usize,
    },

    #[error("invalid key `{key}`: {reason}")]
    BadKey { key: String, reason: String },

    #[error("cannot encode {what}: {error}")]
    Unencodable {
        what: &'static str,
        error: rmp_serde::encode::Error,
    },
}

impl From<&ProtocolError> for Error {
    fn from(e: &ProtocolError) -> Self {
        let code = match e {
            ProtocolError::Unencodable { .. } => Code::Internal,
            _ => Code::BadRequest,
        };
        Error::new(code, e.to_string())
    }
}

impl From<ProtocolError> for Error {
    fn from(e: ProtocolError) -> Self {
        Error::from(&e)
    }
}

/// Rejects a payload longer than `limit` bytes before any decoding work.
pub fn check_size(size: usize, limit: usize) -> Result<(), ProtocolError> {
    if size > limit {
        Err(ProtocolError::TooLarge { size, limit })
    } else {
        Ok(())
    }
}

/// Decodes one message that must fill the whole payload.
///
/// A payload that does not decode becomes, through [`Error::from`], an [`Error`] with code
/// [`Code::BadRequest`] whose message names the message type and quotes serde's message,
/// which names the offending field or variant.
///
/// Numbers: every `f64` field also accepts an integer (a Python client writes `1` for `1.0`);
/// integer fields reject floats and negative values. Parameter values are [`WireValue`]s,
/// which keep integers and floats apart, so a parameter's owner decides whether `100` is
/// acceptable for a float (see [`WireValue::as_f64`]).
pub fn decode<T: Message>(payload: &[u8]) -> Result<T, ProtocolError> {
    let expected = T::NAME;
    if payload.is_empty() {
        return Err(ProtocolError::Empty { expected });
    }
    let malformed = |error| ProtocolError::Malformed { expected, error };
    let mut probe = rmp_serde::Deserializer::new(payload);
    probe.set_max_depth(MAX_DEPTH);
    probe
        .deserialize_map(ShapeProbe { tagged: T::TAGGED })
        .map_err(malformed)?;

    let mut rest = payload;
    let mut de = rmp_serde::Deserializer::new(&mut rest);
    de.set_max_depth(MAX_DEPTH);
    let value = T::deserialize(&mut de).map_err(malformed)?;
    if !rest.is_empty() {
        return Err(ProtocolError::TrailingBytes {
            expected,
            count: rest.len(),
        });
    }
    Ok(value)
}

/// [`check_size`], then [`decode`].
pub fn decode_bounded<T: Message>(payload: &[u8], limit: usize) -> Result<T, ProtocolError> {
    check_size(payload.len(), limit)?;
    decode(payload)
}

/// Accepts a map whose keys are all strings and, when `tagged`, whose `op` is a string.
struct ShapeProbe {
    tagged: bool,
}

impl<'de> Visitor<'de> for ShapeProbe {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        if self.tagged {
            f.write_str("a map with string keys and a string `op`")
        } else {
            f.write_str("a map with string keys")
        }
    }

    fn visit_map<A: de::MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut op = false;
        while let Some(key) = map.next_key::<KeyName>()? {
            if self.tagged && key.0 == "op" {
                map.next_value::<OpName>()?;
                op = true;
            } else {
                map.next_value::<IgnoredAny>()?;
            }
        }
        if self.tagged && !op {
            return Err(de::Error::missing_field("op"));
        }
        Ok(())
    }
}

/// A map key that must be a string (the derived deserializers also take integers).
struct KeyName(String);

impl<'de> Deserialize<'de> for KeyName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = KeyName;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a string key")
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<KeyName, E> {
                Ok(KeyName(s.to_owned()))
            }
        }
        d.deserialize_str(V)
    }
}

/// The value of `op`, which must be a string.
struct OpName;

impl<'de> Deserialize<'de> for OpName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = OpName;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("the name of an operation, as a string")
            }
            fn visit_str<E: de::Error>(self, _: &str) -> Result<OpName, E> {
                Ok(OpName)
            }
        }
        d.deserialize_str(V)
    }
}

/// Appends `value`, encoded with field names, to `buf` (which a publisher can reuse).
pub fn encode_into<T: Serialize + ?Sized>(
    value: &T,
    buf: &mut Vec<u8>,
) -> Result<(), ProtocolError> {
    rmp_serde::encode::write_named(buf, value).map_err(|error| ProtocolError::Unencodable {
        what: std::any::type_name::<T>(),
        error,
    })
}

/// `value` encoded with field names.
///
/// # Panics
///
/// If `value`'s `Serialize` implementation fails, which the messages of this module never do
/// (every sequence has a known length and nothing nests 1024 deep); use [`encode_into`] for
/// other types.
pub fn encode<T: Serialize + ?Sized>(value: &T) -> Vec<u8> {
    let mut buf = Vec::new();
    if let Err(e) = encode_into(value, &mut buf) {
        panic!("{e}");
    }
    buf
}
#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// What a Python client's `msgpack.packb(dict)` produces: ints stay ints, floats are
    /// float64, strings are str.
    fn python(value: serde_json::Value) -> Vec<u8> {
        rmp_serde::to_vec_named(&value).expect("a JSON value always encodes")
    }

    fn bad_request<T: Message + fmt::Debug>(payload: &[u8]) -> String {
        let err = decode::<T>(payload).expect_err("payload should be rejected");
        let wire = Error::from(&err);
        assert_eq!(wire.code, Code::BadRequest, "{wire}");
        wire.message
    }

    fn round_trip<T>(value: &T)
    where
        T: Message + PartialEq + fmt::Debug,
    {
        let back: T = decode(&encode(value)).expect("round trip");
        assert_eq!(&back, value);
    }

    #[test]
    fn every_command_round_trips() {
        let force = [
            ForceCmd::Set {
                id: "wind".into(),
                particles: vec![0, 3],
                force: [1.0, -2.5, 0.0],
                client: Some("alice".into()),
            },
            ForceCmd::Drag {
                id: "mouse".into(),
                particle: 2,
                target: [0.5, 1.0, -1.0],
                stiffness: 400.0,
                damping_ratio: 0.5,
                client: None,
            },
            ForceCmd::Impulse {
                particles: vec![1],
                force: [0.0, 10.0, 0.0],
            },
            ForceCmd::Clear { id: None },
            ForceCmd::Clear {
                id: Some("wind".into()),
            },
        ];
        force.iter().for_each(round_trip);

        let mut values = BTreeMap::new();
        values.insert("dt".to_owned(), WireValue::Float(0.001));
        values.insert("integrator".to_owned(), WireValue::from("rk4"));
        values.insert("integrator.cg_max_iter".to_owned(), WireValue::Int(200));
        values.insert("gravity.g".to_owned(), WireValue::Vec3([0.0, -9.81, 0.0]));
        values.insert("floor.enabled".to_owned(), WireValue::Bool(false));
        let param = [
            ParamCmd::Set { values },
            ParamCmd::Get { names: None },
            ParamCmd::Get {
                names: Some(vec!["dt".into()]),
            },
        ];
        param.iter().for_each(round_trip);

        let control = [
            ControlCmd::Pause {},
            ControlCmd::Resume {},
            ControlCmd::Reset {},
            ControlCmd::Step { n: 7 },
            ControlCmd::RunUntil { t: 2.5 },
        ];
        control.iter().for_each(round_trip);
    }

    #[test]
    fn every_reply_and_publication_round_trips() {
        round_trip(&State {
            tick: 12,
            t: 0.012,
            x: vec![[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]],
            v: Some(vec![[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]]),
        });
        round_trip(&State {
            tick: 0,
            t: 0.0,
            x: vec![],
            v: None,
        });
        let q = Quantiles {
            p50: 12.0,
            p99: 40.5,
            max: 88.0,
        };
        round_trip(&Stats {
            tick: 1000,
            t: 1.0,
            paused: false,
            integrator: "implicit_euler".into(),
            dt: 0.001,
            rtf_target: 1.0,
            rtf: 0.998,
            step_us: q,
            late_us: q,
            missed: 3,
            deriv_evals: 1,
            cg: Some(Cg {
                iters: 14,
                residual: 3e-9,
            }),
            newton: Some(Newton {
                iters: 3,
                backtracks: 1,
                converged: false,
                residual: 2.5e-4,
                unconverged: 7,
            }),
            energy: Energy {
                kinetic: 1.0,
                potential: -2.0,
                total: -1.0,
            },
            particles: 100,
        });
        round_trip(
            &Event::new(5, 0.005, EventKind::Rejected)
                .with_key("particled/line/cmd/control")
                .with_cmd(&ControlCmd::Step { n: 2 })
                .with_reason("incorrect_state: step only while paused")
                .with_detail("code", "incorrect_state"),
        );
        round_trip(&Event::new(9, 0.009, EventKind::Blowup));
        round_trip(&Error::out_of_range("penalty.k must be positive"));
        let keys = KeySpace::new("particled", "line").expect("valid names");
        round_trip(&Info {
            protocol: PROTOCOL_VERSION,
            name: "line".into(),
            version: "0.1.0".into(),
            particles: 1,
            integrators: vec!["euler".into(), "rk4".into()],
            integrator: "rk4".into(),
            dt: 0.01,
            rtf_target: 1.0,
            additions: ADDITIONS.iter().map(|a| a.to_string()).collect(),
            params: vec![
                ParamInfo {
                    name: "penalty.k".into(),
                    kind: ParamKind::Float,
                    value: WireValue::Float(1000.0),
                    min: Some(WireValue::Float(0.0)),
                    max: None,
                    doc: "penalty stiffness".into(),
                },
                ParamInfo {
                    name: "integrator.cg_max_iter".into(),
                    kind: ParamKind::Int,
                    value: WireValue::Int(100),
                    min: Some(WireValue::Int(1)),
                    max: Some(WireValue::Int(100_000)),
                    doc: "CG iteration cap".into(),
                },
            ],
            keys: keys.keys(),
        });
        let mut params = BTreeMap::new();
        params.insert("dt".to_owned(), WireValue::Float(0.01));
        round_trip(&Snapshot {
            tick: 3,
            t: 0.03,
            x: vec![[1.0, 0.0, 0.0]],
            v: vec![[0.0, 0.0, 0.0]],
            params,
            forces: vec![ForceCmd::Drag {
                id: "mouse".into(),
                particle: 0,
                target: [0.0, 0.0, 0.0],
                stiffness: 100.0,
                damping_ratio: 1.0,
                client: Some("bob".into()),
            }],
        });
    }

    #[test]
    fn messages_are_maps_with_field_names() {
        let doc: serde_json::Value = rmp_serde::from_slice(&encode(&ControlCmd::Step { n: 3 }))
            .expect("msgpack map decodes as a document");
        assert_eq!(doc, json!({"op": "step", "n": 3}));

        let doc: serde_json::Value =
            rmp_serde::from_slice(&encode(&ControlCmd::Pause {})).expect("decodes");
        assert_eq!(doc, json!({"op": "pause"}));

        // Optional fields are left out, not sent as nil.
        let doc: serde_json::Value = rmp_serde::from_slice(&encode(&State {
            tick: 1,
            t: 0.5,
            x: vec![[1.0, 2.0, 3.0]],
            v: None,
        }))
        .expect("decodes");
        assert_eq!(doc, json!({"tick": 1, "t": 0.5, "x": [[1.0, 2.0, 3.0]]}));

        let doc: serde_json::Value =
            rmp_serde::from_slice(&encode(&Error::unsupported("no"))).expect("decodes");
        assert_eq!(doc, json!({"code": "unsupported", "message": "no"}));
    }

    #[test]
    fn hand_written_msgpack_decodes() {
        // {"op": "pause"}: fixmap(1), fixstr(2) "op", fixstr(5) "pause".
        let bytes = [0x81, 0xa2, b'o', b'p', 0xa5, b'p', b'a', b'u', b's', b'e'];
        assert_eq!(
            decode::<ControlCmd>(&bytes).expect("decodes"),
            ControlCmd::Pause {}
        );
        // {"op": "run_until", "t": 2}: the time as a positive fixint.
        let mut bytes = vec![0x82, 0xa2, b'o', b'p', 0xa9];
        bytes.extend_from_slice(b"run_until");
        bytes.extend_from_slice(&[0xa1, b't', 0x02]);
        assert_eq!(
            decode::<ControlCmd>(&bytes).expect("decodes"),
            ControlCmd::RunUntil { t: 2.0 }
        );
    }

    #[test]
    fn python_dicts_decode_and_integers_fill_float_fields() {
        let cmd: ForceCmd = decode(&python(json!({
            "op": "drag", "id": "mouse", "particle": 0,
            "target": [1, 2, 3], "stiffness": 100, "client": "alice"
        })))
        .expect("a Python dict with integer floats decodes");
        assert_eq!(
            cmd,
            ForceCmd::Drag {
                id: "mouse".into(),
                particle: 0,
                target: [1.0, 2.0, 3.0],
                stiffness: 100.0,
                damping_ratio: 1.0,
                client: Some("alice".into()),
            }
        );

        let cmd: ForceCmd = decode(&python(json!({
            "op": "set", "id": "push", "particles": [0, 1, 2], "force": [0, -1.5, 0]
        })))
        .expect("decodes");
        assert_eq!(
            cmd,
            ForceCmd::Set {
                id: "push".into(),
                particles: vec![0, 1, 2],
                force: [0.0, -1.5, 0.0],
                client: None,
            }
        );

        let cmd: ControlCmd = decode(&python(json!({"op": "run_until", "t": 3}))).expect("decodes");
        assert_eq!(cmd, ControlCmd::RunUntil { t: 3.0 });

        // A nil for an optional field is the same as leaving it out.
        let cmd: ForceCmd = decode(&python(json!({"op": "clear", "id": null}))).expect("decodes");
        assert_eq!(cmd, ForceCmd::Clear { id: None });

        // Outside an enum too: a plain struct's f64 takes an integer.
        let state: State =
            decode(&python(json!({"tick": 1, "t": 2, "x": [[1, 2, 3]]}))).expect("decodes");
        assert_eq!(
            state,
            State {
                tick: 1,
                t: 2.0,
                x: vec![[1.0, 2.0, 3.0]],
                v: None
            }
        );
    }

    #[test]
    fn parameter_values_keep_their_type() {
        let cmd: ParamCmd = decode(&python(json!({
            "op": "set",
            "values": {
                "penalty.k": 1000, "dt": 0.001, "integrator": "rk4",
                "floor.enabled": true, "gravity.g": [0, -9.81, 0],
                "big": -5
            }
        })))
        .expect("decodes");
        let ParamCmd::Set { values } = cmd else {
            panic!("expected set, got {cmd:?}");
        };
        assert_eq!(values["penalty.k"], WireValue::Int(1000));
        assert_eq!(values["penalty.k"].as_f64(), Some(1000.0));
        assert_eq!(values["dt"], WireValue::Float(0.001));
        assert_eq!(values["dt"].as_i64(), None);
        assert_eq!(values["integrator"], WireValue::from("rk4"));
        assert_eq!(values["floor.enabled"], WireValue::Bool(true));
        assert_eq!(values["gravity.g"], WireValue::Vec3([0.0, -9.81, 0.0]));
        assert_eq!(values["big"], WireValue::Int(-5));
    }

    #[test]
    fn parameter_values_of_other_shapes_are_rejected() {
        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "set", "values": {"gravity.g": [0, -9.81]}
        })));
        assert!(message.contains("invalid length 2"), "{message}");

        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "set", "values": {"gravity.g": [0, -9.81, 0, 1]}
        })));
        assert!(message.contains("invalid length 4"), "{message}");

        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "set", "values": {"x": {"nested": 1}}
        })));
        assert!(message.contains("a bool, an integer, a float"), "{message}");

        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "set", "values": {"x": u64::MAX}
        })));
        assert!(message.contains("below 2^63"), "{message}");

        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "set", "values": {"x": ["a", 1, 2]}
        })));
        assert!(message.contains("invalid type: string"), "{message}");
    }

    #[test]
    fn defaults_are_applied() {
        let cmd: ControlCmd = decode(&python(json!({"op": "step"}))).expect("decodes");
        assert_eq!(cmd, ControlCmd::Step { n: 1 });

        let cmd: ForceCmd = decode(&python(json!({
            "op": "drag", "id": "m", "particle": 1, "target": [0, 0, 0], "stiffness": 50.0
        })))
        .expect("decodes");
        assert!(
            matches!(cmd, ForceCmd::Drag { damping_ratio, client: None, .. } if damping_ratio == 1.0)
        );

        let cmd: ParamCmd = decode(&python(json!({"op": "get"}))).expect("decodes");
        assert_eq!(cmd, ParamCmd::Get { names: None });

        let cmd: ForceCmd = decode(&python(json!({"op": "clear"}))).expect("decodes");
        assert_eq!(cmd, ForceCmd::Clear { id: None });
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let message = bad_request::<ForceCmd>(&python(json!({
            "op": "drag", "id": "m", "particle": 1, "target": [0, 0, 0],
            "stiffness": 50.0, "dampingratio": 0.5
        })));
        assert!(
            message.contains("unknown field `dampingratio`"),
            "{message}"
        );
        assert!(message.starts_with("malformed ForceCmd: "), "{message}");

        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "get", "name": ["dt"]
        })));
        assert!(message.contains("unknown field `name`"), "{message}");

        // The argument-less variants too: this is why they are `Pause {}`, not `Pause`.
        let message = bad_request::<ControlCmd>(&python(json!({"op": "pause", "now": true})));
        assert!(message.contains("unknown field `now`"), "{message}");
        let message = bad_request::<ControlCmd>(&python(json!({"op": "step", "m": 3})));
        assert!(message.contains("unknown field `m`"), "{message}");
    }

    #[test]
    fn unknown_and_missing_ops_are_rejected() {
        let message = bad_request::<ControlCmd>(&python(json!({"op": "paus"})));
        assert!(message.contains("unknown variant `paus`"), "{message}");
        assert!(
            message.contains("run_until"),
            "lists the valid ops: {message}"
        );

        let message = bad_request::<ControlCmd>(&python(json!({"n": 3})));
        assert!(message.contains("missing field `op`"), "{message}");

        // The derived deserializer alone would take 3 as the index of `clear`.
        let message = bad_request::<ForceCmd>(&python(json!({"op": 3})));
        assert!(
            message.contains("invalid type: integer `3`, expected the name of an operation"),
            "{message}"
        );
    }

    #[test]
    fn payloads_that_are_not_maps_with_string_keys_are_rejected() {
        // The derived deserializer alone would read an array as the fields in order.
        let message = bad_request::<ControlCmd>(&python(json!(["pause"])));
        assert!(message.contains("invalid type: sequence"), "{message}");
        let message = bad_request::<State>(&python(json!([1, 0.5, [[0, 0, 0]]])));
        assert!(message.contains("invalid type: sequence"), "{message}");

        // ...and an integer key as the index of a field: here 0 would be `t`.
        let mut bytes = vec![0x82, 0xa2, b'o', b'p', 0xa9];
        bytes.extend_from_slice(b"run_until");
        bytes.extend_from_slice(&[0x00, 0x05]);
        let message = bad_request::<ControlCmd>(&bytes);
        assert!(
            message.contains("invalid type: integer `0`, expected a string key"),
            "{message}"
        );

        let message = bad_request::<ControlCmd>(&python(json!("pause")));
        assert!(
            message.contains("invalid type: string \"pause\""),
            "{message}"
        );
    }

    #[test]
    fn wrong_types_and_missing_fields_are_rejected() {
        let message = bad_request::<ForceCmd>(&python(json!({
            "op": "set", "id": "w", "particles": [0], "force": "up"
        })));
        assert!(message.contains("invalid type: string \"up\""), "{message}");

        let message = bad_request::<ForceCmd>(&python(json!({
            "op": "set", "id": "w", "particles": [-1], "force": [0, 0, 0]
        })));
        assert!(message.contains("invalid value: integer `-1`"), "{message}");

        let message = bad_request::<ForceCmd>(&python(json!({
            "op": "set", "id": "w", "particles": [0.5], "force": [0, 0, 0]
        })));
        assert!(
            message.contains("invalid type: floating point `0.5`"),
            "{message}"
        );

        let message = bad_request::<ForceCmd>(&python(json!({
            "op": "set", "id": "w", "particles": [0], "force": [0, 0]
        })));
        assert!(message.contains("invalid length 2"), "{message}");

        let message = bad_request::<ControlCmd>(&python(json!({"op": "step", "n": 1.5})));
        assert!(message.contains("floating point `1.5`"), "{message}");

        let message = bad_request::<ControlCmd>(&python(json!({"op": "run_until"})));
        assert!(message.contains("missing field `t`"), "{message}");
    }

    #[test]
    fn payloads_that_are_not_one_message_are_rejected() {
        let message = bad_request::<ControlCmd>(&[]);
        assert_eq!(
            message,
            "empty payload, expected a msgpack-encoded ControlCmd"
        );

        let mut two = encode(&ControlCmd::Pause {});
        let second = encode(&ControlCmd::Resume {});
        two.extend(&second);
        let message = bad_request::<ControlCmd>(&two);
        assert_eq!(
            message,
            format!(
                "{} unexpected bytes after the ControlCmd message",
                second.len()
            )
        );

        let truncated = &encode(&ControlCmd::RunUntil { t: 1.0 })[..6];
        let message = bad_request::<ControlCmd>(truncated);
        assert!(message.starts_with("malformed ControlCmd"), "{message}");

        let message = bad_request::<ControlCmd>(b"{\"op\": \"pause\"}");
        assert!(
            message.starts_with("malformed ControlCmd"),
            "JSON is not msgpack: {message}"
        );
    }

    #[test]
    fn oversized_payloads_are_rejected_before_decoding() {
        let payload = encode(&ControlCmd::Pause {});
        assert!(decode_bounded::<ControlCmd>(&payload, payload.len()).is_ok());
        let err =
            decode_bounded::<ControlCmd>(&payload, payload.len() - 1).expect_err("one byte over");
        assert!(matches!(
            err,
            ProtocolError::TooLarge { size: 10, limit: 9 }
        ));
        assert_eq!(
            Error::from(err),
            Error::bad_request("payload of 10 bytes exceeds the limit of 9 bytes")
        );
        assert!(check_size(0, 0).is_ok());
    }

    #[test]
    fn deep_nesting_is_rejected() {
        let mut nested = json!(1);
        for _ in 0..100 {
            nested = json!([nested]);
        }
        let payload = python(json!({"op": "set", "values": {"x": nested}}));
        let message = bad_request::<ParamCmd>(&payload);
        assert!(message.contains("depth limit exceeded"), "{message}");
    }

    #[test]
    fn validation_checks_shapes_the_decoder_cannot() {
        let drag = |stiffness: f64, damping_ratio: f64| ForceCmd::Drag {
            id: "m".into(),
            particle: 0,
            target: [0.0; 3],
            stiffness,
            damping_ratio,
            client: None,
        };
        assert_eq!(drag(10.0, 0.0).validate(), Ok(()));
        assert_eq!(
            drag(0.0, 1.0).validate().map_err(|e| e.code),
            Err(Code::OutOfRange)
        );
        assert_eq!(
            drag(f64::NAN, 1.0).validate().map_err(|e| e.code),
            Err(Code::OutOfRange)
        );
        assert_eq!(
            drag(10.0, -0.1).validate().map_err(|e| e.code),
            Err(Code::OutOfRange)
        );

        let set = |id: &str, particles: Vec<u32>, client: Option<&str>| ForceCmd::Set {
            id: id.into(),
            particles,
            force: [0.0, 1.0, 0.0],
            client: client.map(Into::into),
        };
        assert_eq!(set("w", vec![0], Some("alice")).validate(), Ok(()));
        assert_eq!(
            set("", vec![0], None).validate().map_err(|e| e.code),
            Err(Code::BadRequest)
        );
        assert_eq!(
            set("w", vec![], None).validate().map_err(|e| e.code),
            Err(Code::BadRequest)
        );
        assert_eq!(
            set("w", vec![0], Some("a/b"))
                .validate()
                .map_err(|e| e.code),
            Err(Code::BadRequest)
        );
        assert_eq!(
            set("w", vec![0], Some("*")).validate().map_err(|e| e.code),
            Err(Code::BadRequest)
        );
        let impulse = ForceCmd::Impulse {
            particles: vec![0],
            force: [f64::INFINITY, 0.0, 0.0],
        };
        assert_eq!(
            impulse.validate().map_err(|e| e.code),
            Err(Code::OutOfRange)
        );

        assert_eq!(ControlCmd::Step { n: 1 }.validate(), Ok(()));
        assert_eq!(
            ControlCmd::Step { n: 0 }.validate().map_err(|e| e.code),
            Err(Code::OutOfRange)
        );
        assert_eq!(
            ControlCmd::RunUntil { t: f64::NAN }
                .validate()
                .map_err(|e| e.code),
            Err(Code::OutOfRange)
        );
        assert_eq!(
            ParamCmd::Set {
                values: BTreeMap::new()
            }
            .validate()
            .map_err(|e| e.code),
            Err(Code::BadRequest)
        );
    }

    #[test]
    fn force_ids_and_clients() {
        let drag: ForceCmd = decode(&python(json!({
            "op": "drag", "id": "m", "particle": 1, "target": [0, 0, 0],
            "stiffness": 5, "client": "c1"
        })))
        .expect("decodes");
        assert_eq!(drag.id(), Some("m"));
        assert_eq!(drag.client(), Some("c1"));
        let clear = ForceCmd::Clear { id: None };
        assert_eq!(clear.id(), None);
        assert_eq!(clear.client(), None);
    }

    #[test]
    fn key_space_follows_the_protocol() {
        let keys = KeySpace::new("particled", "line").expect("valid");
        assert_eq!(keys.root(), "particled/line");
        assert_eq!(keys.state(), "particled/line/state");
        assert_eq!(keys.stats(), "particled/line/stats");
        assert_eq!(keys.events(), "particled/line/events");
        assert_eq!(keys.force(), "particled/line/cmd/force");
        assert_eq!(keys.param(), "particled/line/cmd/param");
        assert_eq!(keys.control(), "particled/line/cmd/control");
        assert_eq!(keys.info(), "particled/line/info");
        assert_eq!(keys.snapshot(), "particled/line/snapshot");
        assert_eq!(keys.alive(), "particled/line/alive");
        assert_eq!(keys.clients(), "particled/line/clients/*");
        assert_eq!(
            keys.client("alice").expect("valid"),
            "particled/line/clients/alice"
        );
        assert_eq!(
            keys.client_of("particled/line/clients/alice"),
            Some("alice")
        );
        assert_eq!(keys.client_of("particled/other/clients/alice"), None);
        assert_eq!(keys.client_of("particled/line/clients/a/b"), None);
        assert_eq!(keys.keys().snapshot, "particled/line/snapshot");

        let nested = KeySpace::new("lab/particled", "cloth").expect("multi-segment prefix");
        assert_eq!(nested.control(), "lab/particled/cloth/cmd/control");

        for (prefix, sim) in [
            ("particled", "a/b"),
            ("particled", "*"),
            ("particled", ""),
            ("particled/", "x"),
            ("parti**", "x"),
            ("@admin", "x"),
            ("particled", "x?y"),
            ("particled", "x#y"),
        ] {
            assert!(
                matches!(
                    KeySpace::new(prefix, sim),
                    Err(ProtocolError::BadKey { .. })
                ),
                "{prefix:?} / {sim:?} should be rejected"
            );
        }
    }

    #[test]
    fn wire_values_read_as_what_they_hold() {
        assert_eq!(WireValue::Int(3).as_f64(), Some(3.0));
        assert_eq!(WireValue::Float(3.5).as_f64(), Some(3.5));
        assert_eq!(WireValue::Bool(true).as_f64(), None);
        assert_eq!(WireValue::from("rk4").as_str(), Some("rk4"));
        assert_eq!(
            WireValue::Vec3([1.0, 2.0, 3.0]).as_vec3(),
            Some([1.0, 2.0, 3.0])
        );
        assert!(!WireValue::Float(f64::NAN).is_finite());
        assert!(!WireValue::Vec3([0.0, f64::INFINITY, 0.0]).is_finite());
        assert!(WireValue::Int(i64::MAX).is_finite());
        assert_eq!(WireValue::Int(1).type_name(), "integer");
    }
}
