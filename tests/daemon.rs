//! The daemon end to end: started in-process through `Daemon::spawn`, on loopback Zenoh, with
//! a client session of the test's own.

mod common_daemon;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common_daemon::{ask, ask_raw, detail_code, python, within, Rig, TIMEOUT};
use particled::daemon::config::Settings;
use particled::daemon::protocol::{
    self, Code, ControlCmd, Event, EventKind, ForceCmd, Info, ParamCmd, ParamKind, Snapshot, State,
    WireValue,
};
use serde_json::json;

/// The scene's step.
const DT: f64 = 0.001;
/// particle_on_line: unit mass, penalty k = 1000 and kd = 20 across the line, air drag kd = 1.
const MASS: f64 = 1.0;
const PENALTY_K: f64 = 1000.0;
const DAMPING: f64 = 20.0 + 1.0;

fn values(pairs: &[(&str, WireValue)]) -> BTreeMap<String, WireValue> {
    pairs
        .iter()
        .map(|(name, value)| (name.to_string(), value.clone()))
        .collect()
}

fn set_params(pairs: &[(&str, WireValue)]) -> ParamCmd {
    ParamCmd::Set {
        values: values(pairs),
    }
}

fn constant(id: &str, particles: Vec<u32>, force: [f64; 3], client: Option<&str>) -> ForceCmd {
    ForceCmd::Set {
        id: id.into(),
        particles,
        force,
        client: client.map(Into::into),
    }
}

