//! Fuzzing the command path: arbitrary bytes and plausible-but-wrong MessagePack maps through
//! the decoder, and every command that decodes through a real stepping thread.
//!
//! The decoder properties run 20 000 cases each; the apply property runs 2 000 cases, each a
//! fresh [`Stepper`] (particle_on_line or chain) fed a sequence of commands through the same
//! `Request` queue the bus feeds, so the commands take the stepping thread's own apply path.
//! After every command: a refused one left the snapshot (state, parameters, client forces)
//! exactly as it was; an accepted one leaves a simulation that still steps, or reports a
//! blow-up, with a finite state either way. The counts are printed (`--nocapture`).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::time::Duration;

use particled::daemon::config::Settings;
use particled::daemon::protocol::{
    self, Code, ControlCmd, Event, EventKind, ForceCmd, KeySpace, Message, ParamCmd, Snapshot,
    WireValue,
};
use particled::daemon::stepper::{Command, Request, Stepper, StepperOptions};
use particled::sim::Scene;
use proptest::prelude::*;
use proptest::test_runner::{Config as ProptestConfig, TestCaseError, TestRunner};
use serde::ser::{SerializeMap, SerializeSeq};
use serde::{Serialize, Serializer};
use tokio::sync::{mpsc, oneshot};

// ---------------------------------------------------------------------------------------------
// MessagePack values of every type, NaN and infinities included
// ---------------------------------------------------------------------------------------------

/// A MessagePack value; unlike `serde_json::Value` it holds NaN, infinities, `f32`, binary
/// blobs, unsigned integers above `i64::MAX` and maps with keys that are not strings.
#[derive(Debug, Clone)]
enum Mp {
    Nil,
    Bool(bool),
    Int(i64),
    UInt(u64),
    F32(f32),
    F64(f64),
    Str(String),
    Bin(Vec<u8>),
    Array(Vec<Mp>),
    Map(Vec<(Mp, Mp)>),
}

impl Serialize for Mp {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Mp::Nil => s.serialize_unit(),
            Mp::Bool(b) => s.serialize_bool(*b),
            Mp::Int(i) => s.serialize_i64(*i),
            Mp::UInt(u) => s.serialize_u64(*u),
            Mp::F32(x) => s.serialize_f32(*x),
            Mp::F64(x) => s.serialize_f64(*x),
            Mp::Str(text) => s.serialize_str(text),
            Mp::Bin(bytes) => s.serialize_bytes(bytes),
            Mp::Array(items) => {
                let mut seq = s.serialize_seq(Some(items.len()))?;
                for item in items {
                    seq.serialize_element(item)?;
                }
                seq.end()
            }
            Mp::Map(entries) => {
                let mut map = s.serialize_map(Some(entries.len()))?;
                for (k, v) in entries {
                    map.serialize_entry(k, v)?;
                }
                map.end()
            }
        }
    }
}

fn s(text: &str) -> Mp {
    Mp::Str(text.to_string())
}

fn encode_mp(value: &Mp) -> Vec<u8> {
    rmp_serde::to_vec_named(value).expect("every Mp encodes")
}

/// Floats a validator has to get right.
const FLOAT_EDGES: [f64; 22] = [
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    0.0,
    -0.0,
    -1.0,
    f64::MIN_POSITIVE,
    5e-324,
    1e-300,
    1e-16,
    1e-9,
    1e-3,
    0.005,
    0.5,
    1.0,
    2.0,
    1000.0,
    1e6,
    1e6 + 1.0,
    1e300,
    f64::MAX,
    f64::MIN,
];

/// Integers a validator has to get right.
const INT_EDGES: [i64; 16] = [
    i64::MIN,
    -(1 << 32),
    -1,
    0,
    1,
    2,
    3,
    5,
    19,
    20,
    1000,
    1_000_000,
    1_000_001,
    1 << 32,
    i64::MAX - 1,
    i64::MAX,
];

