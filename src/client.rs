//! A client of a running daemon: the shared connection options, acknowledged commands, and the CLI's output lines.
//!
//! [`ConnectArgs`] is the one set of connection options every client verb of the `particled`
//! binary flattens into its arguments; [`ConnectArgs::zenoh_config`] is the one place they
//! become a `zenoh::Config`. [`Client::connect`] opens the session and finds the simulation
//! (by `get <prefix>/*/info` unless `--sim` names it); its methods send commands as
//! acknowledged queries (PROTOCOL.md: the payload of a `get`), so each returns the [`Event`]
//! saying at which tick the command took effect, or the daemon's [`protocol::Error`].
//!
//! The `*_line` and `*_text` functions format what the verbs print; they are here, not in
//! `main`, so that other programs and the unit tests can use them.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use serde::de::DeserializeOwned;
use serde::Serialize;
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::{ConsolidationMode, QueryTarget, ReplyError};
use zenoh::sample::Sample;
use zenoh::Session;

use crate::daemon::bus::{self, msgpack, BusError, BusOptions, Mode};
use crate::daemon::protocol::{
    self, ControlCmd, Event, EventKind, ForceCmd, Info, KeySpace, Message, ParamCmd, ParamInfo,
    ParamKind, ProtocolError, Snapshot, State, Stats, Vec3, WireValue,
};

/// The endpoint `particled run` listens on, and clients connect to, by default.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// The default `--prefix`: the first segment(s) of every key.
pub const DEFAULT_PREFIX: &str = "particled";

/// How to reach a daemon: the connection options of every client verb.
///
/// Without `--zenoh`, the session is a Zenoh client of `--connect` (default
/// `tcp/127.0.0.1:7447`, where `particled run` listens), without multicast scouting. With
/// `--zenoh FILE`, the file decides, and `--connect` and `--listen` replace its endpoints.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct ConnectArgs {
    /// Zenoh configuration (JSON5, see config/zenoh/); without it, a Zenoh client of
    /// --connect with multicast scouting off.
    #[arg(long, value_name = "FILE.json5", global = true)]
    pub zenoh: Option<PathBuf>,
    /// Endpoint to connect to (repeatable) [default: tcp/127.0.0.1:7447 without --zenoh].
    #[arg(long, value_name = "ENDPOINT", global = true)]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable); none by default without --zenoh.
    #[arg(long, value_name = "ENDPOINT", global = true)]
    pub listen: Vec<String>,
    /// First segment(s) of every key.
    #[arg(long, default_value = DEFAULT_PREFIX, global = true)]
    pub prefix: String,
    /// The simulation (the <sim> key segment); found with `get <prefix>/*/info` when absent,
    /// which needs exactly one simulation to answer.
    #[arg(long, value_name = "NAME", global = true)]
    pub sim: Option<String>,
    /// How long to wait for each reply, in seconds (`ctl step` and `ctl run-until` reply only
    /// when done: give long runs more).
    #[arg(long, value_name = "SECONDS", default_value = "5", value_parser = parse_seconds, global = true)]
    pub timeout: Duration,
}

impl Default for ConnectArgs {
    fn default() -> Self {
        ConnectArgs {
            zenoh: None,
            connect: Vec::new(),
            listen: Vec::new(),
            prefix: DEFAULT_PREFIX.to_string(),
            sim: None,
            timeout: Duration::from_secs(5),
        }
    }
}

impl ConnectArgs {
    /// The options for [`bus::zenoh_config`]: the defaults above filled in.
    pub fn bus_options(&self) -> BusOptions {
        let mut options = BusOptions {
            config_file: self.zenoh.clone(),
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            ..BusOptions::default()
        };
        if self.zenoh.is_none() {
            // A client of the daemon's peer: it talks to that one session, which routes for
            // it, and opening fails at once when nothing answers there. A peer would also
            // wait to reach every other peer the daemon knows of, such as other clients.
            options.mode = Some(Mode::Client);
            if options.connect.is_empty() {
                options.connect = vec![DEFAULT_ENDPOINT.to_string()];
            }
            options.multicast_scouting = Some(false);
        }
        options
    }

