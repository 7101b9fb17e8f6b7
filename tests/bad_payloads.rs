//! Bad input and floods against a running daemon: a corpus of bad payloads as puts and gets, a
//! burst of mouse-spring updates, and subscribers that stop reading.

mod common_daemon;

use std::cell::Cell;
use std::collections::BTreeMap;
use std::future::IntoFuture;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common_daemon::{detail_code, python, within, Rig, TIMEOUT};
use particled::daemon::bus::msgpack;
use particled::daemon::config::Settings;
use particled::daemon::protocol::{
    self, ControlCmd, Event, EventKind, ForceCmd, ParamCmd, Snapshot, State, WireValue,
};
use serde_json::{json, Value};
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;
use zenoh::Session;

/// The scene's step.
const DT: f64 = 0.001;

/// Puts `payload` on `key`, waiting for room rather than letting Zenoh drop it.
async fn put(session: &Session, key: &str, payload: Vec<u8>) {
    within(
        "put",
        session
            .put(key, payload)
            .encoding(msgpack())
            .congestion_control(CongestionControl::Block)
            .into_future(),
    )
    .await
    .expect("put is sent");
}

/// The events a callback collects, never blocking the client session.
#[derive(Clone, Default)]
struct Collected(Arc<Mutex<Vec<Event>>>);

impl Collected {
    async fn subscribe(session: &Session, key: &str) -> (Self, zenoh::pubsub::Subscriber<()>) {
        let collected = Collected::default();
        let sink = collected.0.clone();
        let subscriber = within(
            "subscribe to events",
            session.declare_subscriber(key).callback(move |sample| {
                let event: Event =
                    protocol::decode(&sample.payload().to_bytes()).expect("an event decodes");
                sink.lock().unwrap().push(event);
            }),
        )
        .await
        .expect("events subscriber");
        (collected, subscriber)
    }

    fn take(&self) -> Vec<Event> {
        std::mem::take(&mut *self.0.lock().unwrap())
    }

