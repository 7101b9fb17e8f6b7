//! Control commands and refusals: pause, step and reset, and bad commands refused with their
//! code, as gets and as puts, changing nothing.

use crate::common_daemon::{self, ask_raw, detail_code, python, until, Rig, PATIENCE};
use crate::{constant, set_params};
use particled::protocol::{self, Code, ControlCmd, EventKind, WireValue};
use serde_json::json;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pause_step_and_reset() {
    let rig = Rig::start(false).await;
    let events = rig.events().await;

    // Running: step is refused, and says why.
    let err = rig
        .control(ControlCmd::Step { n: 1 })
        .await
        .expect_err("step while running");
    assert_eq!(err.code, Code::IncorrectState, "{err}");
    let rejected = events.next_of(EventKind::Rejected).await;
    assert_eq!(detail_code(&rejected), Some("incorrect_state"));

    // Pull the particle off its start so that reset has something to undo.
    rig.force(&constant("off", vec![0], [3.0, 4.0, 0.0], None))
        .await
        .expect("force set");
    until("the particle pulled off its start", PATIENCE, || async {
        let x = rig.snapshot().await.x[0];
        (x[0] > 0.0 && x[1] > 0.0).then_some(())
    })
    .await;

    let paused = rig.control(ControlCmd::Pause {}).await.expect("pause");
    assert_eq!(paused.kind, EventKind::Paused);
    assert!(paused.tick > 0, "it ran before the pause");
    let stepped = rig
        .control(ControlCmd::Step { n: 10 })
        .await
        .expect("step while paused");
    assert_eq!(stepped.kind, EventKind::Applied);
    assert_eq!(stepped.tick, paused.tick + 10);
    let snap = rig.snapshot().await;
    assert_eq!(snap.tick, paused.tick + 10, "still paused after the steps");
    assert!(snap.x[0][0] > 0.0 && snap.x[0][1] > 0.0, "{:?}", snap.x);
    let before_reset = snap;

    let reset = rig.control(ControlCmd::Reset {}).await.expect("reset");
    assert_eq!(reset.kind, EventKind::Reset);
    assert_eq!((reset.tick, reset.t), (0, 0.0));
    let scene = common_daemon::particle_on_line();
    let initial: Vec<[f64; 3]> = scene
        .system()
        .particles
        .x
        .iter()
        .map(|p| [p.x, p.y, p.z])
        .collect();
    // A snapshot answers after every command that arrived before it: the reset is in it.
    let snap = rig.snapshot().await;
    assert_eq!(
        (snap.tick, snap.t),
        (0, 0.0),
        "reset keeps it paused at t = 0"
    );
    assert_eq!(snap.x, initial);
    assert_eq!(snap.v, vec![[0.0; 3]]);
    assert_eq!(
        snap.params, before_reset.params,
        "reset keeps the parameters"
    );
    assert_eq!(snap.forces, before_reset.forces, "and the client forces");

    rig.shutdown().await;
}

/// A command the daemon must refuse: where it goes, what it is, and the codes it earns as a
/// get and as a put.
struct Bad {
    what: &'static str,
    key: String,
    payload: Vec<u8>,
    get_code: Code,
    put_code: Code,
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_commands_are_refused_with_their_code_and_change_nothing() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    // Something for a bad command to disturb.
    rig.force(&constant("a", vec![0], [0.0, 2.0, 0.0], None))
        .await
        .expect("force set");
    rig.control(ControlCmd::Step { n: 3 }).await.expect("steps");
    let before = rig.snapshot().await;
    // Skip the setup's own events: the force, the step, and the step's end.
    assert_eq!(events.next().await.kind, EventKind::Applied);
    assert_eq!(events.next().await.kind, EventKind::Applied);
    let finished = events.next().await;
    assert_eq!(finished.kind, EventKind::Paused);
    assert_eq!(finished.reason.as_deref(), Some("step finished"));
    assert_eq!(finished.tick, 3);

