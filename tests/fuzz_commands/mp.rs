//! MessagePack values of every type, NaN and infinities included: the [`Mp`] value, its
//! encoding, and strategies for values at the edges of every type.

use proptest::prelude::*;
use serde::ser::{SerializeMap, SerializeSeq};
use serde::{Serialize, Serializer};

/// A MessagePack value; unlike `serde_json::Value` it holds NaN, infinities, `f32`, binary
/// blobs, unsigned integers above `i64::MAX` and maps with keys that are not strings.
#[derive(Debug, Clone)]
pub enum Mp {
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

pub fn s(text: &str) -> Mp {
    Mp::Str(text.to_string())
}

pub fn encode_mp(value: &Mp) -> Vec<u8> {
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

pub fn float() -> BoxedStrategy<Mp> {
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

pub fn int() -> BoxedStrategy<Mp> {
    prop_oneof![
        4 => (0..40i64).prop_map(Mp::Int),
        3 => proptest::sample::select(INT_EDGES.to_vec()).prop_map(Mp::Int),
        1 => any::<i64>().prop_map(Mp::Int),
        1 => prop_oneof![Just(u64::MAX), Just(1u64 << 63), any::<u64>()].prop_map(Mp::UInt),
        1 => proptest::sample::select(FLOAT_EDGES.to_vec()).prop_map(Mp::F64),
    ]
    .boxed()
}

pub fn string() -> BoxedStrategy<Mp> {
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

pub fn vec3() -> BoxedStrategy<Mp> {
    prop_oneof![
        6 => proptest::collection::vec(float(), 3).prop_map(Mp::Array),
        1 => proptest::collection::vec(float(), 0..6).prop_map(Mp::Array),
        1 => proptest::collection::vec(any_value(), 3).prop_map(Mp::Array),
    ]
    .boxed()
}

pub fn leaf() -> BoxedStrategy<Mp> {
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
pub fn any_value() -> BoxedStrategy<Mp> {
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