    /// The Zenoh configuration these options describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, ClientError> {
        Ok(bus::zenoh_config(&self.bus_options())?)
    }

    /// Where the daemon is looked for, for messages: the endpoints, or the file.
    pub fn place(&self) -> String {
        let options = self.bus_options();
        match (&options.config_file, options.connect.is_empty()) {
            (_, false) => options.connect.join(", "),
            (Some(file), true) => format!("the network of {}", file.display()),
            (None, true) => DEFAULT_ENDPOINT.to_string(),
        }
    }
}

/// Parses a positive, finite number of seconds.
pub fn parse_seconds(s: &str) -> Result<Duration, String> {
    let secs: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("expected a number of seconds, got `{s}`"))?;
    if !(secs.is_finite() && secs > 0.0) {
        return Err(format!("must be a positive number of seconds, got {s}"));
    }
    Duration::try_from_secs_f64(secs).map_err(|e| format!("{s} s: {e}"))
}

/// Why a client request did not produce what was asked.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The daemon answered with an error (a `reply_err` carrying an [`protocol::Error`]).
    #[error("{0}")]
    Rejected(protocol::Error),

    #[error(transparent)]
    Bus(#[from] BusError),

    #[error("invalid key: {0}")]
    Key(#[from] ProtocolError),

    #[error("no daemon found at {place}: {message}")]
    Unreachable { place: String, message: String },

    #[error("no daemon found at {place} (nothing answered {key})")]
    NoDaemon { place: String, key: String },

    #[error("several simulations answer at {place}: {}; choose one with --sim", names.join(", "))]
    Ambiguous { place: String, names: Vec<String> },

    #[error("nothing answered {key} at {place}: is a daemon simulating '{sim}' running?")]
    NoReply {
        key: String,
        sim: String,
        place: String,
    },

    #[error(
        "no reply on {key} within {} s; the command may still take effect (--timeout gives more time)",
        .timeout.as_secs_f64()
    )]
    Timeout { key: String, timeout: Duration },

    #[error("undecodable reply on {key}: {message}")]
    Decode { key: String, message: String },

    #[error("zenoh: {0}")]
    Zenoh(String),
}

impl ClientError {
    /// The daemon's error, if the daemon answered with one.
    pub fn rejection(&self) -> Option<&protocol::Error> {
        match self {
            ClientError::Rejected(e) => Some(e),
            _ => None,
        }
    }

    /// The CLI's exit status: 2 when the daemon rejected the request, 1 for everything else
    /// (no session, no daemon, no reply).
    pub fn exit_code(&self) -> i32 {
        match self {
            ClientError::Rejected(_) => 2,
            _ => 1,
        }
    }
}

fn zenoh_error(e: impl std::fmt::Display) -> ClientError {
    ClientError::Zenoh(without_source_locations(&e.to_string()))
}

/// A Zenoh error message without the ` at /path/to/file.rs:123.` suffixes Zenoh appends.
fn without_source_locations(message: &str) -> String {
    let end = message.find(" at /").unwrap_or(message.len());
    message[..end].trim_end().to_string()
}

/// A session with one daemon, addressed by its [`KeySpace`].
pub struct Client {
    session: Session,
    sim: String,
    keys: KeySpace,
    timeout: Duration,
    place: String,
}

impl Client {
    /// Opens a session as `args` say and finds the simulation.
    pub async fn connect(args: &ConnectArgs) -> Result<Client, ClientError> {
        protocol::check_key_prefix(&args.prefix)?;
        if let Some(sim) = &args.sim {
            protocol::check_key_segment(sim)?;
        }
        let place = args.place();
        let session = match bus::open(args.zenoh_config()?).await {
            Ok(session) => session,
            Err(BusError::Open { message }) => {
                return Err(ClientError::Unreachable {
                    place,
                    message: without_source_locations(&message),
                })
            }
            Err(e) => return Err(e.into()),
        };
        let sim = match &args.sim {
            Some(sim) => sim.clone(),
            None => match discover_one(&session, &args.prefix, args.timeout, &place).await {
                Ok(sim) => sim,
                Err(e) => {
                    let _ = session.close().await;
                    return Err(e);
                }
            },
        };
        let keys = KeySpace::new(&args.prefix, &sim)?;
        Ok(Client {
            session,
            sim,
            keys,
            timeout: args.timeout,
            place,
        })
    }