fn float() -> BoxedStrategy<Mp> {
    prop_oneof![
        4 => proptest::sample::select(FLOAT_EDGES.to_vec()).prop_map(Mp::F64),
        2 => any::<f64>().prop_map(Mp::F64),
        1 => (-1e4..1e4f64).prop_map(Mp::F64),
        1 => any::<f32>().prop_map(Mp::F32),
        // A Python client writes 2 for 2.0.
        1 => proptest::sample::select(INT_EDGES.to_vec()).prop_map(Mp::Int),
    ]
    .boxed()
}

fn int() -> BoxedStrategy<Mp> {
    prop_oneof![
        4 => (0..40i64).prop_map(Mp::Int),
        3 => proptest::sample::select(INT_EDGES.to_vec()).prop_map(Mp::Int),
        1 => any::<i64>().prop_map(Mp::Int),
        1 => prop_oneof![Just(u64::MAX), Just(1u64 << 63), any::<u64>()].prop_map(Mp::UInt),
        1 => proptest::sample::select(FLOAT_EDGES.to_vec()).prop_map(Mp::F64),
    ]
    .boxed()
}

fn string() -> BoxedStrategy<Mp> {
    prop_oneof![
        4 => proptest::sample::select(vec![
            "m", "mouse", "a", "pull", "penalty", "chain", "gravity", "", " ", "a/b", "*", "$*",
            "**", "rk4", "euler", "dopri5", "implicit_euler", "leapfrog", "ß", "\u{0}", "0",
        ])
        .prop_map(s),
        2 => "\\PC{0,12}".prop_map(Mp::Str),
        1 => (1usize..70_000).prop_map(|n| Mp::Str("x".repeat(n))),
    ]
    .boxed()
}

fn vec3() -> BoxedStrategy<Mp> {
    prop_oneof![
        6 => proptest::collection::vec(float(), 3).prop_map(Mp::Array),
        1 => proptest::collection::vec(float(), 0..6).prop_map(Mp::Array),
        1 => proptest::collection::vec(any_value(), 3).prop_map(Mp::Array),
    ]
    .boxed()
}

fn leaf() -> BoxedStrategy<Mp> {
    prop_oneof![
        Just(Mp::Nil),
        any::<bool>().prop_map(Mp::Bool),
        int(),
        float(),
        string(),
        proptest::collection::vec(any::<u8>(), 0..16).prop_map(Mp::Bin),
    ]
    .boxed()
}

/// Any value, nested arrays and maps (with keys of any type) included.
fn any_value() -> BoxedStrategy<Mp> {
    leaf()
        .prop_recursive(5, 48, 6, |inner| {
            prop_oneof![
                proptest::collection::vec(inner.clone(), 0..6).prop_map(Mp::Array),
                proptest::collection::vec(
                    (prop_oneof![3 => string(), 1 => inner.clone()], inner),
                    0..5
                )
                .prop_map(Mp::Map),
            ]
        })
        .boxed()
}

/// Which command key a payload goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Force,
    Param,
    Control,
}

const KINDS: [Kind; 3] = [Kind::Force, Kind::Param, Kind::Control];

const OPS: [&str; 10] = [
    "set",
    "drag",
    "impulse",
    "clear",
    "get",
    "pause",
    "resume",
    "reset",
    "step",
    "run_until",
];

/// Every field name of every command, and some that are not.
const FIELDS: [&str; 20] = [
    "op",
    "id",
    "particles",
    "force",
    "client",
    "particle",
    "target",
    "stiffness",
    "damping_ratio",
    "values",
    "names",
    "n",
    "t",
    "",
    "ID",
    "typo",
    "x",
    "kind",
    "cmd",
    "op ",
];

/// Parameter names of the two scenes, and some that are not.
const PARAMS: [&str; 24] = [
    "dt",
    "rtf",
    "integrator",
    "integrator.tol",
    "integrator.atol",
    "integrator.cg_tol",
    "integrator.cg_max_iter",
    "integrator.newton_tol",
    "integrator.newton_max_iter",
    "penalty.k",
    "penalty.kd",
    "pull.force",
    "pull.particles",
    "air.kd",
    "chain.ks",
    "chain.kd",
    "chain.rest",
    "gravity.g",
    "penalty.q",
    "penalty",
    "",
    ".",
    "dt.",
    "integrator.tol.x",
];