    /// Every event up to (not including) the first whose `cmd` is `marker`, which is consumed;
    /// later events stay.
    async fn until(&self, marker: &Value) -> Vec<Event> {
        let start = Instant::now();
        loop {
            {
                let mut all = self.0.lock().unwrap();
                if let Some(i) = all.iter().position(|e| e.cmd.as_ref() == Some(marker)) {
                    let before: Vec<Event> = all.drain(..=i).collect();
                    return before[..i].to_vec();
                }
            }
            assert!(start.elapsed() < TIMEOUT, "no event for {marker}");
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }
}

/// A get with `payload`: `Ok` for a reply, the `Error` of a `reply_err`, or `None` if nothing
/// came within a second (a command that runs on, such as a far-off `run_until`).
async fn ask_case(
    session: &Session,
    key: &str,
    payload: Option<Vec<u8>>,
) -> Option<Result<(), protocol::Error>> {
    let mut get = session.get(key).timeout(Duration::from_secs(1));
    if let Some(payload) = payload {
        get = get.payload(payload).encoding(msgpack());
    }
    let replies = within("get", get.into_future()).await.expect("get is sent");
    let reply = within("reply", replies.recv_async()).await.ok()?;
    match reply.result() {
        Ok(_) => Some(Ok(())),
        Err(e) => {
            let bytes = e.payload().to_bytes();
            // Zenoh's own answer to a query that timed out.
            if &bytes[..] == b"Timeout" {
                return None;
            }
            Some(Err(
                protocol::decode(&bytes).expect("a reply_err carries an Error")
            ))
        }
    }
}

/// A payload that is refused whole or, if a mutation left it valid, a command to account for.
struct Case {
    /// The rule that made it.
    rule: &'static str,
    what: String,
    key: String,
    payload: Vec<u8>,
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
fn corpus(force: &str, param: &str, control: &str, limit: usize) -> Vec<Case> {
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

/// The rules whose payloads may still be valid commands; every other payload must be refused.
const MAY_STAY_VALID: [&str; 2] = ["one byte changed", "field of another type, or missing"];

/// Puts the run back to `baseline` (taken paused at tick 0): parameters, client forces, state.
async fn restore(rig: &Rig, baseline: &Snapshot) {
    rig.control(ControlCmd::Pause {}).await.expect("pause");
    rig.param(&ParamCmd::Set {
        values: baseline.params.clone(),
    })
    .await
    .expect("the baseline parameters are valid");
    rig.force(&ForceCmd::Clear { id: None })
        .await
        .expect("clear");
    for f in &baseline.forces {
        rig.force(f).await.expect("a baseline force");
    }
    rig.control(ControlCmd::Reset {}).await.expect("reset");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corpus_of_bad_payloads_is_refused_and_changes_nothing() {
    let mut settings = Settings::default();
    // Every refusal with its own event: the cases follow each other faster than the default
    // burst of refusals per key and code in a window, past which they would only be counted
    // (that bound has its own test below).
    settings.commands.rejection_burst = u32::MAX;
    let limit = settings.commands.max_payload_bytes;
    let rig = Rig::start_with(settings, true).await;
    let (events, _events_sub) = Collected::subscribe(&rig.client, rig.keys.events()).await;
    rig.force(&ForceCmd::Set {
        id: "a".into(),
        particles: vec![0],
        force: [0.0, 2.0, 0.0],
        client: None,
    })
    .await
    .expect("a force to disturb");
    let baseline = rig.snapshot().await;
    assert_eq!(baseline.tick, 0);

    let (force, param, control) = (
        rig.keys.force().to_string(),
        rig.keys.param().to_string(),
        rig.keys.control().to_string(),
    );
    let cases = corpus(&force, &param, &control, limit);
    let started = Instant::now();
    let (mut refused, mut valid) = (0usize, Vec::new());
    let mut codes: BTreeMap<&'static str, usize> = BTreeMap::new();
    // Per rule: tried, refused cleanly, still valid.
    let mut rules: Vec<(&'static str, [usize; 3])> = Vec::new();
    events.take();
    for (i, case) in cases.iter().enumerate() {
        let payload = (!case.payload.is_empty()).then(|| case.payload.clone());
        let reply = ask_case(&rig.client, &case.key, payload).await;
        put(&rig.client, &case.key, case.payload.clone()).await;
        // A command of its own, whose echo marks the end of this case's events: commands on
        // the bus reach the queue in the order sent.
        let marker = json!({"op": "clear", "id": format!("marker-{i}")});
        put(&rig.client, &force, python(marker.clone())).await;
        let window = events.until(&marker).await;

        let tally = match rules.iter().position(|(r, _)| *r == case.rule) {
            Some(i) => &mut rules[i].1,
            None => {
                rules.push((case.rule, [0; 3]));
                &mut rules.last_mut().expect("just pushed").1
            }
        };
        tally[0] += 1;
        let rejected: Vec<&Event> = window
            .iter()
            .filter(|e| e.kind == EventKind::Rejected)
            .collect();
        let cleanly = match &reply {
            Some(Err(e)) => {
                assert!(!e.message.is_empty(), "{}", case.what);
                *codes.entry(e.code.as_str()).or_default() += 1;
                rejected.len() == 2 && window.len() == 2
            }
            Some(Ok(())) | None => false,
        };
        for e in &rejected {
            assert_eq!(e.key.as_deref(), Some(case.key.as_str()), "{}", case.what);
            let code = detail_code(e).unwrap_or_default();
            assert!(
                [
                    "bad_request",
                    "not_found",
                    "out_of_range",
                    "incorrect_state",
                    "unsupported",
                    "internal"
                ]
                .contains(&code),
                "{}: {e:?}",
                case.what
            );
            assert!(!e.reason.clone().unwrap_or_default().is_empty());
        }
        if cleanly {
            refused += 1;
            tally[1] += 1;
            if let Some(Err(e)) = &reply {
                let put_code = rejected.iter().filter_map(|ev| detail_code(ev));
                assert!(
                    put_code.clone().any(|c| c == e.code.as_str()),
                    "{}: get refused with {}, events {window:?}",
                    case.what,
                    e.code
                );
            }
            // Nothing changed: not the state, the parameters, or the forces.
            let now = rig.snapshot().await;
            assert_eq!(now, baseline, "{} changed the run", case.what);
        } else {
            // Still a command (a changed byte that kept it valid, or a param get that is
            // only valid as a query): it was applied, answered, or is still running (a
            // run_until whose time a changed byte put far away), and is undone here.
            let kinds: Vec<EventKind> = window.iter().map(|e| e.kind).collect();
            assert!(
                MAY_STAY_VALID.contains(&case.rule),
                "{} ({}) was not refused: {reply:?}, events {kinds:?}",
                case.what,
                case.rule
            );
            tally[2] += 1;
            let took_effect = window.iter().any(|e| e.kind != EventKind::Rejected);
            assert!(
                matches!(reply, Some(Ok(())) | None) || took_effect,
                "{}: refused as a get, yet the events were {kinds:?}",
                case.what
            );
            valid.push(format!("{} ({kinds:?})", case.what));
            restore(&rig, &baseline).await;
            let marker = json!({"op": "clear", "id": format!("restored-{i}")});
            put(&rig.client, &force, python(marker.clone())).await;
            events.until(&marker).await;
            let now = rig.snapshot().await;
            assert_eq!(now, baseline, "restoring after {}", case.what);
        }
    }
    let elapsed = started.elapsed();
    eprintln!(
        "{} payloads, each as a get and as a put, in {elapsed:.1?}: {refused} refused cleanly \
         (reply_err and two rejected events), {} still valid commands (applied, then undone)",
        cases.len(),
        valid.len()
    );
    eprintln!(
        "{:>36} {:>6} {:>8} {:>12}",
        "rule", "tried", "refused", "still valid"
    );
    for (rule, [tried, refused, valid]) in &rules {
        eprintln!("{rule:>36} {tried:>6} {refused:>8} {valid:>12}");
    }
    eprintln!("get refusals by code: {codes:?}");
    for v in valid.iter().filter(|v| !v.contains("flipped")) {
        eprintln!("  still valid: {v}");
    }
    assert_eq!(refused + valid.len(), cases.len());

    // Afterwards: exactly the run it was, which still answers and steps.
    let after = rig.snapshot().await;
    assert_eq!(after, baseline);
    let info = rig.info().await;
    assert_eq!(info.name, rig.daemon.name());
    let done = rig
        .control(ControlCmd::Step { n: 10 })
        .await
        .expect("it steps");
    assert_eq!(done.tick, 10);
    rig.control(ControlCmd::Resume {}).await.expect("resume");
    tokio::time::sleep(Duration::from_millis(200)).await;
    let running = rig.snapshot().await;
    assert!(running.tick > 10, "it runs: tick {}", running.tick);
    rig.shutdown().await;
}

/// A publisher on `key` that waits for room rather than letting Zenoh drop a put, so that a
/// flood arrives whole.
async fn blocking_publisher(session: &Session, key: &str) -> zenoh::pubsub::Publisher<'static> {
    within(
        "declare a blocking publisher",
        session
            .declare_publisher(key.to_string())
            .encoding(msgpack())
            .congestion_control(CongestionControl::Block),
    )
    .await
    .expect("publisher")
}

/// Puts drag targets 1e-4, 2e-4, ... n 1e-4 for the id "mouse", one after the other.
async fn put_drags(publisher: &zenoh::pubsub::Publisher<'static>, n: usize) {
    for i in 1..=n {
        let cmd = drag_to(i as f64 * 1e-4);
        within("put", publisher.put(protocol::encode(&cmd)).into_future())
            .await
            .expect("put");
    }
}

/// The queue is kept tiny, so that queueing every update would overflow it many times over.
fn small_queue() -> Settings {
    let mut settings = Settings::default();
    settings.commands.queue_capacity = 16;
    settings.commands.max_per_step = 1;
    settings
}

fn drag_to(x: f64) -> ForceCmd {
    ForceCmd::Drag {
        id: "mouse".into(),
        particle: 0,
        target: [x, 0.0, 0.0],
        stiffness: 100.0,
        damping_ratio: 1.0,
        client: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_burst_of_drag_updates_is_coalesced_and_the_last_target_wins() {
    const PUTS: usize = 10_000;
    let rig = Rig::start_with(small_queue(), false).await;
    let (events, _events_sub) = Collected::subscribe(&rig.client, rig.keys.events()).await;
    let publisher = blocking_publisher(&rig.client, rig.keys.force()).await;
    let last = PUTS as f64 * 1e-4;
    let started = Instant::now();
    put_drags(&publisher, PUTS).await;
    let sent = started.elapsed();
    // The last target is the one in force.
    let wanted = drag_to(last);
    let applied_at = loop {
        let snap = rig.snapshot().await;
        if snap.forces.contains(&wanted) {
            break started.elapsed();
        }
        assert!(
            started.elapsed() < sent + TIMEOUT,
            "the last target was not applied: {:?}",
            snap.forces
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    };
    tokio::time::sleep(Duration::from_millis(100)).await;
    let seen = events.take();
    let rejected: Vec<&Event> = seen
        .iter()
        .filter(|e| e.kind == EventKind::Rejected)
        .collect();
    let applied = seen.iter().filter(|e| e.kind == EventKind::Applied).count();
    eprintln!(
        "{PUTS} drag puts sent in {sent:.1?} into a queue of 16 taking 1 command a step: \
         {applied} applied events, {} rejected; last target in force {applied_at:.1?} after \
         the first put",
        rejected.len()
    );
    assert!(rejected.is_empty(), "{:?}", rejected.first());
    assert!((1..=PUTS).contains(&applied));
    let last_applied = seen
        .iter()
        .rev()
        .find(|e| e.kind == EventKind::Applied)
        .expect("an applied event");
    assert_eq!(
        last_applied
            .cmd
            .as_ref()
            .and_then(|c| c["target"][0].as_f64()),
        Some(last),
        "the last applied event echoes the last target"
    );
    rig.shutdown().await;
}

/// With the default per-step bound (64), a mouse stream arriving faster than the loop steps
/// is still applied at most once per step: a second drag request for the same id at one
/// boundary waits for the next, and by then carries the newest target.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mouse_stream_is_applied_at_most_once_per_step() {
    const PUTS: usize = 20_000;
    let rig = Rig::start(false).await;
    let (events, _events_sub) = Collected::subscribe(&rig.client, rig.keys.events()).await;
    let publisher = blocking_publisher(&rig.client, rig.keys.force()).await;
    let started = Instant::now();
    put_drags(&publisher, PUTS).await;
    let sent = started.elapsed();
    let wanted = drag_to(PUTS as f64 * 1e-4);
    loop {
        if rig.snapshot().await.forces.contains(&wanted) {
            break;
        }
        assert!(
            started.elapsed() < sent + TIMEOUT,
            "the last target was not applied"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    let ticks: Vec<u64> = events
        .take()
        .iter()
        .filter(|e| e.kind == EventKind::Applied)
        .map(|e| e.tick)
        .collect();
    let steps = ticks.last().copied().unwrap_or(0) - ticks.first().copied().unwrap_or(0) + 1;
    eprintln!(
        "{PUTS} drag puts in {sent:.1?}: {} applied over {steps} steps",
        ticks.len()
    );
    assert!(!ticks.is_empty());
    assert!(
        ticks.windows(2).all(|w| w[0] < w[1]),
        "two drags of one id applied at one step boundary: ticks {ticks:?}"
    );
    rig.shutdown().await;
}

/// Refusals past the burst are not lost, only summarized: every put is accounted for, as an
/// `applied` event, a `rejected` event of its own, or one of the summaries' counts.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_refused_puts_is_counted_exactly_in_summaries() {
    const PUTS: usize = 5_000;
    const BURST: u32 = 5;
    let mut settings = small_queue();
    settings.commands.rejection_burst = BURST;
    settings.commands.rejection_window_ms = 50;
    let rig = Rig::start_with(settings, false).await;
    let (events, _events_sub) = Collected::subscribe(&rig.client, rig.keys.events()).await;
    let key = rig.keys.param().to_string();
    let publisher = blocking_publisher(&rig.client, &key).await;
    let started = Instant::now();
    for i in 0..PUTS {
        let set = ParamCmd::Set {
            values: [(
                "air.kd".to_string(),
                WireValue::Float(0.1 + i as f64 * 1e-6),
            )]
            .into(),
        };
        within("put", publisher.put(protocol::encode(&set)).into_future())
            .await
            .expect("put");
    }
    let sent = started.elapsed();
    // Wait until the queue has drained and the last window has closed: no event for 300 ms.
    let mut seen = Vec::new();
    loop {
        tokio::time::sleep(Duration::from_millis(300)).await;
        let more = events.take();
        if more.is_empty() {
            break;
        }
        seen.extend(more);
        assert!(started.elapsed() < sent + 4 * TIMEOUT, "events never stop");
    }
    let on_key = |e: &&Event| e.key.as_deref() == Some(key.as_str());
    let applied = seen
        .iter()
        .filter(on_key)
        .filter(|e| e.kind == EventKind::Applied)
        .count();
    let rejected: Vec<&Event> = seen
        .iter()
        .filter(on_key)
        .filter(|e| e.kind == EventKind::Rejected)
        .collect();
    let suppressed = |e: &Event| {
        e.detail
            .as_ref()
            .and_then(|d| d.get("suppressed"))
            .and_then(|n| n.as_u64())
    };
    let single = rejected.iter().filter(|e| suppressed(e).is_none()).count();
    let summaries: Vec<u64> = rejected.iter().filter_map(|e| suppressed(e)).collect();
    let counted: u64 = summaries.iter().sum();
    eprintln!(
        "{PUTS} param puts in {sent:.1?} into a queue of 16 taking 1 a step: {applied} applied, \
         {single} rejected one by one, {counted} counted in {} summaries",
        summaries.len()
    );
    assert!(counted > 0, "the flood should exceed the burst");
    for e in &rejected {
        assert_eq!(detail_code(e), Some("incorrect_state"), "{e:?}");
    }
    assert_eq!(
        applied + single + counted as usize,
        PUTS,
        "every put is applied, rejected, or counted in a summary"
    );
    rig.shutdown().await;
}

/// A drag put waiting in the queue, then a clear of its id, then a new drag put: the new drag
/// must be in force at the end, not removed by the clear it came after.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_on_one_id_keep_their_order_around_coalesced_drags() {
    let rig = Rig::start_with(small_queue(), false).await;
    let force = rig.keys.force().to_string();
    for round in 0..200 {
        let first = drag_to(round as f64);
        let second = drag_to(round as f64 + 0.5);
        put(&rig.client, &force, protocol::encode(&first)).await;
        put(
            &rig.client,
            &force,
            protocol::encode(&ForceCmd::Clear {
                id: Some("mouse".into()),
            }),
        )
        .await;
        put(&rig.client, &force, protocol::encode(&second)).await;
        let snap = rig.snapshot().await;
        assert_eq!(snap.forces, vec![second], "round {round}");
    }
    rig.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subscribers_that_stop_reading_do_not_stall_the_loop() {
    let mut settings = Settings::default();
    settings.publish.state_hz = 1000.0;
    let rig = Rig::start_with(settings, false).await;

    // A client with a state channel that holds one sample and is never read, and a callback
    // that sleeps: either blocks the session's receiving side. One stuck client only: Zenoh's
    // receiving threads are shared by every session in a process (two by default), so two
    // stuck sessions here would starve the daemon's session too, which a stuck client in
    // another process cannot do.
    let stuck = rig.connect().await;
    let never_read = within(
        "a state subscriber that never reads",
        stuck
            .declare_subscriber(rig.keys.state())
            .with(FifoChannel::new(1))
            .into_future(),
    )
    .await
    .expect("subscriber");
    let sleeper = within(
        "a state subscriber that sleeps",
        stuck
            .declare_subscriber(rig.keys.state())
            .callback(|_| std::thread::sleep(Duration::from_millis(200))),
    )
    .await
    .expect("subscriber");
    // And one that keeps up.
    let healthy: Arc<Mutex<Vec<u64>>> = Arc::default();
    let sink = healthy.clone();
    let _healthy_sub = within(
        "a state subscriber that keeps up",
        rig.client
            .declare_subscriber(rig.keys.state())
            .callback(move |sample| {
                let state: State =
                    protocol::decode(&sample.payload().to_bytes()).expect("a State decodes");
                sink.lock().unwrap().push(state.tick);
            }),
    )
    .await
    .expect("subscriber");

    // Let the stuck ones clog, then measure.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (t0, s0) = (Instant::now(), rig.snapshot().await);
    healthy.lock().unwrap().clear();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let info = within("info while clogged", rig.info()).await;
    let (t1, s1) = (Instant::now(), rig.snapshot().await);
    let rate = (s1.tick - s0.tick) as f64 / (t1 - t0).as_secs_f64();
    let received = healthy.lock().unwrap().len();
    eprintln!(
        "a client with two stuck subscribers: {rate:.0} ticks/s (1/dt = {:.0}); the one that keeps up got \
         {received} states in 2 s",
        1.0 / DT
    );
    assert_eq!(info.name, rig.daemon.name());
    // Loose: not stalled, not bursting. A loaded 2-core machine may take the core away.
    assert!(
        (0.25 / DT..=1.3 / DT).contains(&rate),
        "the loop should keep about 1/dt steps per second, took {rate:.0}"
    );
    assert!(received > 0, "a subscriber that keeps up still gets states");

    drop(never_read);
    drop(sleeper);
    within("close the stuck client", stuck.close())
        .await
        .expect("closes");
    rig.shutdown().await;
}