    /// A client of simulation `sim` on an open session, for programs that have one.
    pub fn with_session(
        session: Session,
        prefix: &str,
        sim: &str,
        timeout: Duration,
    ) -> Result<Client, ClientError> {
        Ok(Client {
            session,
            sim: sim.to_string(),
            keys: KeySpace::new(prefix, sim)?,
            timeout,
            place: "this session's network".to_string(),
        })
    }

    /// The simulation's name, the `<sim>` key segment.
    pub fn sim(&self) -> &str {
        &self.sim
    }

    pub fn keys(&self) -> &KeySpace {
        &self.keys
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    /// `P/info`.
    pub async fn info(&self) -> Result<Info, ClientError> {
        let key = self.keys.info().to_string();
        let bytes = self.request(&key, None).await?;
        decode_message(&key, &bytes)
    }

    /// `P/snapshot`.
    pub async fn snapshot(&self) -> Result<Snapshot, ClientError> {
        let key = self.keys.snapshot().to_string();
        let bytes = self.request(&key, None).await?;
        decode_message(&key, &bytes)
    }

    /// Sends `cmd` on `key` as an acknowledged query and returns the reply's payload.
    pub async fn command_bytes<T: Serialize>(
        &self,
        key: &str,
        cmd: &T,
    ) -> Result<Vec<u8>, ClientError> {
        self.request(key, Some(protocol::encode(cmd))).await
    }

    /// Sends `cmd` on `key` as an acknowledged query; the reply is the [`Event`] saying at
    /// which tick it took effect.
    pub async fn command<T: Serialize>(&self, key: &str, cmd: &T) -> Result<Event, ClientError> {
        let bytes = self.command_bytes(key, cmd).await?;
        decode_message(key, &bytes)
    }

    pub async fn force(&self, cmd: &ForceCmd) -> Result<Event, ClientError> {
        self.command(self.keys.force(), cmd).await
    }

    pub async fn param(&self, cmd: &ParamCmd) -> Result<Event, ClientError> {
        self.command(self.keys.param(), cmd).await
    }

    pub async fn control(&self, cmd: &ControlCmd) -> Result<Event, ClientError> {
        self.command(self.keys.control(), cmd).await
    }

    /// Current parameter values: the named ones, or every one when `names` is `None`.
    pub async fn param_get(
        &self,
        names: Option<&[String]>,
    ) -> Result<BTreeMap<String, WireValue>, ClientError> {
        let cmd = ParamCmd::Get {
            names: names.map(<[String]>::to_vec),
        };
        let key = self.keys.param();
        let bytes = self.command_bytes(key, &cmd).await?;
        decode_plain(key, &bytes)
    }

    /// Declares the liveliness token `P/clients/<name>`: forces tagged with `name` are
    /// released when it goes (when this session closes, at the latest).
    pub async fn declare_client(&self, name: &str) -> Result<LivelinessToken, ClientError> {
        let key = self.keys.client(name)?;
        self.session
            .liveliness()
            .declare_token(key)
            .await
            .map_err(zenoh_error)
    }

    /// Subscribes to `key` (one of [`KeySpace::state`], `stats`, `events`).
    pub async fn subscribe(
        &self,
        key: &str,
    ) -> Result<Subscriber<FifoChannelHandler<Sample>>, ClientError> {
        self.session
            .declare_subscriber(key.to_string())
            .await
            .map_err(zenoh_error)
    }

    /// Closes the session (and with it every token this client declared).
    pub async fn close(self) -> Result<(), ClientError> {
        self.session.close().await.map_err(zenoh_error)
    }

    /// A `get` on `key`, with `payload` if any: the first reply's payload, or why there is none.
    async fn request(&self, key: &str, payload: Option<Vec<u8>>) -> Result<Vec<u8>, ClientError> {
        let mut get = self.session.get(key).timeout(self.timeout);
        if let Some(payload) = payload {
            get = get.payload(payload).encoding(msgpack());
        }
        let replies = get.await.map_err(zenoh_error)?;
        let Ok(reply) = replies.recv_async().await else {
            return Err(ClientError::NoReply {
                key: key.to_string(),
                sim: self.sim.clone(),
                place: self.place.clone(),
            });
        };
        match reply.into_result() {
            Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
            Err(e) => Err(reply_error(key, self.timeout, &e)),
        }
    }
}

/// Every simulation that answers `get <prefix>/*/info` within `timeout`.
pub async fn discover(
    session: &Session,
    prefix: &str,
    timeout: Duration,
) -> Result<Vec<Info>, ClientError> {
    protocol::check_key_prefix(prefix)?;
    let key = format!("{prefix}/*/info");
    let replies = session
        .get(&key)
        .timeout(timeout)
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .await
        .map_err(zenoh_error)?;
    let mut found: Vec<Info> = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else {
            continue;
        };
        let replied_on = sample.key_expr().to_string();
        match protocol::decode::<Info>(&sample.payload().to_bytes()) {
            Ok(info) if !found.iter().any(|i| i.name == info.name) => found.push(info),
            Ok(_) => {}
            Err(e) => tracing::warn!("ignoring the reply on {replied_on}: {e}"),
        }
    }
    found.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(found)
}

