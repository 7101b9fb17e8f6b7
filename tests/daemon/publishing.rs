//! What the daemon publishes and says about itself: states paced at the configured rate (and
//! as fast as possible at rtf = 0), `info` and the snapshot.

use std::future::IntoFuture;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::common_daemon::{ask, ask_raw, within, Rig, PATIENCE};
use crate::{constant, eventually, set_params, DT, PENALTY_K};
use particled::daemon::config::Settings;
use particled::protocol::{
    self, ControlCmd, EventKind, ForceCmd, Info, ParamKind, Snapshot, State, WireValue,
};

/// Relative distance of `t` from `tick * dt` (infinite if t is not 0 at tick 0).
fn clock_error(state: &State, dt: f64) -> f64 {
    let expected = state.tick as f64 * dt;
    match state.tick {
        0 if state.t == 0.0 => 0.0,
        0 => f64::INFINITY,
        _ => (state.t - expected).abs() / expected,
    }
}

/// Whether `state`, which arrived at `at`, is ahead of the wall clock since `since` (an
/// instant before the daemon started): a run paced at rtf = 1 never is (its first step
/// anchors the schedule and step n starts no sooner than n - 1 periods later), beyond the
/// step it is in and rounding.
fn ahead_of_the_wall_clock(state: &State, at: Instant, since: Instant, dt: f64) -> bool {
    state.t > at.duration_since(since).as_secs_f64() + 2.0 * dt
}

/// The states published at rtf = 1 are paced (none ahead of the wall clock), and at rtf = 0
/// the run gets ahead of it, which pacing never allows; t is tick * dt throughout. The rates
/// themselves depend on the machine and are the benchmarks' (daemon_latency, daemon_flood).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn state_is_published_and_paced_at_the_configured_rate() {
    let mut settings = Settings::default();
    settings.publish.state_hz = 200.0;
    let since = Instant::now();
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
    let take_at_least = |n: usize| {
        let received = &received;
        move || {
            let mut states = received.lock().unwrap();
            (states.len() >= n).then(|| std::mem::take(&mut *states))
        }
    };

    // The first state: one particle, with velocities, on the line at the start.
    let (_, first) = eventually("a first state", PATIENCE, || take().into_iter().next()).await;
    assert_eq!(first.x.len(), 1);
    assert_eq!(first.v.as_ref().map(Vec::len), Some(1));
    assert!(first.x[0].iter().all(|c| c.is_finite()));

    // At rtf = 1: paced, never ahead of the wall clock.
    take();
    let paced = eventually("50 states at rtf 1", PATIENCE, take_at_least(50)).await;
    let (at, last) = paced.last().expect("states");
    eprintln!(
        "rtf 1: tick {} after {:.2} s of wall time",
        last.tick,
        at.duration_since(since).as_secs_f64()
    );
    for (at, state) in &paced {
        assert!(
            !ahead_of_the_wall_clock(state, *at, since, DT),
            "at rtf = 1, tick {} (t = {}) came {:.3} s after the daemon started",
            state.tick,
            state.t,
            at.duration_since(since).as_secs_f64()
        );
    }

    // As fast as possible: the run gets ahead of the wall clock, by far.
    let ack = rig
        .param(&set_params(&[("rtf", WireValue::Float(0.0))]))
        .await
        .expect("rtf = 0 is accepted");
    assert_eq!(ack.kind, EventKind::Applied);
    take();
    let mut fast = Vec::new();
    eventually(
        "at rtf = 0, a state twice ahead of the wall clock",
        PATIENCE,
        || {
            fast.extend(take());
            let (at, state) = fast.last()?;
            (state.t > 2.0 * at.duration_since(since).as_secs_f64()).then_some(())
        },
    )
    .await;
    let (at, ahead) = fast.last().expect("states");
    eprintln!(
        "rtf 0: t = {:.2} s after {:.2} s of wall time",
        ahead.t,
        at.duration_since(since).as_secs_f64()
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
    assert!(dt.min_exclusive, "dt excludes 0");
    assert!(!k.min_exclusive, "penalty.k may be 0");
    assert!(info.additions.iter().any(|a| a == "info.min_exclusive"));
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
        ttl_ms: None,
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

/// `stats.states` counts the states the daemon sent: a subscriber never receives more than
/// that, and once it has received some, the count has passed them (what the bus dropped on
/// the way is the difference).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stats_count_the_states_published_and_a_subscriber_receives_no_more() {
    let mut settings = Settings::default();
    settings.publish.state_hz = 200.0;
    settings.publish.stats_hz = 50.0;
    let rig = Rig::start_with(settings, false).await;
    let received = Arc::new(Mutex::new(0u64));
    let counter = received.clone();
    let _states = within(
        "subscribe to states",
        rig.client
            .declare_subscriber(rig.keys.state())
            .callback(move |_| *counter.lock().unwrap() += 1)
            .into_future(),
    )
    .await
    .expect("state subscriber");
    let stats = rig.stats().await;
    let received_now = || *received.lock().unwrap();
    eventually("twenty states", PATIENCE, || {
        (received_now() >= 20).then_some(())
    })
    .await;
    rig.control(ControlCmd::Pause {}).await.expect("paused");
    // Every state received was counted before it was sent, so a count made after the states
    // are counted here has passed them: one step later, the stats of that step's tick.
    let received = received_now();
    let stepped = rig
        .control(ControlCmd::Step { n: 1 })
        .await
        .expect("a step");
    let counts = within("stats after the step", async {
        loop {
            let sample = stats.recv_async().await.expect("stats");
            let s: protocol::Stats = protocol::decode(&sample.payload().to_bytes()).expect("Stats");
            if s.tick >= stepped.tick {
                return s.states.expect("stats.states");
            }
        }
    })
    .await;
    assert!(
        received <= counts.published,
        "{received} received, {counts:?}"
    );
    assert!(counts.published >= 20 && received >= 20, "{counts:?}");
    assert!(rig
        .info()
        .await
        .additions
        .iter()
        .any(|a| a == "stats.states"));
    rig.shutdown().await;
}
