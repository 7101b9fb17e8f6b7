//! Steps that go wrong: a blow-up rolls back to the last good state, the `halve_dt` policy
//! finds a stable step, and unconverged implicit steps are counted but never pause the run;
//! constrained blow-ups are caught at the same tick headless and in the daemon, and the
//! stats carry the energy and drift of the state they report.

use std::sync::{Arc, Mutex};

use crate::common_daemon::{ask_raw, within, Rig, TIMEOUT};
use crate::{constant, eventually, set_params};
use particled::daemon::config::Settings;
use particled::protocol::{self, Code, ControlCmd, Event, EventKind, ParamCmd, WireValue};
use serde_json::json;

/// Pulls particle_on_line's particle with 10 N and switches to explicit Euler at `dt`.
async fn pull_under_euler(rig: &Rig, dt: f64) {
    rig.force(&constant("pull", vec![0], [0.0, 10.0, 0.0], None))
        .await
        .expect("force set");
    rig.param(&set_params(&[
        ("integrator", WireValue::Str("euler".into())),
        ("dt", WireValue::Float(dt)),
    ]))
    .await
    .expect("params set");
}

/// A step that blows up leaves the simulation at its last good state, paused, with a
/// `blowup` event carrying the diagnostics, and the `step` is answered with code `blowup`; it never holds or publishes a NaN. Found by the
/// penalty sweep: a NaN used to stay in the state after the blow-up, so every later step
/// failed too. The energy guard now catches the growth within a few steps, long before any
/// overflow, so the state it rolls back to is still a sane one to go on from.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_a_blow_up_rolls_back_to_the_last_good_state() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    // Explicit Euler at h w = 0.5 * 31.6: the amplitude grows ~16x a step.
    pull_under_euler(&rig, 0.5).await;
    let err = rig
        .control(ControlCmd::Step { n: 1000 })
        .await
        .expect_err("the run blows up");
    // The simulation's verdict, with its own code; the message gives the guard's reason
    // and where the run stopped.
    assert_eq!(err.code, Code::Blowup, "{err}");
    let blowup = events.next_of(EventKind::Blowup).await;
    let snap = rig.snapshot().await;
    assert!(err.message.starts_with("energy "), "{err}");
    assert!(
        err.message
            .ends_with(&format!("; rolled back to tick {} and paused", snap.tick)),
        "{err}"
    );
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

/// Steps explicit Euler at h = 0.03 on the pulled penalty particle (the damped mode of
/// w = 31.6, zeta = 0.33 is stable below h = 0.021; here its energy grows about 27 % a step),
/// one `step` at a time when `poll`, with a `param get` and a `pause` after each, until the
/// guard catches the growth: the tick it rolled back to.
async fn blowup_tick(poll: bool) -> u64 {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    pull_under_euler(&rig, 0.03).await;
    let steps = if poll { 1 } else { 1000 };
    let mut caught = false;
    for _ in 0..1000 {
        if rig.control(ControlCmd::Step { n: steps }).await.is_err() {
            caught = true;
            break;
        }
        let get = ParamCmd::Get {
            names: Some(vec!["dt".into(), "integrator".into()]),
        };
        let (_, values) =
            ask_raw(&rig.client, rig.keys.param(), Some(protocol::encode(&get))).await;
        assert!(values.is_ok(), "{values:?}");
        rig.control(ControlCmd::Pause {}).await.expect("pause");
    }
    assert!(
        caught,
        "the energy grew 1000 steps and the guard never saw it (poll: {poll})"
    );
    let blowup = events.next_of(EventKind::Blowup).await;
    assert!(
        blowup.reason.as_deref().unwrap_or("").contains("energy"),
        "{blowup:?}"
    );
    let tick = rig.snapshot().await.tick;
    assert_eq!(blowup.tick, tick);
    rig.shutdown().await;
    tick
}

/// The guard's energy reference moves only with an applied `param set`, a reset or a roll
/// back: a client that polls a parameter, pauses and steps one tick at a time while the
/// energy grows is caught at the very tick a single long `step` is. (Every `param get`,
/// `pause` and `step` used to take a new reference, so polling switched the check off.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn regression_polling_a_parameter_does_not_blind_the_guard() {
    let straight = blowup_tick(false).await;
    assert!(straight > 5 && straight < 200, "caught at tick {straight}");
    let polled = blowup_tick(true).await;
    assert_eq!(polled, straight);
}