fn ops_of(kind: Kind) -> &'static [&'static str] {
    match kind {
        Kind::Force => &["set", "drag", "impulse", "clear"],
        Kind::Param => &["set", "get"],
        Kind::Control => &["pause", "resume", "reset", "step", "run_until"],
    }
}

fn fields_of(kind: Kind, op: &str) -> &'static [&'static str] {
    match (kind, op) {
        (Kind::Force, "set") => &["id", "particles", "force", "client"],
        (Kind::Force, "drag") => &[
            "id",
            "particle",
            "target",
            "stiffness",
            "damping_ratio",
            "client",
        ],
        (Kind::Force, "impulse") => &["particles", "force"],
        (Kind::Force, "clear") => &["id"],
        (Kind::Param, "set") => &["values"],
        (Kind::Param, "get") => &["names"],
        (Kind::Control, "step") => &["n"],
        (Kind::Control, "run_until") => &["t"],
        _ => &[],
    }
}

fn param_value() -> BoxedStrategy<Mp> {
    prop_oneof![3 => float(), 2 => int(), 2 => string(), 2 => vec3(), 1 => any::<bool>().prop_map(Mp::Bool), 1 => any_value()].boxed()
}

fn param_name() -> BoxedStrategy<Mp> {
    prop_oneof![
        6 => proptest::sample::select(PARAMS.to_vec()).prop_map(s),
        1 => "\\PC{0,10}".prop_map(Mp::Str),
        1 => leaf(),
    ]
    .boxed()
}

/// A value of the shape a field expects, mostly, with the edges of its type.
fn field_value(field: &'static str) -> BoxedStrategy<Mp> {
    let plausible = match field {
        "id" | "client" => string(),
        "particles" => proptest::collection::vec(int(), 0..4)
            .prop_map(Mp::Array)
            .boxed(),
        "particle" | "n" => int(),
        "force" | "target" => vec3(),
        "stiffness" | "damping_ratio" | "t" => float(),
        "values" => proptest::collection::vec((param_name(), param_value()), 0..4)
            .prop_map(Mp::Map)
            .boxed(),
        "names" => proptest::collection::vec(param_name(), 0..4)
            .prop_map(Mp::Array)
            .boxed(),
        _ => any_value(),
    };
    prop_oneof![8 => plausible, 1 => any_value()].boxed()
}

/// A map that looks like a command of `kind`: a real op (mostly), its fields (mostly present,
/// mostly of the right shape), sometimes a field that does not belong.
fn command_map(kind: Kind) -> BoxedStrategy<Mp> {
    let op = prop_oneof![
        12 => proptest::sample::select(ops_of(kind).to_vec()),
        2 => proptest::sample::select(OPS.to_vec()),
        1 => proptest::sample::select(vec!["", "PAUSE", "set ", "stop", "Drag", "runUntil"]),
    ];
    op.prop_flat_map(move |op| {
        let fields: Vec<BoxedStrategy<Option<(Mp, Mp)>>> = fields_of(kind, op)
            .iter()
            .map(|&f| {
                proptest::option::weighted(0.9, field_value(f).prop_map(move |v| (s(f), v))).boxed()
            })
            .collect();
        let extras = proptest::option::weighted(
            0.1,
            proptest::collection::vec(
                (
                    proptest::sample::select(FIELDS.to_vec()).prop_map(s),
                    any_value(),
                ),
                1..3,
            ),
        );
        let tag = prop_oneof![
            20 => Just(Some(s(op))),
            1 => Just(None),
            1 => leaf().prop_map(Some),
        ];
        (tag, fields, extras, any::<bool>())
    })
    .prop_map(|(tag, fields, extras, tag_last)| {
        let mut entries: Vec<(Mp, Mp)> = fields.into_iter().flatten().collect();
        entries.extend(extras.into_iter().flatten());
        if let Some(tag) = tag {
            if tag_last {
                entries.push((s("op"), tag));
            } else {
                entries.insert(0, (s("op"), tag));
            }
        }
        Mp::Map(entries)
    })
    .boxed()
}