/// The one simulation that answers at `place`.
async fn discover_one(
    session: &Session,
    prefix: &str,
    timeout: Duration,
    place: &str,
) -> Result<String, ClientError> {
    let mut found = discover(session, prefix, timeout).await?;
    match found.len() {
        0 => Err(ClientError::NoDaemon {
            place: place.to_string(),
            key: format!("{prefix}/*/info"),
        }),
        1 => Ok(found.remove(0).name),
        _ => Err(ClientError::Ambiguous {
            place: place.to_string(),
            names: found.into_iter().map(|i| i.name).collect(),
        }),
    }
}

/// A `reply_err`: the daemon's [`protocol::Error`] when it is one, else Zenoh's reason
/// (a timeout, most often).
fn reply_error(key: &str, timeout: Duration, e: &ReplyError) -> ClientError {
    let bytes = e.payload().to_bytes();
    if *e.encoding() == msgpack() {
        return match protocol::decode::<protocol::Error>(&bytes) {
            Ok(error) => ClientError::Rejected(error),
            Err(error) => ClientError::Decode {
                key: key.to_string(),
                message: error.to_string(),
            },
        };
    }
    let text = String::from_utf8_lossy(&bytes);
    if text == "Timeout" {
        ClientError::Timeout {
            key: key.to_string(),
            timeout,
        }
    } else {
        ClientError::Zenoh(format!("error reply on {key}: {text}"))
    }
}

fn decode_message<T: Message>(key: &str, bytes: &[u8]) -> Result<T, ClientError> {
    protocol::decode(bytes).map_err(|e| ClientError::Decode {
        key: key.to_string(),
        message: e.to_string(),
    })
}

/// Decodes a reply that is not a protocol [`Message`] (the map `param get` returns).
fn decode_plain<T: DeserializeOwned>(key: &str, bytes: &[u8]) -> Result<T, ClientError> {
    rmp_serde::from_slice(bytes).map_err(|e| ClientError::Decode {
        key: key.to_string(),
        message: e.to_string(),
    })
}

// ---------------------------------------------------------------------------------------------
// Parsing command-line values
// ---------------------------------------------------------------------------------------------