/// With `guard.policy = "halve_dt"` a blow-up halves dt and the run goes on from the last
/// good state, until the step is small enough to be stable.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_halve_dt_policy_finds_a_stable_step() {
    let mut settings = particled::daemon::config::Settings::default();
    settings.guard.policy = particled::daemon::config::BlowupPolicy::HalveDt;
    let rig = Rig::start_with(settings, true).await;
    let events = rig.events().await;
    pull_under_euler(&rig, 0.5).await;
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

/// A shipped scene, its text edited by `edit`.
fn shipped_scene(name: &str, edit: impl Fn(String) -> String) -> particled::sim::Scene {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/scenes")
        .join(format!("{name}.toml"));
    let text = edit(std::fs::read_to_string(&path).expect("the scene reads"));
    particled::sim::Scene::parse(&text, &path.display().to_string()).expect("the scene parses")
}

/// One sample of a headless run's JSON lines.
#[derive(serde::Deserialize)]
struct Sample {
    tick: u64,
    x: Vec<[f64; 3]>,
    v: Vec<[f64; 3]>,
}

/// The same constrained blow-ups, run headless (`headless::simulate`, what `particled
/// simulate` runs) and in the daemon after `param set integrator=...` and a long `step`:
/// each is caught at the same tick, for the same reason to the last digit, and the daemon
/// rolls back to the last state the headless run kept (as its file gives it), publishes a
/// `blowup`
/// event that names that tick and refuses the `step` with `internal`. The cases: the rod
/// chain under rk4 (with the projection; energy, near t = 2.3 s) and under symplectic Euler
/// without the projection (its drift: a link more than its length off), the bead under
/// explicit Euler (its energy grows every swing), the compliant-rod cloth under rk4, and an
/// XPBD cloth of stiffer rods at one substep, which gains energy. Choosing an integrator
/// the scene flags also warns, in the reply.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn constrained_blow_ups_are_caught_at_the_same_tick_headless_and_in_the_daemon() {
    use particled::headless::{self, Failure, Format, RunOptions};
    use particled::sim::Method;
    let unprojected = |t: String| {
        t.replace(
            "rtf = 1.0\n",
            "rtf = 1.0\nconstraints = { project = false }\n",
        )
    };
    let stiff = |t: String| {
        t.replace("substeps = 10", "substeps = 1")
            .replace("alpha = 0.002 ", "alpha = 0.0002 ")
    };
    let same = |t: String| t;
    let cases: [(particled::sim::Scene, Method); 5] = [
        (shipped_scene("rod_chain", same), Method::Rk4),
        (
            shipped_scene("rod_chain", unprojected),
            Method::SymplecticEuler,
        ),
        (shipped_scene("bead_on_wire", same), Method::Euler),
        (shipped_scene("cloth_xpbd", same), Method::Rk4),
        (shipped_scene("cloth_xpbd", stiff), Method::Xpbd),
    ];
    for (scene, method) in cases {
        let opts = RunOptions {
            method: Some(method),
            dt: None,
            steps: 2000,
            every: 1,
            guard_factor: Settings::default().guard.energy_factor,
        };
        let mut out = Vec::new();
        let summary = headless::simulate(&scene, &opts, &mut out, Format::JsonLines)
            .expect("the headless run writes");
        let Some((tick, Failure::Blowup(blowup))) = summary.failure.clone() else {
            panic!("{} {method}: no blow-up headless: {summary}", scene.name);
        };
        let text = String::from_utf8(out).expect("utf-8");
        let kept: Sample =
            serde_json::from_str(text.lines().last().expect("samples")).expect("a sample");
        assert_eq!(
            kept.tick,
            tick - 1,
            "the last sample is the last good state"
        );
        eprintln!("{} {method}: headless, step {tick} {blowup}", scene.name);

        let rig = Rig::start_scene(Settings::default(), scene.clone(), true).await;
        let events = rig.events().await;
        let applied = rig
            .param(&set_params(&[(
                "integrator",
                WireValue::Str(method.name().into()),
            )]))
            .await
            .expect("the integrator is set");
        let flagged = scene.cannot_hold.iter().any(|(m, _)| *m == method);
        let warning = applied
            .detail
            .as_ref()
            .and_then(|d| d.get("warning"))
            .and_then(|w| w.as_str().map(String::from));
        assert_eq!(
            warning.is_some(),
            flagged,
            "{} {method}: {warning:?}",
            scene.name
        );
        if let Some(w) = &warning {
            assert!(
                w.starts_with(&format!("{method} cannot hold this scene")),
                "{w}"
            );
        }
        let err = rig
            .control(ControlCmd::Step { n: 2000 })
            .await
            .expect_err("the run blows up");
        assert_eq!(err.code, Code::Blowup, "{err}");
        let event = events.next_of(EventKind::Blowup).await;
        assert_eq!(event.tick, tick - 1, "{} {method}", scene.name);
        assert_eq!(event.reason.as_deref(), Some(blowup.to_string().as_str()));
        let detail = event.detail.as_ref().expect("diagnostics");
        assert_eq!(detail["rolled_back_to"], json!(tick - 1));
        assert_eq!(detail["integrator"], json!(method.name()));
        assert_eq!(detail["action"], json!("paused"));
        let snap = rig.snapshot().await;
        assert_eq!(snap.tick, tick - 1);
        // The file's numbers are Rust's shortest round-trip form, but serde_json reads
        // them back to within an ulp, not always exactly.
        let near = |a: &[[f64; 3]], b: &[[f64; 3]]| {
            a.len() == b.len()
                && a.iter().flatten().zip(b.iter().flatten()).all(|(p, q)| {
                    (p - q).abs() <= 2.0 * f64::EPSILON * p.abs().max(f64::MIN_POSITIVE)
                })
        };
        let name = &scene.name;
        assert!(
            near(&snap.x, &kept.x),
            "{name} {method}: {:?} against {:?}",
            snap.x,
            kept.x
        );
        assert!(
            near(&snap.v, &kept.v),
            "{name} {method}: {:?} against {:?}",
            snap.v,
            kept.v
        );
        rig.shutdown().await;
    }
}