/// Valid commands of every variant, encoded as a client would, to mutate.
fn valid_payloads() -> Vec<(Kind, Vec<u8>)> {
    let mut values = BTreeMap::new();
    values.insert("penalty.k".to_string(), WireValue::Float(2000.0));
    values.insert("dt".to_string(), WireValue::Float(0.002));
    values.insert("integrator".to_string(), WireValue::from("midpoint"));
    values.insert("pull.force".to_string(), WireValue::Vec3([0.0, 1.0, 0.0]));
    let mut out = vec![
        (
            Kind::Force,
            protocol::encode(&ForceCmd::Set {
                id: "f".into(),
                particles: vec![0],
                force: [0.0, 2.0, 0.0],
                client: Some("c".into()),
            }),
        ),
        (
            Kind::Force,
            protocol::encode(&ForceCmd::Drag {
                id: "m".into(),
                particle: 0,
                target: [1.0, 0.5, 0.0],
                stiffness: 50.0,
                damping_ratio: 0.7,
                client: None,
            }),
        ),
        (
            Kind::Force,
            protocol::encode(&ForceCmd::Impulse {
                particles: vec![0],
                force: [3.0, 0.0, 0.0],
            }),
        ),
        (Kind::Force, protocol::encode(&ForceCmd::Clear { id: None })),
        (
            Kind::Force,
            protocol::encode(&ForceCmd::Clear {
                id: Some("f".into()),
            }),
        ),
        (Kind::Param, protocol::encode(&ParamCmd::Set { values })),
        (
            Kind::Param,
            protocol::encode(&ParamCmd::Get {
                names: Some(vec!["dt".into()]),
            }),
        ),
        (
            Kind::Param,
            protocol::encode(&ParamCmd::Get { names: None }),
        ),
    ];
    for cmd in [
        ControlCmd::Pause {},
        ControlCmd::Resume {},
        ControlCmd::Reset {},
        ControlCmd::Step { n: 4 },
        ControlCmd::RunUntil { t: 0.01 },
    ] {
        out.push((Kind::Control, protocol::encode(&cmd)));
    }
    out
}

/// A valid command's encoding with bytes flipped, inserted, deleted or cut off.
fn mutated(kind: Kind) -> BoxedStrategy<Vec<u8>> {
    let bases: Vec<Vec<u8>> = valid_payloads()
        .into_iter()
        .filter(|(k, _)| *k == kind)
        .map(|(_, p)| p)
        .collect();
    (
        proptest::sample::select(bases),
        proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>(), 0..4u8), 1..4),
    )
        .prop_map(|(mut bytes, edits)| {
            for (at, byte, how) in edits {
                if bytes.is_empty() {
                    bytes.push(byte);
                    continue;
                }
                let i = at.index(bytes.len());
                match how {
                    0 => bytes[i] = byte,
                    1 => bytes[i] ^= 1 << (byte % 8),
                    2 => bytes.insert(i, byte),
                    _ => bytes.truncate(i),
                }
            }
            bytes
        })
        .boxed()
}

/// Anything that can arrive on `kind`'s key, the plausible most often.
fn payload(kind: Kind) -> BoxedStrategy<Vec<u8>> {
    prop_oneof![
        10 => command_map(kind).prop_map(|m| encode_mp(&m)),
        2 => mutated(kind),
        1 => any_value().prop_map(|m| encode_mp(&m)),
        1 => proptest::collection::vec(any::<u8>(), 0..64),
    ]
    .boxed()
}

// ---------------------------------------------------------------------------------------------
// The decoder
// ---------------------------------------------------------------------------------------------

/// What the decoder made of the payloads of one property.
#[derive(Default)]
struct Decodes {
    decoded: AtomicU64,
    refused: AtomicU64,
}

