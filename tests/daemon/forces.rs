//! Client forces: a dragging force holds the particle where the penalty balances it, and a
//! client's forces go when its session closes.

use std::time::{Duration, Instant};

use crate::common_daemon::{ask, within, Rig, PATIENCE};
use crate::{constant, set_params, DAMPING, DT, MASS, PENALTY_K};
use particled::protocol::{self, Code, ControlCmd, Event, EventKind, ForceCmd, WireValue};
use serde_json::json;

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
        ttl_ms: None,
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
            closed.elapsed() < PATIENCE,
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

/// A force tagged with a client whose liveliness token is not alive would never be released:
/// it is refused with `not_found` and changes nothing. Once the token is declared the same
/// command applies, and once it goes a new one is refused again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_force_of_a_client_that_is_not_alive_is_refused() {
    let rig = Rig::start(true).await;
    const CLIENT: &str = "ghost";
    let pull = constant("pull", vec![0], [0.0, 1.0, 0.0], Some(CLIENT));
    let refused = rig.force(&pull).await.expect_err("no token: refused");
    assert_eq!(refused.code, Code::NotFound, "{refused}");
    assert!(refused.message.contains("not alive"), "{refused}");
    assert!(rig.snapshot().await.forces.is_empty());

    let other = rig.connect().await;
    let token_key = rig.keys.client(CLIENT).expect("a valid client name");
    let token = within("declare", other.liveliness().declare_token(&token_key))
        .await
        .expect("token");
    // The daemon sees the token a moment after it is declared.
    let applied = eventually_ok(|| rig.force(&pull)).await;
    assert_eq!(applied.kind, EventKind::Applied);
    assert_eq!(rig.snapshot().await.forces, vec![pull.clone()]);

    drop(token);
    within("close", other.close()).await.expect("closes");
    let again = constant("again", vec![0], [0.0, 1.0, 0.0], Some(CLIENT));
    let start = Instant::now();
    loop {
        let snap = rig.snapshot().await;
        if snap.forces.is_empty() {
            break;
        }
        assert!(
            start.elapsed() < PATIENCE,
            "not released: {:?}",
            snap.forces
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let refused = rig.force(&again).await.expect_err("token gone: refused");
    assert_eq!(refused.code, Code::NotFound, "{refused}");
    rig.shutdown().await;
}

/// Retries `f` until it succeeds, for at most [`PATIENCE`].
async fn eventually_ok<T, F, Fut>(mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T, particled::protocol::Error>>,
{
    let start = Instant::now();
    loop {
        match f().await {
            Ok(out) => return out,
            Err(e) => assert!(start.elapsed() < PATIENCE, "still refused: {e}"),
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// A drag with `ttl_ms` is a deadman: with no drag of its id after it, the spring is released
/// (a `released` event naming it, and gone from the snapshot), never before `ttl_ms` has
/// passed since it was applied; a drag without `ttl_ms` stays.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drag_with_a_ttl_is_released_unless_renewed() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    let drag = |id: &str, ttl_ms| ForceCmd::Drag {
        id: id.into(),
        particle: 0,
        target: [0.0, 0.2, 0.0],
        stiffness: 100.0,
        damping_ratio: 1.0,
        client: None,
        ttl_ms,
    };
    const TTL: u64 = 150;
    rig.force(&drag("stays", None)).await.expect("applied");
    let sent = Instant::now();
    rig.force(&drag("deadman", Some(TTL)))
        .await
        .expect("applied");
    let released = events.next_of(EventKind::Released).await;
    let waited = sent.elapsed();
    assert!(
        waited >= Duration::from_millis(TTL),
        "released after {waited:?}"
    );
    let detail = released.detail.expect("what was released");
    assert_eq!(detail.get("ids"), Some(&json!(["deadman"])));
    assert!(released.reason.unwrap_or_default().contains("ttl_ms"));
    assert_eq!(rig.snapshot().await.forces, vec![drag("stays", None)]);
    // Out of range: refused, nothing set.
    let refused = rig.force(&drag("bad", Some(0))).await.expect_err("ttl 0");
    assert_eq!(refused.code, Code::OutOfRange, "{refused}");
    rig.shutdown().await;
}
