//! The corpus of bad payloads: a few thousand, every one generated from a rule (cut, a byte
//! changed, a field of another type or missing, unknown ops and fields, trailing bytes, over
//! the limit, deep nesting, NaN and infinities, out of range), none random.

use std::cell::Cell;
use std::collections::BTreeMap;

use crate::common_daemon::python;
use particled::protocol::{self, ControlCmd, ForceCmd, ParamCmd, WireValue};
use serde_json::{json, Value};

/// A payload that is refused whole or, if a mutation left it valid, a command to account for.
pub struct Case {
    /// The rule that made it.
    pub rule: &'static str,
    pub what: String,
    pub key: String,
    pub payload: Vec<u8>,
}

fn values(pairs: &[(&str, WireValue)]) -> BTreeMap<String, WireValue> {
    pairs
        .iter()
        .map(|(n, v)| (n.to_string(), v.clone()))
        .collect()
}

/// Valid commands of every variant, as JSON (to rewrite field by field) and with their key.
fn valid_commands(force: &str, param: &str, control: &str) -> Vec<(String, Value)> {
    let f = |v| (force.to_string(), v);
    let p = |v| (param.to_string(), v);
    let c = |v| (control.to_string(), v);
    vec![
        f(
            json!({"op": "set", "id": "b", "particles": [0], "force": [0.5, 1.0, 0.0], "client": "c"}),
        ),
        f(
            json!({"op": "drag", "id": "m", "particle": 0, "target": [1.0, 0.5, 0.0],
                 "stiffness": 50.0, "damping_ratio": 0.7}),
        ),
        f(json!({"op": "impulse", "particles": [0], "force": [3.0, 0.0, 0.0]})),
        f(json!({"op": "clear", "id": "a"})),
        f(json!({"op": "clear"})),
        p(json!({"op": "set", "values": {"penalty.k": 1500.0, "dt": 0.002}})),
        p(
            json!({"op": "set", "values": {"integrator": "midpoint", "pull.force": [0.0, 1.0, 0.0]}}),
        ),
        p(json!({"op": "get", "names": ["dt"]})),
        c(json!({"op": "pause"})),
        c(json!({"op": "reset"})),
        c(json!({"op": "step", "n": 2})),
        c(json!({"op": "run_until", "t": 0.002})),
    ]
}