/// Decodes `bytes` as `T` under `limit`: a message that re-encodes to the bytes it decodes
/// from again, or a `bad_request` with a message; never a panic.
fn decodes_cleanly<T: Message>(
    bytes: &[u8],
    limit: usize,
    tally: &Decodes,
) -> Result<(), TestCaseError> {
    match protocol::decode_bounded::<T>(bytes, limit) {
        Ok(value) => {
            count(&tally.decoded);
            prop_assert!(bytes.len() <= limit, "a payload over the limit decoded");
            let again = protocol::encode(&value);
            let back: T = protocol::decode(&again).map_err(|e| {
                TestCaseError::fail(format!("a decoded {} does not decode again: {e}", T::NAME))
            })?;
            prop_assert_eq!(
                protocol::encode(&back),
                again,
                "{} does not round-trip",
                T::NAME
            );
        }
        Err(e) => {
            count(&tally.refused);
            let e = protocol::Error::from(&e);
            prop_assert_eq!(e.code, Code::BadRequest, "{}", e);
            prop_assert!(!e.message.is_empty());
        }
    }
    Ok(())
}

fn decodes_as_every_command(
    bytes: &[u8],
    limit: usize,
    tally: &Decodes,
) -> Result<(), TestCaseError> {
    decodes_cleanly::<ForceCmd>(bytes, limit, tally)?;
    decodes_cleanly::<ParamCmd>(bytes, limit, tally)?;
    decodes_cleanly::<ControlCmd>(bytes, limit, tally)
}

const LIMIT: usize = 65536;
const DECODER_CASES: u32 = 20_000;

fn run_decoder(name: &str, strategy: BoxedStrategy<(Vec<u8>, usize)>) {
    let tally = Decodes::default();
    let config = ProptestConfig {
        cases: DECODER_CASES,
        failure_persistence: None,
        ..ProptestConfig::default()
    };
    let mut runner = TestRunner::new(config);
    let result = runner.run(&strategy, |(bytes, limit)| {
        decodes_as_every_command(&bytes, limit, &tally)
    });
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
    eprintln!(
        "{name}: {DECODER_CASES} cases, each decoded as ForceCmd, ParamCmd and ControlCmd: \
         {} decoded, {} refused as bad_request",
        tally.decoded.load(Ordering::Relaxed),
        tally.refused.load(Ordering::Relaxed),
    );
}

#[test]
fn arbitrary_bytes_never_panic_the_decoder() {
    run_decoder(
        "arbitrary bytes",
        (
            prop_oneof![
                4 => proptest::collection::vec(any::<u8>(), 0..256),
                // Behind a map header, so the decoder looks further in.
                2 => (0x80u8..0x90, proptest::collection::vec(any::<u8>(), 0..128))
                    .prop_map(|(h, mut rest)| { rest.insert(0, h); rest }),
                1 => proptest::collection::vec(any::<u8>(), LIMIT - 4..LIMIT + 4),
            ],
            prop_oneof![3 => Just(LIMIT), 1 => 0usize..300],
        )
            .boxed(),
    );
}

#[test]
fn plausible_commands_never_panic_the_decoder() {
    run_decoder(
        "plausible command maps",
        (
            proptest::sample::select(KINDS.to_vec()).prop_flat_map(command_map),
            prop_oneof![3 => Just(LIMIT), 1 => 0usize..300],
        )
            .prop_map(|(m, limit)| (encode_mp(&m), limit))
            .boxed(),
    );
}

#[test]
fn mutated_commands_never_panic_the_decoder() {
    run_decoder(
        "mutated valid commands",
        (
            proptest::sample::select(KINDS.to_vec()).prop_flat_map(mutated),
            Just(LIMIT),
        )
            .boxed(),
    );
}

/// Refused by every command decoder, without a panic or a stack overflow.
fn refused_by_all(bytes: &[u8]) {
    let e = |r: Result<(), protocol::ProtocolError>| r.expect_err("refused");
    e(protocol::decode::<ForceCmd>(bytes).map(drop));
    e(protocol::decode::<ParamCmd>(bytes).map(drop));
    e(protocol::decode::<ControlCmd>(bytes).map(drop));
}

