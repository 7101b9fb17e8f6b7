//! Payloads that can arrive on a command key: maps shaped like commands of each kind (real ops,
//! their fields mostly present and mostly of the right shape), valid commands with bytes
//! flipped, inserted, deleted or cut off, and anything at all.

use std::collections::BTreeMap;

use crate::mp::{any_value, encode_mp, float, int, leaf, s, string, vec3, Mp};
use particled::protocol::{self, ControlCmd, ForceCmd, ParamCmd, WireValue};
use proptest::prelude::*;

/// Which command key a payload goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Force,
    Param,
    Control,
}

pub const KINDS: [Kind; 3] = [Kind::Force, Kind::Param, Kind::Control];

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
pub fn command_map(kind: Kind) -> BoxedStrategy<Mp> {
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
                ttl_ms: None,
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
pub fn mutated(kind: Kind) -> BoxedStrategy<Vec<u8>> {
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
pub fn payload(kind: Kind) -> BoxedStrategy<Vec<u8>> {
    prop_oneof![
        10 => command_map(kind).prop_map(|m| encode_mp(&m)),
        2 => mutated(kind),
        1 => any_value().prop_map(|m| encode_mp(&m)),
        1 => proptest::collection::vec(any::<u8>(), 0..64),
    ]
    .boxed()
}