    let (force, param, control) = (
        rig.keys.force().to_string(),
        rig.keys.param().to_string(),
        rig.keys.control().to_string(),
    );
    // Fixed pseudo-random bytes behind a first byte that MessagePack never uses, and behind
    // the header of a two-entry map, so that the decoder has to look further in.
    let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut noise = |first: u8| {
        let mut bytes = vec![first];
        for _ in 0..63 {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            bytes.push((seed >> 56) as u8);
        }
        bytes
    };
    let (random, random_map) = (noise(0xc1), noise(0x82));
    let bad = |what, key: &String, payload, code| Bad {
        what,
        key: key.clone(),
        payload,
        get_code: code,
        put_code: code,
    };
    let set_value = |name: &str, value: WireValue| protocol::encode(&set_params(&[(name, value)]));
    let cases = vec![
        bad("random bytes", &control, random.clone(), Code::BadRequest),
        bad(
            "random bytes in a map",
            &force,
            random_map,
            Code::BadRequest,
        ),
        bad("empty payload", &control, vec![], Code::BadRequest),
        bad("empty payload", &param, vec![], Code::BadRequest),
        bad(
            "an array",
            &control,
            python(json!(["pause"])),
            Code::BadRequest,
        ),
        bad(
            "a map without op",
            &force,
            python(json!({"id": "a", "particles": [0], "force": [0, 1, 0]})),
            Code::BadRequest,
        ),
        bad(
            "an unknown op",
            &control,
            python(json!({"op": "paws"})),
            Code::BadRequest,
        ),
        bad(
            "an unknown field in pause",
            &control,
            python(json!({"op": "pause", "typo": 1})),
            Code::BadRequest,
        ),
        bad(
            "an unknown field in set",
            &force,
            python(json!({
                "op": "set", "id": "a", "particles": [0], "force": [0, 1, 0], "extra": true
            })),
            Code::BadRequest,
        ),
        bad(
            "an unknown parameter",
            &param,
            set_value("penalty.q", WireValue::Float(1.0)),
            Code::NotFound,
        ),
        bad(
            "a negative stiffness",
            &param,
            set_value("penalty.k", WireValue::Int(-1)),
            Code::OutOfRange,
        ),
        bad(
            "dt = 0",
            &param,
            set_value("dt", WireValue::Float(0.0)),
            Code::OutOfRange,
        ),
        bad(
            "dt = NaN",
            &param,
            set_value("dt", WireValue::Float(f64::NAN)),
            Code::OutOfRange,
        ),
        bad(
            "an unknown integrator",
            &param,
            set_value("integrator", WireValue::from("leapfrog")),
            Code::OutOfRange,
        ),
        bad(
            "a string for a float",
            &param,
            set_value("penalty.k", WireValue::from("stiff")),
            Code::BadRequest,
        ),
        bad(
            "a good value beside a bad one",
            &param,
            protocol::encode(&set_params(&[
                ("penalty.k", WireValue::Float(2000.0)),
                ("rtf", WireValue::Float(0.5)),
                ("penalty.kd", WireValue::Float(-3.0)),
            ])),
            Code::OutOfRange,
        ),
        bad(
            "a particle that does not exist",
            &force,
            protocol::encode(&constant("a", vec![5], [0.0, 3.0, 0.0], None)),
            Code::NotFound,
        ),
        bad(
            "a drag on a particle that does not exist",
            &force,
            python(json!({
                "op": "drag", "id": "m", "particle": 99, "target": [0, 0, 0], "stiffness": 10
            })),
            Code::NotFound,
        ),
        bad(
            "zero steps",
            &control,
            python(json!({"op": "step", "n": 0})),
            Code::OutOfRange,
        ),
        Bad {
            what: "param get of an unknown name",
            key: param.clone(),
            payload: python(json!({"op": "get", "names": ["penalty.q"]})),
            get_code: Code::NotFound,
            // A put has nobody to answer a get.
            put_code: Code::BadRequest,
        },
    ];

    for case in &cases {
        let payload = (!case.payload.is_empty()).then(|| case.payload.clone());
        let (key, reply) = ask_raw(&rig.client, &case.key, payload).await;
        let err = reply.expect_err(case.what);
        assert_eq!(key, None);
        assert_eq!(err.code, case.get_code, "{} (get): {err}", case.what);
        assert!(!err.message.is_empty());
        eprintln!("{:>42}: {err}", case.what);
        let echoed = events.next().await;
        assert_eq!(
            echoed.kind,
            EventKind::Rejected,
            "{}: {echoed:?}",
            case.what
        );
        assert_eq!(echoed.key.as_deref(), Some(case.key.as_str()));
        assert_eq!(detail_code(&echoed), Some(case.get_code.as_str()));

        rig.put_raw(&case.key, case.payload.clone()).await;
        let echoed = events.next().await;
        assert_eq!(
            echoed.kind,
            EventKind::Rejected,
            "{} (put): {echoed:?}",
            case.what
        );
        assert_eq!(echoed.key.as_deref(), Some(case.key.as_str()));
        assert_eq!(
            detail_code(&echoed),
            Some(case.put_code.as_str()),
            "{} (put): {echoed:?}",
            case.what
        );
        assert!(!echoed.reason.unwrap_or_default().is_empty());
    }

    let after = rig.snapshot().await;
    assert_eq!(after.params, before.params);
    assert_eq!(after.forces, before.forces);
    assert_eq!(after.tick, before.tick, "paused: nothing moved");
    assert_eq!(after.x, before.x);
    assert_eq!(after.v, before.v);
    assert!(events.pending().is_empty(), "{:?}", events.pending());

    rig.shutdown().await;
}