/// Polls `f` every few milliseconds until it returns something, for at most `limit`.
async fn eventually<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(out) = f() {
            return out;
        }
        assert!(start.elapsed() < limit, "timed out after {limit:?}: {what}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Relative distance of `t` from `tick * dt` (infinite if t is not 0 at tick 0).
fn clock_error(state: &State, dt: f64) -> f64 {
    let expected = state.tick as f64 * dt;
    match state.tick {
        0 if state.t == 0.0 => 0.0,
        0 => f64::INFINITY,
        _ => (state.t - expected).abs() / expected,
    }
}

/// Ticks per wall second between the first and the last of `states`, with their arrival times.
fn tick_rate(states: &[(Instant, State)]) -> f64 {
    let (first_at, first) = states.first().expect("states arrived");
    let (last_at, last) = states.last().expect("states arrived");
    (last.tick - first.tick) as f64 / last_at.duration_since(*first_at).as_secs_f64()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn state_is_published_and_paced_at_the_configured_rate() {
    let mut settings = Settings::default();
    settings.publish.state_hz = 200.0;
    let rig = Rig::start_with(settings, false).await;

    let received: Arc<Mutex<Vec<(Instant, State)>>> = Arc::default();
    let sink = received.clone();
    let _subscriber = within(
        "subscribe to state",
        rig.client
            .declare_subscriber(rig.keys.state())
            .callback(move |sample| {
                let state: State =
                    protocol::decode(&sample.payload().to_bytes()).expect("a State decodes");
                sink.lock().unwrap().push((Instant::now(), state));
            }),
    )
    .await
    .expect("state subscriber");
    let take = || std::mem::take(&mut *received.lock().unwrap());

    // The first state: one particle, with velocities, on the line at the start.
    let (_, first) = eventually("a first state", TIMEOUT, || take().into_iter().next()).await;
    assert_eq!(first.x.len(), 1);
    assert_eq!(first.v.as_ref().map(Vec::len), Some(1));
    assert!(first.x[0].iter().all(|c| c.is_finite()));

    // About a second at rtf = 1.
    take();
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let paced = take();
    assert!(paced.len() > 50, "{} states in a second", paced.len());
    let rate = tick_rate(&paced);
    eprintln!(
        "rtf 1: {} states, {rate:.0} ticks/s (1/dt = {:.0})",
        paced.len(),
        1.0 / DT
    );
    // Pacing is on: never faster than real time (beyond the measurement's slack), and not
    // stalled. The lower bound is loose because a loaded 2-core machine may take the core
    // away; the figures themselves are the benchmark's business.
    assert!(
        (0.25 / DT..=1.3 / DT).contains(&rate),
        "at rtf = 1 the loop should take about 1/dt steps per second, took {rate:.0}"
    );

    // As fast as possible.
    let ack = rig
        .param(&set_params(&[("rtf", WireValue::Float(0.0))]))
        .await
        .expect("rtf = 0 is accepted");
    assert_eq!(ack.kind, EventKind::Applied);
    take();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let fast = take();
    assert!(fast.len() > 20, "{} states in half a second", fast.len());
    let fast_rate = tick_rate(&fast);
    eprintln!("rtf 0: {} states, {fast_rate:.0} ticks/s", fast.len());
    assert!(
        fast_rate > 10.0 / DT,
        "at rtf = 0 the loop should run far faster than real time, took {fast_rate:.0} ticks/s"
    );

    // Time is tick * dt throughout, and neither goes back.
    let all: Vec<&State> = paced.iter().chain(&fast).map(|(_, s)| s).collect();
    let worst = all.iter().map(|s| clock_error(s, DT)).fold(0.0, f64::max);
    eprintln!(
        "largest |t - tick dt| / (tick dt): {worst:.1e} (up to tick {})",
        all.last().map(|s| s.tick).unwrap_or(0)
    );
    assert!(worst <= 1e-9, "t drifted from tick * dt by {worst:e}");
    for pair in all.windows(2) {
        assert!(pair[1].tick >= pair[0].tick && pair[1].t >= pair[0].t);
    }
    assert!(ack.tick <= fast[0].1.tick);

    rig.shutdown().await;
}

/// Bound on |y - y_eq| after `t` seconds of the damped oscillation across the line, started at
/// rest `d0` away from the equilibrium: d0 e^(-sigma t) / sqrt(1 - zeta^2).
fn settling_bound(k: f64, d0: f64, t: f64) -> f64 {
    let sigma = DAMPING / (2.0 * MASS);
    let zeta = sigma / (k / MASS).sqrt();
    assert!(zeta < 1.0, "underdamped");
    d0.abs() * (-sigma * t).exp() / (1.0 - zeta * zeta).sqrt()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dragging_force_holds_the_particle_at_f_over_k() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    const F: f64 = 5.0;
    const STEPS: u64 = 1500;
    let settle = STEPS as f64 * DT;

    // The pull, acknowledged and echoed with the tick it took effect at.
    let pull = constant("pull-y", vec![0], [0.0, F, 0.0], None);
    let ack = rig.force(&pull).await.expect("the force is set");
    assert_eq!(ack.kind, EventKind::Applied);
    assert_eq!(ack.tick, 0, "paused at the start");
    assert_eq!(ack.key.as_deref(), Some(rig.keys.force()));
    let echoed = events.next().await;
    assert_eq!(echoed.kind, EventKind::Applied);
    assert_eq!(echoed.key.as_deref(), Some(rig.keys.force()));
    assert_eq!(echoed.tick, ack.tick);
    assert_eq!(
        echoed.cmd,
        Some(json!({"op": "set", "id": "pull-y", "particles": [0], "force": [0.0, F, 0.0]}))
    );

    let done = rig
        .control(ControlCmd::Step { n: STEPS })
        .await
        .expect("steps run");
    assert_eq!(done.tick, STEPS);
    let snap = rig.snapshot().await;
    assert_eq!(snap.tick, STEPS);
    let target = F / PENALTY_K;
    let bound = settling_bound(PENALTY_K, target, settle);
    let y = snap.x[0][1];
    eprintln!(
        "k = 1000: y = {y:.12}, f/k = {target}, |y - f/k| = {:.2e}, bound {bound:.2e}",
        (y - target).abs()
    );
    assert!(
        (y - target).abs() <= 2.0 * bound,
        "y = {y}, expected {target} within {bound:e}"
    );
    assert_eq!(snap.x[0][0], 0.0, "nothing pulls along the line");
    assert_eq!(snap.x[0][2], 0.0);

    // A stiffer penalty: the offset drops to f/4000.
    let stiffer = set_params(&[("penalty.k", WireValue::Float(4000.0))]);
    let ack = rig.param(&stiffer).await.expect("penalty.k is set");
    assert_eq!(ack.kind, EventKind::Applied);
    assert_eq!(ack.tick, STEPS);
    assert_eq!(ack.key.as_deref(), Some(rig.keys.param()));
    // `step` is echoed when it starts, and again (as `paused`) when its steps are done; its
    // reply carries the tick it ended at.
    let step = events.next().await;
    assert_eq!(step.kind, EventKind::Applied);
    assert_eq!(step.key.as_deref(), Some(rig.keys.control()));
    assert_eq!(step.tick, 0);
    let finished = events.next().await;
    assert_eq!(finished.kind, EventKind::Paused);
    assert_eq!(finished.reason.as_deref(), Some("step finished"));
    assert_eq!(finished.tick, STEPS);
    let echoed = events.next().await;
    assert_eq!(echoed.kind, EventKind::Applied);
    assert_eq!(echoed.key.as_deref(), Some(rig.keys.param()));
    assert_eq!(echoed.tick, ack.tick);
    assert_eq!(
        echoed.cmd,
        Some(json!({"op": "set", "values": {"penalty.k": 4000.0}}))
    );

    let done = rig
        .control(ControlCmd::Step { n: STEPS })
        .await
        .expect("steps run");
    assert_eq!(done.tick, 2 * STEPS);
    let snap = rig.snapshot().await;
    assert_eq!(snap.params["penalty.k"], WireValue::Float(4000.0));
    let stiff_target = F / 4000.0;
    let bound = settling_bound(4000.0, target - stiff_target, settle) + (y - target).abs();
    let y = snap.x[0][1];
    eprintln!(
        "k = 4000: y = {y:.12}, f/k = {stiff_target}, |y - f/k| = {:.2e}, bound {bound:.2e}",
        (y - stiff_target).abs()
    );
    assert!(
        (y - stiff_target).abs() <= 2.0 * bound,
        "y = {y}, expected {stiff_target} within {bound:e}"
    );

    rig.shutdown().await;
}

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
    tokio::time::sleep(Duration::from_millis(50)).await;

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
    tokio::time::sleep(Duration::from_millis(30)).await;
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

fn param<'a>(info: &'a Info, name: &str) -> &'a protocol::ParamInfo {
    info.params
        .iter()
        .find(|p| p.name == name)
        .unwrap_or_else(|| panic!("info lists {name}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn info_and_snapshot_describe_the_run() {
    let rig = Rig::start(true).await;

    // A wildcard get finds the daemon and learns its concrete key.
    let (key, reply) = ask_raw(&rig.client, "particled/*/info", None).await;
    assert_eq!(key.as_deref(), Some("particled/particle_on_line/info"));
    let info: Info = protocol::decode(&reply.expect("info")).expect("Info decodes");
    assert_eq!(info.protocol, 1);
    assert_eq!(info.name, "particle_on_line");
    assert_eq!(info.name, rig.daemon.name());
    assert_eq!(info.version, env!("CARGO_PKG_VERSION"));
    assert_eq!(info.particles, 1);
    assert_eq!(info.integrator, "rk4");
    assert_eq!(info.dt, DT);
    assert_eq!(info.rtf_target, 1.0);
    for method in [
        "euler",
        "symplectic_euler",
        "midpoint",
        "rk4",
        "dopri5",
        "implicit_euler",
    ] {
        assert!(info.integrators.iter().any(|m| m == method), "{method}");
    }
    assert_eq!(info.keys, rig.keys.keys());
    assert_eq!(info.keys.control, "particled/particle_on_line/cmd/control");

    let k = param(&info, "penalty.k");
    assert_eq!(k.kind, ParamKind::Float);
    assert_eq!(k.value, WireValue::Float(PENALTY_K));
    assert_eq!(k.min, Some(WireValue::Float(0.0)));
    assert_eq!(k.max, Some(WireValue::Float(1e9)));
    let dt = param(&info, "dt");
    assert_eq!(dt.kind, ParamKind::Float);
    assert_eq!(dt.value, WireValue::Float(DT));
    assert_eq!(dt.min, Some(WireValue::Float(0.0)));
    assert_eq!(dt.max, Some(WireValue::Float(1.0)));
    assert!(dt.doc.contains("> min"), "dt excludes 0: {}", dt.doc);
    let integrator = param(&info, "integrator");
    assert_eq!(integrator.kind, ParamKind::String);
    assert_eq!(integrator.value, WireValue::from("rk4"));
    assert!(
        integrator.doc.contains("implicit_euler"),
        "{}",
        integrator.doc
    );
    let rtf = param(&info, "rtf");
    assert_eq!(rtf.kind, ParamKind::Float);
    assert_eq!(rtf.value, WireValue::Float(1.0));
    assert_eq!(rtf.min, Some(WireValue::Float(0.0)));
    let pull = param(&info, "pull.force");
    assert_eq!(pull.kind, ParamKind::Vec3);
    assert_eq!(pull.value, WireValue::Vec3([0.0; 3]));
    for name in [
        "penalty.kd",
        "air.kd",
        "integrator.cg_tol",
        "integrator.tol",
    ] {
        param(&info, name);
    }
    assert!(info.params.iter().all(|p| !p.doc.is_empty()));

    // Info follows the current values.
    rig.param(&set_params(&[
        ("penalty.k", WireValue::Int(1500)),
        ("pull.force", WireValue::Vec3([0.5, 0.0, 0.0])),
    ]))
    .await
    .expect("params set");
    let info: Info = ask(&rig.client, "particled/*/info", None)
        .await
        .expect("info");
    assert_eq!(param(&info, "penalty.k").value, WireValue::Float(1500.0));
    assert_eq!(
        param(&info, "pull.force").value,
        WireValue::Vec3([0.5, 0.0, 0.0])
    );

    // The snapshot: the whole state, every parameter, the active client forces.
    let push = constant("push", vec![0], [0.0, 2.0, 0.0], None);
    let mouse = ForceCmd::Drag {
        id: "mouse".into(),
        particle: 0,
        target: [1.0, 0.5, 0.0],
        stiffness: 50.0,
        damping_ratio: 1.0,
        client: None,
    };
    rig.force(&push).await.expect("push set");
    rig.force(&mouse).await.expect("mouse set");
    rig.control(ControlCmd::Step { n: 5 }).await.expect("steps");
    let (key, reply) = ask_raw(&rig.client, rig.keys.snapshot(), None).await;
    assert_eq!(key.as_deref(), Some(rig.keys.snapshot()));
    let snap: Snapshot = protocol::decode(&reply.expect("snapshot")).expect("decodes");
    assert_eq!(snap.tick, 5);
    assert!((snap.t - 5.0 * DT).abs() < 1e-15);
    assert_eq!(snap.x.len(), 1);
    assert_eq!(snap.v.len(), 1);
    assert!(snap.x[0][1] > 0.0 && snap.v[0][1] > 0.0, "pushed up");
    let names: Vec<&String> = info.params.iter().map(|p| &p.name).collect();
    assert_eq!(snap.params.keys().collect::<Vec<_>>().len(), names.len());
    for p in &info.params {
        assert_eq!(snap.params.get(&p.name), Some(&p.value), "{}", p.name);
    }
    assert_eq!(snap.forces.len(), 2, "{:?}", snap.forces);
    assert!(snap.forces.contains(&push), "{:?}", snap.forces);
    assert!(snap.forces.contains(&mouse), "{:?}", snap.forces);

    rig.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_s_forces_go_when_its_session_closes() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    const CLIENT: &str = "probe-7";

    let other = rig.connect().await;
    let token_key = rig.keys.client(CLIENT).expect("a valid client name");
    let token = within(
        "declare the client token",
        other.liveliness().declare_token(&token_key),
    )
    .await
    .expect("token");
    let drag = ForceCmd::Drag {
        id: "grab".into(),
        particle: 0,
        target: [0.0, 0.2, 0.0],
        stiffness: 100.0,
        damping_ratio: 1.0,
        client: Some(CLIENT.into()),
    };
    let ack: Event = ask(&other, rig.keys.force(), Some(protocol::encode(&drag)))
        .await
        .expect("the drag force is set");
    assert_eq!(ack.kind, EventKind::Applied);
    // A force of nobody in particular, which stays.
    let keep = constant("keep", vec![0], [0.0, 1.0, 0.0], None);
    rig.force(&keep).await.expect("force set");
    let snap = rig.snapshot().await;
    assert!(snap.forces.contains(&drag), "{:?}", snap.forces);
    assert!(snap.forces.contains(&keep), "{:?}", snap.forces);

    let closed = Instant::now();
    drop(token);
    within("close the other client", other.close())
        .await
        .expect("closes");
    let mut forces = snap.forces;
    while forces.contains(&drag) {
        assert!(
            closed.elapsed() < Duration::from_secs(5),
            "the drag force outlived its client: {forces:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
        forces = rig.snapshot().await.forces;
    }
    eprintln!("released {:?} after the session closed", closed.elapsed());
    assert_eq!(forces, vec![keep], "only the client's force goes");

    let released = events.next_of(EventKind::Released).await;
    let detail = released.detail.expect("a released event says what");
    assert_eq!(detail.get("client"), Some(&json!(CLIENT)));
    assert_eq!(detail.get("ids"), Some(&json!(["grab"])));
    assert!(released.reason.unwrap_or_default().contains(CLIENT));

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

/// A step that blows up leaves the simulation at its last good state, paused, with a
/// `blowup` event carrying the diagnostics; it never holds or publishes a NaN. Found by the
/// penalty sweep: a NaN used to stay in the state after the blow-up, so every later step
/// failed too. The energy guard now catches the growth within a few steps, long before any
/// overflow, so the state it rolls back to is still a sane one to go on from.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_a_blow_up_rolls_back_to_the_last_good_state() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    rig.force(&constant("pull", vec![0], [0.0, 10.0, 0.0], None))
        .await
        .expect("force set");
    // Explicit Euler at h w = 0.5 * 31.6: the amplitude grows ~16x a step.
    rig.param(&set_params(&[
        ("integrator", WireValue::Str("euler".into())),
        ("dt", WireValue::Float(0.5)),
    ]))
    .await
    .expect("params set");
    let err = rig
        .control(ControlCmd::Step { n: 1000 })
        .await
        .expect_err("the run blows up");
    assert_eq!(err.code, Code::Internal, "{err}");
    let blowup = events.next_of(EventKind::Blowup).await;
    let snap = rig.snapshot().await;
    assert!(snap.tick < 10, "caught late, at tick {}", snap.tick);
    assert_eq!(
        blowup.tick, snap.tick,
        "the event names the tick rolled back to"
    );
    let detail = blowup.detail.as_ref().expect("diagnostics");
    assert_eq!(detail["integrator"], json!("euler"));
    assert_eq!(detail["dt"], json!(0.5));
    assert_eq!(detail["action"], json!("paused"));
    assert_eq!(detail["params"]["penalty.k"], json!(1000.0));
    assert!(!detail["energy_history"]
        .as_array()
        .expect("a list")
        .is_empty());
    assert!(blowup.reason.as_deref().unwrap_or("").contains("energy"));
    assert!((snap.t - snap.tick as f64 * 0.5).abs() < 1e-9);
    assert!(
        snap.x
            .iter()
            .chain(&snap.v)
            .flatten()
            .all(|c| c.is_finite() && c.abs() < 1e3),
        "{:?} {:?}",
        snap.x,
        snap.v
    );
    // It goes on from there once the step is sane again.
    rig.param(&set_params(&[
        ("integrator", WireValue::Str("implicit_euler".into())),
        ("dt", WireValue::Float(0.001)),
    ]))
    .await
    .expect("params set");
    let done = rig
        .control(ControlCmd::Step { n: 5 })
        .await
        .expect("steps run");
    assert_eq!(done.tick, snap.tick + 5);
    rig.shutdown().await;
}

/// With `guard.policy = "halve_dt"` a blow-up halves dt and the run goes on from the last
/// good state, until the step is small enough to be stable.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_halve_dt_policy_finds_a_stable_step() {
    let mut settings = particled::daemon::config::Settings::default();
    settings.guard.policy = particled::daemon::config::BlowupPolicy::HalveDt;
    let rig = Rig::start_with(settings, true).await;
    let events = rig.events().await;
    rig.force(&constant("pull", vec![0], [0.0, 10.0, 0.0], None))
        .await
        .expect("force set");
    rig.param(&set_params(&[
        ("integrator", WireValue::Str("euler".into())),
        ("dt", WireValue::Float(0.5)),
    ]))
    .await
    .expect("params set");
    // Euler on the damped penalty mode (w = 31.6, zeta = 0.33) is stable for
    // h < 2 zeta / w = 0.021 s: from 0.5 that takes five halvings, to 0.015625.
    let done = rig
        .control(ControlCmd::Step { n: 2000 })
        .await
        .expect("the run goes on");
    let snap = rig.snapshot().await;
    assert_eq!(snap.params["dt"], WireValue::Float(0.015625));
    assert_eq!(done.tick, snap.tick);
    let mut halvings = 0;
    for event in events.pending() {
        if event.kind == EventKind::Blowup {
            let detail = event.detail.expect("diagnostics");
            assert_eq!(detail["action"], json!("halved_dt"));
            halvings += 1;
        }
    }
    assert_eq!(halvings, 5);
    // Settled where the pull puts it.
    assert!((snap.x[0][1] - 0.01).abs() < 1e-6, "y = {}", snap.x[0][1]);
    rig.shutdown().await;
}

/// An implicit step that does not converge never stops the daemon: with Newton held to two
/// iterates and a tolerance no step can meet on the swinging chain, every step is marked
/// unconverged, the daemon
/// keeps running (no `paused` or `blowup` event), and `stats.newton` (announced in
/// `info.additions`) counts the marked steps.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unconverged_implicit_steps_are_counted_in_stats_and_never_pause() {
    let mut settings = Settings::default();
    settings.publish.stats_hz = 50.0;
    let chain = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/chain.toml");
    let scene = particled::headless::load_scene(&chain).expect("the chain scene loads");
    let rig = Rig::start_scene(settings, scene, false).await;
    let info = rig.info().await;
    assert!(
        info.additions.iter().any(|a| a == "stats.newton"),
        "{:?}",
        info.additions
    );
    let events = rig.events().await;
    let received: Arc<Mutex<Vec<protocol::Stats>>> = Arc::default();
    let sink = received.clone();
    let _subscriber = within(
        "subscribe to stats",
        rig.client
            .declare_subscriber(rig.keys.stats())
            .callback(move |sample| {
                let stats: protocol::Stats =
                    protocol::decode(&sample.payload().to_bytes()).expect("Stats decodes");
                sink.lock().unwrap().push(stats);
            }),
    )
    .await
    .expect("stats subscriber");
    rig.param(&set_params(&[
        ("integrator", WireValue::Str("implicit_euler".into())),
        ("integrator.newton_max_iter", WireValue::Int(2)),
        ("integrator.newton_tol", WireValue::Float(1e-16)),
        ("integrator.cg_tol", WireValue::Float(1e-6)),
    ]))
    .await
    .expect("the parameters apply");
    let take = || std::mem::take(&mut *received.lock().unwrap());
    take();
    let marked = eventually("stats counting 200 unconverged steps", TIMEOUT, || {
        take()
            .into_iter()
            .filter_map(|s| s.newton.map(|n| (s.tick, s.paused, n)))
            .find(|(_, _, n)| n.unconverged >= 200)
    })
    .await;
    let (tick, paused, newton) = marked;
    eprintln!("tick {tick}: {newton:?}");
    assert!(!paused);
    assert!(!newton.converged, "{newton:?}");
    assert_eq!(newton.iters, 2);
    assert!(newton.residual > 1e-16, "{newton:?}");
    // Still running: the tick moves on, and nothing paused it.
    let later = eventually("a later stats", TIMEOUT, || {
        take().into_iter().find(|s| s.tick > tick + 10)
    })
    .await;
    assert!(!later.paused);
    let stopped: Vec<Event> = events
        .pending()
        .into_iter()
        .filter(|e| matches!(e.kind, EventKind::Paused | EventKind::Blowup))
        .collect();
    assert!(stopped.is_empty(), "{stopped:?}");
    rig.shutdown().await;
}
