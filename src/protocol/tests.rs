//! Tests that cross message families: every message round-trips, Python's dicts decode, and
//! what the derived deserializers would let through is refused; also the helpers the
//! families' own tests share.

use std::collections::BTreeMap;
use std::fmt;

use super::*;
use serde_json::json;

/// What a Python client's `msgpack.packb(dict)` produces: ints stay ints, floats are
/// float64, strings are str.
pub(super) fn python(value: serde_json::Value) -> Vec<u8> {
    rmp_serde::to_vec_named(&value).expect("a JSON value always encodes")
}

pub(super) fn bad_request<T: Message + fmt::Debug>(payload: &[u8]) -> String {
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
            ttl_ms: None,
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
        reanchored: 1,
        deriv_evals: 1,
        cg: Some(CgStats {
            iters: 14,
            residual: 3e-9,
        }),
        newton: Some(NewtonStats {
            iters: 3,
            backtracks: 1,
            converged: false,
            residual: 2.5e-4,
            unconverged: 7,
        }),
        constraints: Some(ConstraintStats {
            force: 9.81,
            iters: 4,
            residual: 1e-11,
            degraded: 2,
            drift: 3.5e-12,
            drift_unprojected: 8e-5,
            projection_passes: 2,
        }),
        energy: Energy {
            kinetic: 1.0,
            potential: -2.0,
            total: -1.0,
        },
        particles: 100,
        states: Some(StateCounts {
            published: 1200,
            skipped: 3,
        }),
        queue: Some(QueueStats {
            commands: 3,
            control: 0,
            refused_commands: 17,
            refused_control: 0,
            shed: 40,
        }),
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
        session: Some("8d3c0f2a1b".into()),
        params: vec![
            ParamInfo {
                name: "penalty.k".into(),
                kind: ParamKind::Float,
                value: WireValue::Float(1000.0),
                min: Some(WireValue::Float(0.0)),
                max: None,
                min_exclusive: true,
                doc: "penalty stiffness".into(),
            },
            ParamInfo {
                name: "integrator.cg_max_iter".into(),
                kind: ParamKind::Int,
                value: WireValue::Int(100),
                min: Some(WireValue::Int(1)),
                max: Some(WireValue::Int(100_000)),
                min_exclusive: false,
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
            ttl_ms: None,
        }],
    });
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
            ttl_ms: None,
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
fn validation_checks_shapes_the_decoder_cannot() {
    let drag = |stiffness: f64, damping_ratio: f64| ForceCmd::Drag {
        id: "m".into(),
        particle: 0,
        target: [0.0; 3],
        stiffness,
        damping_ratio,
        client: None,
        ttl_ms: None,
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
