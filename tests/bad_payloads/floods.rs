//! Floods: a burst of drag updates coalesced to the last target, a mouse stream applied at
//! most once per step, refusals past the burst counted exactly in summaries, and commands on
//! one id kept in order around coalesced drags.

use std::future::IntoFuture;
use std::time::{Duration, Instant};

use crate::common_daemon::{detail_code, python, within, Rig, PATIENCE};
use crate::{put, Collected};
use particled::daemon::bus::msgpack;
use particled::daemon::config::Settings;
use particled::protocol::{self, Event, EventKind, ForceCmd, ParamCmd, WireValue};
use zenoh::qos::CongestionControl;
use zenoh::Session;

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

/// Puts a command of its own after everything sent so far and returns every event before its
/// echo: commands on the bus reach the queue in the order sent, and once the last drag is in
/// force, nothing sent before the marker is applied after it.
async fn events_before_a_marker(rig: &Rig, events: &Collected) -> Vec<Event> {
    let marker = serde_json::json!({"op": "clear", "id": "marker"});
    put(&rig.client, rig.keys.force(), python(marker.clone())).await;
    events.until(&marker).await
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
        ttl_ms: None,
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
            started.elapsed() < sent + PATIENCE,
            "the last target was not applied: {:?}",
            snap.forces
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    };
    let seen = events_before_a_marker(&rig, &events).await;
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
            started.elapsed() < sent + PATIENCE,
            "the last target was not applied"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let ticks: Vec<u64> = events_before_a_marker(&rig, &events)
        .await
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

/// A summary's count of refusals, if the event is one.
fn suppressed_of(e: &Event) -> Option<u64> {
    e.detail
        .as_ref()
        .and_then(|d| d.get("suppressed"))
        .and_then(|n| n.as_u64())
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
    // Events are never dropped, so every put's outcome comes: read until all are accounted
    // for (the deadline only turns a lost outcome into a failure instead of a hang).
    let mut seen = Vec::new();
    let accounted = |seen: &[Event]| -> usize {
        seen.iter()
            .filter(|e| e.key.as_deref() == Some(key.as_str()))
            .map(|e| match (e.kind, suppressed_of(e)) {
                (EventKind::Applied, _) => 1,
                (EventKind::Rejected, Some(n)) => n as usize,
                (EventKind::Rejected, None) => 1,
                _ => 0,
            })
            .sum()
    };
    while accounted(&seen) < PUTS {
        assert!(
            started.elapsed() < sent + PATIENCE,
            "{} of {PUTS} outcomes came",
            accounted(&seen)
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
        seen.extend(events.take());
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
    let suppressed = suppressed_of;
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