#[test]
fn deep_nesting_and_huge_lengths_are_refused() {
    // {op: [[[...nil]]]} and {op: {k: {k: ... nil}}}, up to 100 000 deep.
    for depth in [1usize, 10, 31, 32, 33, 100, 1000, 100_000] {
        for (open, key) in [(0x91u8, false), (0x81, true)] {
            let mut bytes = vec![0x81, 0xa2, b'o', b'p'];
            for _ in 0..depth {
                bytes.push(open);
                if key {
                    bytes.extend([0xa1, b'k']);
                }
            }
            bytes.push(0xc0);
            refused_by_all(&bytes);
        }
    }
    // Headers that promise more than the payload holds.
    let values = [0xa6, b'v', b'a', b'l', b'u', b'e', b's'];
    for header in [
        vec![0xdf, 0xff, 0xff, 0xff, 0xff],
        vec![0xdd, 0xff, 0xff, 0xff, 0xff],
        vec![0x81, 0xa2, b'o', b'p', 0xdb, 0xff, 0xff, 0xff, 0xff],
        vec![0x81, 0xa2, b'o', b'p', 0xc6, 0xff, 0xff, 0xff, 0xff],
        [
            &[0x82, 0xa2, b'o', b'p', 0xa3, b's', b'e', b't'][..],
            &values,
            &[0xdf, 0xff, 0xff, 0xff, 0xff],
        ]
        .concat(),
    ] {
        refused_by_all(&header);
    }
}

// ---------------------------------------------------------------------------------------------
// The apply path: a real stepping thread
// ---------------------------------------------------------------------------------------------

/// The longest a reply to anything may take before the test calls the daemon stuck.
const STUCK: Duration = Duration::from_secs(10);
/// How long to wait for a reply before assuming the command left the loop running or stepping.
const RUNNING: Duration = Duration::from_millis(5);

fn scene(file: &str) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/scenes")
        .join(file);
    particled::headless::load_scene(&path).expect("the shipped scene loads")
}

/// A stepping thread with nothing but its queue around it, as `Daemon::spawn` makes it.
struct Loop {
    requests: SyncSender<Request>,
    events: mpsc::Receiver<Event>,
    thread: Option<std::thread::JoinHandle<()>>,
    rt: tokio::runtime::Runtime,
    keys: KeySpace,
}

/// What came of one command.
enum Outcome {
    Answered(Result<Vec<u8>, protocol::Error>),
    /// No answer yet: the command runs the loop (resume, run_until, a long step).
    Running(oneshot::Receiver<Result<Vec<u8>, protocol::Error>>),
}

impl Loop {
    fn start(scene: &Scene) -> Loop {
        let settings = Settings::default();
        let keys = KeySpace::new(&settings.key_prefix, &scene.name).expect("keys");
        let (requests, rx) = sync_channel(settings.commands.queue_capacity);
        let (events_tx, events) = mpsc::channel(4096);
        let (stepper, _shared) = Stepper::new(
            scene.build(),
            StepperOptions {
                name: scene.name.clone(),
                keys: keys.clone(),
                rtf: scene.rtf,
                spin_margin: settings.spin_margin(),
                max_per_step: settings.commands.max_per_step,
                paused: true,
                guard: settings.guard.clone(),
            },
            rx,
            events_tx,
        )
        .expect("the scene can be paced");
        let thread = std::thread::spawn(move || stepper.run());
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .expect("runtime");
        Loop {
            requests,
            events,
            thread: Some(thread),
            rt,
            keys,
        }
    }

    fn key(&self, kind: Kind) -> &str {
        match kind {
            Kind::Force => self.keys.force(),
            Kind::Param => self.keys.param(),
            Kind::Control => self.keys.control(),
        }
    }

    fn send(&self, command: Command, key: &str, wait: Duration) -> Result<Outcome, TestCaseError> {
        let (tx, mut rx) = oneshot::channel();
        self.requests
            .try_send(Request {
                command,
                key: key.to_string(),
                reply: Some(tx),
            })
            .map_err(|e| TestCaseError::fail(format!("the queue refused a request: {e}")))?;
        let outcome = self.rt.block_on(async {
            match tokio::time::timeout(wait, &mut rx).await {
                Ok(Ok(result)) => Ok(Some(result)),
                Ok(Err(_)) => Err(TestCaseError::fail(
                    "the stepping thread dropped a reply: it panicked or stopped",
                )),
                Err(_) => Ok(None),
            }
        })?;
        Ok(match outcome {
            Some(result) => Outcome::Answered(result),
            None => Outcome::Running(rx),
        })
    }