/// Parses a parameter value: `true`/`false` is a bool, an integer an int, a number a float,
/// `[x,y,z]` or `x,y,z` a vector, anything else a string.
pub fn parse_value(s: &str) -> Result<WireValue, String> {
    let s = s.trim();
    match s {
        "true" => return Ok(WireValue::Bool(true)),
        "false" => return Ok(WireValue::Bool(false)),
        _ => {}
    }
    if let Ok(i) = s.parse::<i64>() {
        return Ok(WireValue::Int(i));
    }
    if let Ok(x) = s.parse::<f64>() {
        return Ok(WireValue::Float(x));
    }
    let bracketed = s.starts_with('[') && s.ends_with(']');
    if bracketed || s.contains(',') {
        return match parse_vec3(s) {
            Ok(v) => Ok(WireValue::Vec3(v)),
            // `a,b` is a string only if it does not look like numbers at all.
            Err(e) if bracketed || looks_numeric(s) => Err(e),
            Err(_) => Ok(WireValue::Str(s.to_string())),
        };
    }
    Ok(WireValue::Str(s.to_string()))
}

fn looks_numeric(s: &str) -> bool {
    s.split(',')
        .any(|c| c.trim().parse::<f64>().is_ok() || c.trim().is_empty())
}

/// Parses `NAME=VALUE` (see [`parse_value`]).
pub fn parse_assignment(s: &str) -> Result<(String, WireValue), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("expected NAME=VALUE, got `{s}`"))?;
    let name = name.trim();
    if name.is_empty() {
        return Err(format!("expected NAME=VALUE, got `{s}`"));
    }
    let value = parse_value(value).map_err(|e| format!("{name}: {e}"))?;
    Ok((name.to_string(), value))
}

/// Parses `x,y,z` or `[x,y,z]`.
pub fn parse_vec3(s: &str) -> Result<Vec3, String> {
    let inner = s.trim();
    let inner = inner
        .strip_prefix('[')
        .and_then(|r| r.strip_suffix(']'))
        .unwrap_or(inner);
    let parts: Vec<&str> = inner.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!(
            "expected 3 numbers x,y,z, got {} in `{s}`",
            parts.len()
        ));
    }
    let mut v = [0.0; 3];
    for (c, part) in v.iter_mut().zip(&parts) {
        *c = part
            .parse()
            .map_err(|_| format!("`{part}` is not a number (in `{s}`)"))?;
    }
    Ok(v)
}

// ---------------------------------------------------------------------------------------------
// What the verbs print
// ---------------------------------------------------------------------------------------------

/// How many positions a state line shows in full; beyond that, the first few and a count.
const POSITIONS_IN_FULL: usize = 4;
/// How many positions a state line shows when there are more than [`POSITIONS_IN_FULL`].
const POSITIONS_SHOWN: usize = 3;

/// A time in seconds, to the microsecond, without trailing zeros: `1.234`.
pub fn seconds(t: f64) -> String {
    let s = format!("{t:.6}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// `applied at tick 1234 (t = 1.234 s)`.
pub fn outcome_line(event: &Event) -> String {
    format!(
        "{} at tick {} (t = {} s)",
        kind_name(event.kind),
        event.tick,
        seconds(event.t)
    )
}

pub fn kind_name(kind: EventKind) -> &'static str {
    match kind {
        EventKind::Applied => "applied",
        EventKind::Rejected => "rejected",
        EventKind::Paused => "paused",
        EventKind::Resumed => "resumed",
        EventKind::Reset => "reset",
        EventKind::Blowup => "blowup",
        EventKind::Released => "released",
    }
}

pub fn param_kind_name(kind: ParamKind) -> &'static str {
    match kind {
        ParamKind::Bool => "bool",
        ParamKind::Int => "int",
        ParamKind::Float => "float",
        ParamKind::String => "string",
        ParamKind::Vec3 => "vec3",
    }
}

/// A parameter value as `param set` reads it back: `2000`, `0.001`, `rk4`, `[0, -9.81, 0]`.
pub fn value_text(value: &WireValue) -> String {
    match value {
        WireValue::Bool(b) => b.to_string(),
        WireValue::Int(i) => i.to_string(),
        WireValue::Float(x) => number_text(*x),
        WireValue::Str(s) => s.clone(),
        WireValue::Vec3(v) => format!(
            "[{}, {}, {}]",
            number_text(v[0]),
            number_text(v[1]),
            number_text(v[2])
        ),
    }
}