/// The corpus: a few thousand payloads, every one generated from a rule, none random.
pub fn corpus(force: &str, param: &str, control: &str, limit: usize) -> Vec<Case> {
    let mut cases = Vec::new();
    let rule = Cell::new("");
    let mut add = |what: String, key: &str, payload: Vec<u8>| {
        cases.push(Case {
            rule: rule.get(),
            what,
            key: key.to_string(),
            payload,
        })
    };
    let valid = valid_commands(force, param, control);
    let mut seed: u64 = 0x2545_f491_4f6c_dd1d;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };

    for (key, cmd) in &valid {
        let bytes = python(cmd.clone());
        let op = cmd["op"].as_str().unwrap_or_default();
        // Cut off at every byte.
        rule.set("truncated");
        for at in 0..bytes.len() {
            add(format!("{op} cut at {at}"), key, bytes[..at].to_vec());
        }
        // One byte changed, at every byte: sometimes still a valid command.
        rule.set("one byte changed");
        for at in 0..bytes.len() {
            let mut flipped = bytes.clone();
            flipped[at] ^= (next() % 255 + 1) as u8;
            add(format!("{op} byte {at} flipped"), key, flipped);
        }
        // Every field with a value of every other type (for an optional field or a string,
        // some are still valid), and without it.
        rule.set("field of another type, or missing");
        let fields: Vec<String> = cmd
            .as_object()
            .map(|m| m.keys().filter(|k| *k != "op").cloned().collect())
            .unwrap_or_default();
        for field in &fields {
            for wrong in [
                json!("text"),
                json!(1.5),
                json!(-1),
                json!(null),
                json!([]),
                json!({}),
                json!(true),
                json!([1, 2]),
                json!({"nested": [1, {"deeper": null}]}),
            ] {
                let mut bad = cmd.clone();
                bad[field] = wrong.clone();
                add(format!("{op}.{field} = {wrong}"), key, python(bad));
            }
            let mut missing = cmd.clone();
            if let Some(m) = missing.as_object_mut() {
                m.remove(field);
            }
            add(format!("{op} without {field}"), key, python(missing));
        }
        // Unknown fields and ops.
        rule.set("unknown op or field");
        let mut extra = cmd.clone();
        extra["typo"] = json!(1);
        add(format!("{op} with an unknown field"), key, python(extra));
        for junk in [
            json!("paws"),
            json!(""),
            json!("SET"),
            json!(3),
            json!(null),
        ] {
            let mut bad = cmd.clone();
            bad["op"] = junk.clone();
            add(format!("op {junk} on the {op} key"), key, python(bad));
        }
        let mut no_op = cmd.clone();
        if let Some(m) = no_op.as_object_mut() {
            m.remove("op");
        }
        add(format!("{op} without op"), key, python(no_op));
        // Two messages, and trailing garbage.
        rule.set("trailing bytes");
        add(
            format!("{op} twice"),
            key,
            [&bytes[..], &bytes[..]].concat(),
        );
        add(
            format!("{op} and a byte"),
            key,
            [&bytes[..], &[0xc0]].concat(),
        );
    }

    // Over the payload limit, though otherwise a valid command.
    rule.set("over the payload limit");
    let long_id = "x".repeat(limit);
    add(
        "a set with an id over the payload limit".into(),
        force,
        protocol::encode(&ForceCmd::Set {
            id: long_id,
            particles: vec![0],
            force: [0.0, 1.0, 0.0],
            client: None,
        }),
    );
    add("1 MiB of zeros".into(), control, vec![0; 1 << 20]);
    add(
        "limit + 1 bytes of 0xc1".into(),
        param,
        vec![0xc1; limit + 1],
    );

    // Deep nesting, in a parameter value and as the op.
    rule.set("deep nesting");
    for depth in [33usize, 1000, 30_000] {
        let mut nested = vec![0x82, 0xa2, b'o', b'p', 0xa3, b's', b'e', b't'];
        nested.extend([0xa6, b'v', b'a', b'l', b'u', b'e', b's', 0x81, 0xa1, b'k']);
        nested.extend(std::iter::repeat_n(0x91, depth));
        nested.push(0xc0);
        add(format!("a value nested {depth} deep"), param, nested);
        let mut op = vec![0x81, 0xa2, b'o', b'p'];
        op.extend(std::iter::repeat_n(0x81, depth).flat_map(|m| [m, 0xa1, b'k']));
        op.push(0xc0);
        add(format!("an op nested {depth} deep"), control, op);
    }

    // NaN and infinities in every float field.
    rule.set("NaN or infinity");
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        for i in 0..3 {
            let mut v = [0.0, 1.0, 0.0];
            v[i] = bad;
            add(
                format!("set force[{i}] = {bad}"),
                force,
                protocol::encode(&ForceCmd::Set {
                    id: "b".into(),
                    particles: vec![0],
                    force: v,
                    client: None,
                }),
            );
            add(
                format!("impulse force[{i}] = {bad}"),
                force,
                protocol::encode(&ForceCmd::Impulse {
                    particles: vec![0],
                    force: v,
                }),
            );
            add(
                format!("drag target[{i}] = {bad}"),
                force,
                protocol::encode(&ForceCmd::Drag {
                    id: "m".into(),
                    particle: 0,
                    target: v,
                    stiffness: 10.0,
                    damping_ratio: 1.0,
                    client: None,
                    ttl_ms: None,
                }),
            );
            add(
                format!("pull.force[{i}] = {bad}"),
                param,
                protocol::encode(&ParamCmd::Set {
                    values: values(&[("pull.force", WireValue::Vec3(v))]),
                }),
            );
        }
        for (stiffness, damping_ratio) in [(bad, 1.0), (10.0, bad)] {
            add(
                format!("drag stiffness {stiffness}, damping_ratio {damping_ratio}"),
                force,
                protocol::encode(&ForceCmd::Drag {
                    id: "m".into(),
                    particle: 0,
                    target: [0.0; 3],
                    stiffness,
                    damping_ratio,
                    client: None,
                    ttl_ms: None,
                }),
            );
        }
        for name in [
            "dt",
            "rtf",
            "integrator.tol",
            "integrator.atol",
            "integrator.cg_tol",
            "integrator.newton_tol",
            "penalty.k",
            "penalty.kd",
            "air.kd",
        ] {
            add(
                format!("{name} = {bad}"),
                param,
                protocol::encode(&ParamCmd::Set {
                    values: values(&[(name, WireValue::Float(bad))]),
                }),
            );
        }
        add(
            format!("run_until t = {bad}"),
            control,
            protocol::encode(&ControlCmd::RunUntil { t: bad }),
        );
    }

    // Out of range: particle ids, values, and a step period the loop would sleep through.
    rule.set("out of range, unknown or empty");
    for particles in [vec![1], vec![0, 1], vec![u32::MAX]] {
        add(
            format!("set on particles {particles:?}"),
            force,
            protocol::encode(&ForceCmd::Set {
                id: "b".into(),
                particles: particles.clone(),
                force: [0.0, 1.0, 0.0],
                client: None,
            }),
        );
        add(
            format!("impulse on particles {particles:?}"),
            force,
            protocol::encode(&ForceCmd::Impulse {
                particles,
                force: [0.0, 1.0, 0.0],
            }),
        );
    }
    for particle in [1, 99, u32::MAX] {
        add(
            format!("drag on particle {particle}"),
            force,
            protocol::encode(&ForceCmd::Drag {
                id: "m".into(),
                particle,
                target: [0.0; 3],
                stiffness: 10.0,
                damping_ratio: 1.0,
                client: None,
                ttl_ms: None,
            }),
        );
    }
    for particle in [json!(-1), json!(1u64 << 32), json!(u64::MAX)] {
        add(
            format!("drag on particle {particle}"),
            force,
            python(json!({"op": "drag", "id": "m", "particle": particle,
                          "target": [0, 0, 0], "stiffness": 10})),
        );
    }
    for (name, value) in [
        ("dt", WireValue::Float(0.0)),
        ("dt", WireValue::Float(-0.001)),
        ("dt", WireValue::Float(2.0)),
        ("rtf", WireValue::Float(-1.0)),
        ("rtf", WireValue::Float(1e-4)),
        ("rtf", WireValue::Float(1e-300)),
        ("integrator.cg_max_iter", WireValue::Int(0)),
        ("integrator.cg_max_iter", WireValue::Int(i64::MAX)),
        ("integrator.cg_max_iter", WireValue::Float(10.5)),
        ("integrator.newton_max_iter", WireValue::Int(-5)),
        ("integrator", WireValue::from("leapfrog")),
        ("integrator", WireValue::Int(4)),
        ("penalty.k", WireValue::Float(-1.0)),
        ("penalty.k", WireValue::from("stiff")),
        ("pull.force", WireValue::Float(1.0)),
        ("penalty.q", WireValue::Float(1.0)),
        ("nothing", WireValue::Bool(true)),
        ("", WireValue::Float(1.0)),
    ] {
        add(
            format!("{name} = {value:?}"),
            param,
            protocol::encode(&ParamCmd::Set {
                values: values(&[
                    ("penalty.kd", WireValue::Float(30.0)),
                    (name, value.clone()),
                ]),
            }),
        );
    }
    add(
        "set with no values".into(),
        param,
        python(json!({"op": "set", "values": {}})),
    );
    add(
        "step 0".into(),
        control,
        python(json!({"op": "step", "n": 0})),
    );
    add(
        "step -1".into(),
        control,
        python(json!({"op": "step", "n": -1})),
    );
    add(
        "clear of an unknown id".into(),
        force,
        python(json!({"op": "clear", "id": "nobody"})),
    );
    add(
        "an empty id".into(),
        force,
        python(json!({"op": "set", "id": "", "particles": [0], "force": [0, 1, 0]})),
    );
    add(
        "a client that is not a key segment".into(),
        force,
        python(
            json!({"op": "set", "id": "b", "particles": [0], "force": [0, 1, 0],
                      "client": "a/*"}),
        ),
    );
    add(
        "no particles".into(),
        force,
        python(json!({"op": "impulse", "particles": [], "force": [0, 1, 0]})),
    );
    add(
        "param get of an unknown name".into(),
        param,
        python(json!({"op": "get", "names": ["penalty.q"]})),
    );
    cases
}