    /// Sends and waits up to [`STUCK`] for the answer.
    fn ask(
        &self,
        command: Command,
        what: &str,
    ) -> Result<Result<Vec<u8>, protocol::Error>, TestCaseError> {
        let key = self.keys.control().to_string();
        match self.send(command, &key, STUCK)? {
            Outcome::Answered(result) => Ok(result),
            Outcome::Running(_) => Err(TestCaseError::fail(format!(
                "no answer to {what} in {STUCK:?}"
            ))),
        }
    }

    fn wait(
        &self,
        rx: oneshot::Receiver<Result<Vec<u8>, protocol::Error>>,
        what: &str,
    ) -> Result<Result<Vec<u8>, protocol::Error>, TestCaseError> {
        self.rt.block_on(async {
            match tokio::time::timeout(STUCK, rx).await {
                Ok(Ok(result)) => Ok(result),
                Ok(Err(_)) => Err(TestCaseError::fail("the stepping thread dropped a reply")),
                Err(_) => Err(TestCaseError::fail(format!(
                    "no answer to {what} in {STUCK:?}"
                ))),
            }
        })
    }

    fn snapshot(&self) -> Result<Snapshot, TestCaseError> {
        let bytes = self
            .ask(Command::Snapshot, "snapshot")?
            .map_err(|e| TestCaseError::fail(format!("snapshot refused: {e}")))?;
        let snap: Snapshot =
            protocol::decode(&bytes).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let finite = snap
            .x
            .iter()
            .chain(&snap.v)
            .flatten()
            .all(|c| c.is_finite());
        prop_assert!(finite, "a non-finite state: {:?} {:?}", snap.x, snap.v);
        Ok(snap)
    }

    fn events(&mut self) -> Vec<Event> {
        let mut out = Vec::new();
        while let Ok(event) = self.events.try_recv() {
            out.push(event);
        }
        out
    }

    fn pause(&self) -> Result<(), TestCaseError> {
        let paused = self.ask(Command::Control(ControlCmd::Pause {}), "pause")?;
        prop_assert!(paused.is_ok(), "pause refused: {:?}", paused);
        Ok(())
    }

    fn stop(mut self) -> Result<(), TestCaseError> {
        let _ = self.requests.send(Request {
            command: Command::Shutdown,
            key: String::new(),
            reply: None,
        });
        let joined = self.thread.take().map(|t| t.join());
        prop_assert!(
            !matches!(joined, Some(Err(_))),
            "the stepping thread panicked"
        );
        Ok(())
    }
}

struct Tally {
    payloads: AtomicU64,
    undecodable: AtomicU64,
    refused: AtomicU64,
    read: AtomicU64,
    applied: AtomicU64,
    blowups: AtomicU64,
    steps_after: AtomicU64,
}

static TALLY: Tally = Tally {
    payloads: AtomicU64::new(0),
    undecodable: AtomicU64::new(0),
    refused: AtomicU64::new(0),
    read: AtomicU64::new(0),
    applied: AtomicU64::new(0),
    blowups: AtomicU64::new(0),
    steps_after: AtomicU64::new(0),
};