/// The shortest text that reads back as `x`, with an exponent when `x` is very small or very
/// large: `0.001`, `1e-9`, `2000`.
pub fn number_text(x: f64) -> String {
    let magnitude = x.abs();
    if magnitude != 0.0 && !(1e-4..1e15).contains(&magnitude) {
        format!("{x:e}")
    } else {
        x.to_string()
    }
}

fn position_text(v: &Vec3) -> String {
    format!("[{:.6}, {:.6}, {:.6}]", v[0], v[1], v[2])
}

/// A parameter's valid range: `[min, max]`, `>= min`, `<= max`, or `-`.
pub fn range_text(p: &ParamInfo) -> String {
    match (&p.min, &p.max) {
        (Some(min), Some(max)) => format!("[{}, {}]", value_text(min), value_text(max)),
        (Some(min), None) => format!(">= {}", value_text(min)),
        (None, Some(max)) => format!("<= {}", value_text(max)),
        (None, None) => "-".to_string(),
    }
}

/// What `particled info` prints.
pub fn info_text(info: &Info) -> String {
    let mut out = String::new();
    let keys = &info.keys;
    let lines = [
        ("name", info.name.clone()),
        ("protocol", info.protocol.to_string()),
        ("version", info.version.clone()),
        ("particles", info.particles.to_string()),
        (
            "integrator",
            format!("{} (of {})", info.integrator, info.integrators.join(", ")),
        ),
        ("dt", format!("{} s", info.dt)),
        ("rtf_target", info.rtf_target.to_string()),
    ];
    for (name, value) in lines {
        let _ = writeln!(out, "{name:<11} {value}");
    }
    let key_lines = [
        ("state", &keys.state),
        ("stats", &keys.stats),
        ("events", &keys.events),
        ("force", &keys.force),
        ("param", &keys.param),
        ("control", &keys.control),
        ("snapshot", &keys.snapshot),
    ];
    for (i, (name, key)) in key_lines.iter().enumerate() {
        let label = if i == 0 { "keys" } else { "" };
        let _ = writeln!(out, "{label:<11} {name:<9} {key}");
    }
    let _ = writeln!(out, "parameters");
    let rows: Vec<[String; 5]> = info
        .params
        .iter()
        .map(|p| {
            [
                p.name.clone(),
                param_kind_name(p.kind).to_string(),
                value_text(&p.value),
                range_text(p),
                p.doc.clone(),
            ]
        })
        .collect();
    let header = [
        "name".to_string(),
        "type".to_string(),
        "value".to_string(),
        "range".to_string(),
        "doc".to_string(),
    ];
    let mut widths = [0usize; 4];
    for row in std::iter::once(&header).chain(&rows) {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    for row in std::iter::once(&header).chain(&rows) {
        let _ = writeln!(
            out,
            "  {:<w0$}  {:<w1$}  {:<w2$}  {:<w3$}  {}",
            row[0],
            row[1],
            row[2],
            row[3],
            row[4],
            w0 = widths[0],
            w1 = widths[1],
            w2 = widths[2],
            w3 = widths[3],
        );
    }
    out
}

/// `tick 1234 t 1.234 x [0.000000, 0.001000, 0.000000]`: every position if there are few,
/// else the first few and how many more.
pub fn state_line(state: &State) -> String {
    let mut line = format!("tick {} t {} x", state.tick, seconds(state.t));
    let n = state.x.len();
    let shown = if n <= POSITIONS_IN_FULL {
        n
    } else {
        POSITIONS_SHOWN
    };
    for x in &state.x[..shown] {
        line.push(' ');
        line.push_str(&position_text(x));
    }
    if shown < n {
        let _ = write!(line, " ... ({n} particles)");
    }
    line
}

/// `tick 1234 t 1.234 rtf 1.000 step_us p50 2.1 p99 5.3 late_us p99 40.0 missed 0 energy ...`.
pub fn stats_line(stats: &Stats) -> String {
    let mut line = format!(
        "tick {} t {} rtf {:.3} step_us p50 {:.1} p99 {:.1} late_us p99 {:.1} missed {} energy {:.6e}",
        stats.tick,
        seconds(stats.t),
        stats.rtf,
        stats.step_us.p50,
        stats.step_us.p99,
        stats.late_us.p99,
        stats.missed,
        stats.energy.total,
    );
    if let Some(cg) = &stats.cg {
        let _ = write!(line, " cg {} iters residual {:.2e}", cg.iters, cg.residual);
    }
    if let Some(n) = &stats.newton {
        let _ = write!(
            line,
            " newton {} iters {} backtracks residual {:.2e}{} unconverged {}",
            n.iters,
            n.backtracks,
            n.residual,
            if n.converged { "" } else { " (marked)" },
            n.unconverged
        );
    }
    if stats.paused {
        line.push_str(" paused");
    }
    line
}

/// `tick 1234 applied particled/x/cmd/param {"op":"set",...}`, with the reason (and error
/// code) when there is one.
pub fn event_line(event: &Event) -> String {
    let mut line = format!(
        "tick {} {} {}",
        event.tick,
        kind_name(event.kind),
        event.key.as_deref().unwrap_or("-")
    );
    if let Some(reason) = &event.reason {
        let _ = write!(line, " {reason}");
    }
    if let Some(code) = event
        .detail
        .as_ref()
        .and_then(|d| d.get("code"))
        .and_then(|c| c.as_str())
    {
        let _ = write!(line, " ({code})");
    }
    if let Some(cmd) = &event.cmd {
        let _ = write!(line, " {cmd}");
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::protocol::{Energy, Quantiles};

    #[test]
    fn values_are_parsed_by_shape() {
        assert_eq!(parse_value("true"), Ok(WireValue::Bool(true)));
        assert_eq!(parse_value("false"), Ok(WireValue::Bool(false)));
        assert_eq!(parse_value("2000"), Ok(WireValue::Int(2000)));
        assert_eq!(parse_value("-1"), Ok(WireValue::Int(-1)));
        assert_eq!(parse_value("0.001"), Ok(WireValue::Float(0.001)));
        assert_eq!(parse_value("1e3"), Ok(WireValue::Float(1000.0)));
        assert_eq!(
            parse_value("[0, -9.81, 0]"),
            Ok(WireValue::Vec3([0.0, -9.81, 0.0]))
        );
        assert_eq!(parse_value("1,2,3"), Ok(WireValue::Vec3([1.0, 2.0, 3.0])));
        assert_eq!(parse_value("rk4"), Ok(WireValue::from("rk4")));
        assert!(parse_value("[1,2]").is_err());
        assert!(parse_value("1,2").is_err());
        assert_eq!(parse_value("a,b"), Ok(WireValue::from("a,b")));
    }

    #[test]
    fn assignments_need_a_name_and_an_equals_sign() {
        assert_eq!(
            parse_assignment("penalty.k=2000"),
            Ok(("penalty.k".to_string(), WireValue::Int(2000)))
        );
        assert_eq!(
            parse_assignment("gravity.g=[0,-1,0]"),
            Ok(("gravity.g".to_string(), WireValue::Vec3([0.0, -1.0, 0.0])))
        );
        assert!(parse_assignment("penalty.k").is_err());
        assert!(parse_assignment("=3").is_err());
        assert!(parse_vec3("1,x,3").is_err());
        assert_eq!(parse_vec3("[1, 2, 3]"), Ok([1.0, 2.0, 3.0]));
    }

    #[test]
    fn zenoh_messages_lose_their_source_locations() {
        assert_eq!(
            without_source_locations(
                "Unable to connect to any of [Single(tcp/127.0.0.1:1)]!  at /root/x/orchestrator.rs:447."
            ),
            "Unable to connect to any of [Single(tcp/127.0.0.1:1)]!"
        );
        assert_eq!(without_source_locations("plain"), "plain");
    }

    #[test]
    fn timeouts_are_positive_seconds() {
        assert_eq!(parse_seconds("5"), Ok(Duration::from_secs(5)));
        assert_eq!(parse_seconds("0.25"), Ok(Duration::from_millis(250)));
        assert!(parse_seconds("0").is_err());
        assert!(parse_seconds("-1").is_err());
        assert!(parse_seconds("inf").is_err());
        assert!(parse_seconds("soon").is_err());
    }

    #[test]
    fn without_a_file_the_client_connects_to_the_default_endpoint_without_scouting() {
        let options = ConnectArgs::default().bus_options();
        assert_eq!(options.connect, vec![DEFAULT_ENDPOINT.to_string()]);
        assert_eq!(options.multicast_scouting, Some(false));
        assert_eq!(options.mode, Some(Mode::Client));
        ConnectArgs::default().zenoh_config().expect("valid");
        assert_eq!(ConnectArgs::default().place(), DEFAULT_ENDPOINT);

        let with_file = ConnectArgs {
            zenoh: Some(PathBuf::from("config/zenoh/client.json5")),
            ..ConnectArgs::default()
        };
        let options = with_file.bus_options();
        assert!(options.connect.is_empty(), "the file's endpoints stay");
        assert_eq!(options.multicast_scouting, None);
    }

    #[test]
    fn lines_show_what_matters() {
        let event = Event::new(1234, 1.234, EventKind::Applied);
        assert_eq!(outcome_line(&event), "applied at tick 1234 (t = 1.234 s)");
        assert_eq!(seconds(2.0), "2");
        assert_eq!(seconds(0.0), "0");
        assert_eq!(value_text(&WireValue::Float(1e-9)), "1e-9");
        assert_eq!(value_text(&WireValue::Float(2000.0)), "2000");
        assert_eq!(value_text(&WireValue::Float(0.001)), "0.001");
        assert_eq!(
            value_text(&WireValue::Vec3([0.0, -9.81, 1e-12])),
            "[0, -9.81, 1e-12]"
        );
        for x in [1e-9, 0.1 + 0.2, 1e300, -3.5e-7] {
            assert_eq!(number_text(x).parse::<f64>(), Ok(x), "round trip");
        }

        let few = State {
            tick: 5,
            t: 0.005,
            x: vec![[0.0, 0.5, 0.0]],
            v: None,
        };
        assert_eq!(
            state_line(&few),
            "tick 5 t 0.005 x [0.000000, 0.500000, 0.000000]"
        );
        let many = State {
            x: vec![[0.0; 3]; 10],
            ..few
        };
        let line = state_line(&many);
        assert_eq!(line.matches('[').count(), POSITIONS_SHOWN);
        assert!(line.ends_with("... (10 particles)"), "{line}");

        let stats = Stats {
            tick: 10,
            t: 0.01,
            paused: true,
            integrator: "rk4".into(),
            dt: 0.001,
            rtf_target: 1.0,
            rtf: 0.999,
            step_us: Quantiles {
                p50: 1.0,
                p99: 2.0,
                max: 3.0,
            },
            late_us: Quantiles::default(),
            missed: 0,
            deriv_evals: 4,
            cg: None,
            newton: None,
            energy: Energy::default(),
            particles: 1,
        };
        let line = stats_line(&stats);
        assert!(line.starts_with("tick 10 t 0.01 rtf 0.999 step_us p50 1.0 p99 2.0"));
        assert!(line.ends_with(" paused"), "{line}");
        let marked = Stats {
            newton: Some(protocol::Newton {
                iters: 20,
                backtracks: 3,
                converged: false,
                residual: 2.5e-4,
                unconverged: 9,
            }),
            paused: false,
            ..stats.clone()
        };
        assert!(
            stats_line(&marked)
                .ends_with(" newton 20 iters 3 backtracks residual 2.50e-4 (marked) unconverged 9"),
            "{}",
            stats_line(&marked)
        );

        let rejected = Event::new(3, 0.003, EventKind::Rejected)
            .with_key("particled/x/cmd/param")
            .with_reason("no such parameter")
            .with_detail("code", "not_found");
        assert_eq!(
            event_line(&rejected),
            "tick 3 rejected particled/x/cmd/param no such parameter (not_found)"
        );
    }
}