/// The stats carry the system's energy and drift, of the state they report: the rod chain
/// steps 300 ticks in the daemon under its own dopri5 and under symplectic Euler (which the
/// projection holds), no blow-up comes, and the first stats at tick 300 carry the energy,
/// the constraint drift (after and before the projection) and the projection's passes of
/// the same run taken in-process, bit for bit. (The energy used to be whatever the stats
/// publisher had last asked for: 0 J, the chain's energy at rest, after a `step` that had
/// taken it to 2e6 J.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_stats_carry_the_energy_and_drift_of_the_state_they_report() {
    use particled::sim::Method;
    let scene = shipped_scene("rod_chain", |t| t);
    for method in [Method::Dopri5, Method::SymplecticEuler] {
        let mut sim = scene.build_with(Some(method), None);
        for _ in 0..300 {
            sim.step().expect("a step");
        }
        let energy = sim.energy();
        let drift = sim.last_report().drift;

        let mut settings = Settings::default();
        settings.publish.stats_hz = 50.0;
        let rig = Rig::start_scene(settings, scene.clone(), true).await;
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
        rig.param(&set_params(&[(
            "integrator",
            WireValue::Str(method.name().into()),
        )]))
        .await
        .expect("the integrator is set");
        let done = rig
            .control(ControlCmd::Step { n: 300 })
            .await
            .expect("the steps run");
        assert_eq!(done.tick, 300);
        let stats = eventually("stats at tick 300", TIMEOUT, || {
            received
                .lock()
                .unwrap()
                .iter()
                .find(|s| s.tick == 300)
                .cloned()
        })
        .await;
        assert_eq!(stats.energy.total, energy.total, "{method}");
        assert_eq!(stats.energy.kinetic, energy.kinetic, "{method}");
        let c = stats.constraints.expect("stats.constraints");
        assert_eq!(c.drift, drift.max, "{method}");
        assert_eq!(c.drift_unprojected, drift.unprojected, "{method}");
        assert_eq!(c.projection_passes, drift.passes, "{method}");
        assert!(c.drift <= 1e-6 && c.degraded == 0, "{method}: {c:?}");
        eprintln!(
            "{method}: stats at tick 300: energy {:?}, {c:?}",
            stats.energy
        );
        let stopped: Vec<Event> = events
            .pending()
            .into_iter()
            .filter(|e| e.kind == EventKind::Blowup)
            .collect();
        assert!(stopped.is_empty(), "{stopped:?}");
        rig.shutdown().await;
    }
}