fn count(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

fn decode_command(kind: Kind, bytes: &[u8], limit: usize) -> Result<Command, protocol::Error> {
    Ok(match kind {
        Kind::Force => Command::Force(protocol::decode_bounded(bytes, limit)?),
        Kind::Param => Command::Param(protocol::decode_bounded(bytes, limit)?),
        Kind::Control => Command::Control(protocol::decode_bounded(bytes, limit)?),
    })
}

/// One payload through the decoder and, if it decodes, through the stepping thread.
fn apply_one(lp: &mut Loop, kind: Kind, bytes: &[u8]) -> Result<(), TestCaseError> {
    count(&TALLY.payloads);
    let limit = Settings::default().commands.max_payload_bytes;
    let command = match decode_command(kind, bytes, limit) {
        Ok(command) => command,
        Err(e) => {
            prop_assert_eq!(e.code, Code::BadRequest);
            count(&TALLY.undecodable);
            return Ok(());
        }
    };
    let shown = format!("{command:?}");
    let before = lp.snapshot()?;
    lp.events();
    let key = lp.key(kind).to_string();
    let outcome = lp.send(command, &key, RUNNING)?;
    let answer = match outcome {
        Outcome::Answered(result) => Some(result),
        Outcome::Running(rx) => {
            // It runs: pause it, and the run's own answer must come.
            lp.pause()?;
            let _finished_or_interrupted = lp.wait(rx, &shown)?;
            None
        }
    };
    let events = lp.events();
    let refused = match &answer {
        Some(Err(e)) => events
            .iter()
            .any(|ev| ev.kind == EventKind::Rejected && ev.key.as_deref() == Some(&key))
            .then_some(e),
        _ => None,
    };
    if let Some(e) = refused {
        count(&TALLY.refused);
        prop_assert!(!e.message.is_empty());
        let after = lp.snapshot()?;
        prop_assert_eq!(&after, &before, "refused ({}) but changed: {}", e, shown);
        return Ok(());
    }
    if events.is_empty() && matches!(answer, Some(Ok(_))) {
        // A read (param get): nothing may change.
        count(&TALLY.read);
        let after = lp.snapshot()?;
        prop_assert_eq!(&after, &before, "a read changed the run: {}", shown);
        return Ok(());
    }
    count(&TALLY.applied);
    // Accepted: it still steps, or says why not.
    lp.pause()?;
    let paused = lp.snapshot()?;
    lp.events();
    let stepped = lp.ask(Command::Control(ControlCmd::Step { n: 3 }), "step 3")?;
    let after = lp.snapshot()?;
    match stepped {
        Ok(_) => {
            count(&TALLY.steps_after);
            prop_assert_eq!(after.tick, paused.tick + 3, "after {}", shown);
        }
        Err(e) => {
            count(&TALLY.blowups);
            prop_assert_eq!(e.code, Code::Internal, "{} after {}", e, shown);
            let blowup = lp
                .events()
                .into_iter()
                .any(|ev| ev.kind == EventKind::Blowup);
            prop_assert!(
                blowup,
                "a failed step without a blowup event: {} after {}",
                e,
                shown
            );
        }
    }
    let info = lp.ask(Command::Info, "info")?;
    prop_assert!(info.is_ok());
    Ok(())
}

#[test]
fn decoded_commands_through_the_stepping_thread_never_hurt_it() {
    let scenes = [scene("particle_on_line.toml"), scene("chain.toml")];
    let config = ProptestConfig {
        cases: 2_000,
        failure_persistence: None,
        ..ProptestConfig::default()
    };
    let mut runner = TestRunner::new(config);
    let strategy = (
        0..scenes.len(),
        proptest::collection::vec(
            proptest::sample::select(KINDS.to_vec()).prop_flat_map(|k| (Just(k), payload(k))),
            1..10,
        ),
    );
    let result = runner.run(&strategy, |(which, payloads)| {
        let mut lp = Loop::start(&scenes[which]);
        for (kind, bytes) in &payloads {
            apply_one(&mut lp, *kind, bytes)?;
        }
        lp.stop()
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    let t = &TALLY;
    let n = |c: &AtomicU64| c.load(Ordering::Relaxed);
    eprintln!(
        "apply path: 2000 cases, {} payloads: {} undecodable, {} refused by the stepping thread \
         (state unchanged), {} reads, {} applied ({} stepped on, {} reported a blow-up)",
        n(&t.payloads),
        n(&t.undecodable),
        n(&t.refused),
        n(&t.read),
        n(&t.applied),
        n(&t.steps_after),
        n(&t.blowups),
    );
}
