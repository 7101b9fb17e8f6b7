//! The daemon under load: commands apply in the order they were sent, every command has
//! exactly one outcome, `info`, snapshots and run control get through a full command queue,
//! and a flood past the rate limit is shed and counted.

use std::future::IntoFuture;

use crate::common_daemon::{detail_code, particle_on_line, within, Rig, TIMEOUT};
use crate::{constant, set_params};
use particled::daemon::bus::msgpack;
use particled::daemon::config::Settings;
use particled::protocol::{self, Code, ControlCmd, EventKind, Stats, WireValue};

/// Puts and gets sent back to back, without waiting for any answer, apply in the order they
/// were sent: the `applied` events carry the values in sending order and the last one wins.
/// (Queries used to be decoded and queued from a task each, so two could swap.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn puts_and_gets_sent_back_to_back_apply_in_the_order_they_were_sent() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    const N: usize = 60;
    let mut pending = Vec::new();
    for i in 0..N {
        let cmd = set_params(&[("penalty.k", WireValue::Float(1000.0 + i as f64))]);
        let payload = protocol::encode(&cmd);
        if i % 2 == 0 {
            let get = rig
                .client
                .get(rig.keys.param())
                .payload(payload)
                .encoding(msgpack())
                .timeout(TIMEOUT);
            pending.push(
                within("a get is sent", get.into_future())
                    .await
                    .expect("sent"),
            );
        } else {
            let put = rig
                .client
                .put(rig.keys.param(), payload)
                .encoding(msgpack());
            within("a put is sent", put.into_future())
                .await
                .expect("sent");
        }
    }
    for replies in pending {
        let reply = within("a reply", replies.recv_async())
            .await
            .expect("a reply");
        assert!(reply.result().is_ok(), "the set was refused");
    }
    let mut applied = Vec::new();
    while applied.len() < N {
        let event = events.next().await;
        assert_eq!(event.kind, EventKind::Applied, "{event:?}");
        let k = event.cmd.as_ref().expect("the command")["values"]["penalty.k"]
            .as_f64()
            .expect("k");
        applied.push(k);
    }
    let sent: Vec<f64> = (0..N).map(|i| 1000.0 + i as f64).collect();
    assert_eq!(applied, sent);
    let snap = rig.snapshot().await;
    assert_eq!(snap.params["penalty.k"], WireValue::Float(sent[N - 1]));
    rig.shutdown().await;
}

/// With a command lane of 8 places drained one a step, and a step every 0.2 s, a burst of
/// 100 force puts fills the lane: every put still has exactly one outcome (applied or
/// rejected with `incorrect_state`), `info` answers at once from its cache, and a snapshot
/// and `pause` get through their own lane and are applied at the next boundary, after
/// everything queued ahead of them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn info_and_pause_get_through_a_full_command_lane_and_no_outcome_is_lost() {
    let mut settings = Settings::default();
    settings.commands.queue_capacity = 8;
    settings.commands.max_per_step = 1;
    settings.commands.rejection_burst = 1000;
    let mut scene = particle_on_line();
    scene.rtf = 0.005; // dt = 1 ms: one step every 0.2 s of wall time
    settings.publish.stats_hz = 50.0;
    let rig = Rig::start_scene(settings, scene, false).await;
    let events = rig.events().await;
    let stats = rig.stats().await;
    const N: usize = 100;
    for i in 0..N {
        let cmd = constant(&format!("f{i}"), vec![0], [0.0, 1.0, 0.0], None);
        rig.put_raw(rig.keys.force(), protocol::encode(&cmd)).await;
    }
    let info = rig.info().await;
    assert_eq!(info.name, "particle_on_line");
    assert!(info.session.is_some(), "{info:?}");
    // A snapshot is answered at the next boundary, after what the flood queued ahead of it.
    let during = rig.snapshot().await;
    assert!(!during.forces.is_empty(), "{:?}", during.forces);
    let paused = rig
        .control(ControlCmd::Pause {})
        .await
        .expect("pause is applied");
    assert_eq!(paused.kind, EventKind::Paused);
    let (mut applied, mut rejected) = (0, 0);
    loop {
        let event = events.next().await;
        match event.kind {
            EventKind::Applied => applied += 1,
            EventKind::Rejected => {
                assert_eq!(detail_code(&event), Some("incorrect_state"), "{event:?}");
                assert!(
                    event
                        .reason
                        .as_deref()
                        .unwrap_or("")
                        .contains("queue is full"),
                    "{event:?}"
                );
                rejected += 1;
            }
            EventKind::Paused => break,
            other => panic!("unexpected {other:?}"),
        }
    }
    assert!(rejected >= N - 8 - 2, "{rejected} rejected");
    assert_eq!(applied + rejected, N, "every put has one outcome");
    // The pause came after every put: all applied ones are in the snapshot.
    let snap = rig.snapshot().await;
    assert_eq!(snap.forces.len(), applied);
    // And once nothing waits, stats count every refusal.
    let queue = within("stats with an empty queue", async {
        loop {
            let sample = stats.recv_async().await.expect("stats");
            let stats: Stats = protocol::decode(&sample.payload().to_bytes()).expect("Stats");
            let queue = stats.queue.expect("stats.queue");
            // Earlier stats (from the flood) show the puts still waiting.
            if queue.commands == 0 && queue.control == 0 {
                return queue;
            }
        }
    })
    .await;
    assert_eq!(
        (queue.commands, queue.control, queue.refused_control),
        (0, 0, 0)
    );
    assert!(rig
        .info()
        .await
        .additions
        .iter()
        .any(|a| a == "stats.queue"));
    rig.shutdown().await;
}

/// A snapshot never takes a place in the queue: with the control lane full (two places,
/// and a step every 0.2 s), it is still answered, after the `pause` queued ahead of it and at
/// the tick that pause stopped on; and while the run is paused, more snapshots are answered
/// at once from the same copy.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_snapshot_is_answered_through_a_full_control_lane_after_what_came_before_it() {
    let mut settings = Settings::default();
    settings.commands.control_capacity = 2;
    settings.commands.rejection_burst = 1000;
    let mut scene = particle_on_line();
    scene.rtf = 0.005; // dt = 1 ms: one step every 0.2 s of wall time
    let rig = Rig::start_scene(settings, scene, false).await;
    let events = rig.events().await;
    const N: usize = 10;
    for _ in 0..N {
        rig.put_raw(rig.keys.control(), protocol::encode(&ControlCmd::Pause {}))
            .await;
    }
    let snap = rig.snapshot().await;
    let (mut paused_at, mut refused) = (None, 0);
    while paused_at.is_none() || refused < N - 2 {
        let event = events.next().await;
        match event.kind {
            EventKind::Paused => paused_at = Some(event.tick),
            EventKind::Rejected if event.reason.as_deref().unwrap_or("").contains("full") => {
                refused += 1
            }
            // A second pause while paused is refused for the state, not for room.
            EventKind::Rejected => {}
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(
        Some(snap.tick),
        paused_at,
        "the snapshot came after the pause"
    );
    for _ in 0..3 {
        let again = rig.snapshot().await;
        assert_eq!(
            (again.tick, again.t.to_bits()),
            (snap.tick, snap.t.to_bits())
        );
    }
    rig.shutdown().await;
}

/// A snapshot asked right after a put, without waiting for the put's outcome, shows it:
/// its ticket counts the put as queued ahead of it, so the copy a paused loop already has
/// (made for the previous snapshot, with nothing changed since) does not answer it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_snapshot_right_after_a_put_shows_it_even_from_a_paused_loop_s_copy() {
    let rig = Rig::start(true).await;
    let first = rig.snapshot().await;
    assert_eq!(
        rig.snapshot().await.tick,
        first.tick,
        "paused: nothing moves"
    );
    for i in 0..20 {
        let k = 2000.0 + f64::from(i);
        let cmd = set_params(&[("penalty.k", WireValue::Float(k))]);
        rig.put_raw(rig.keys.param(), protocol::encode(&cmd)).await;
        let snap = rig.snapshot().await;
        assert_eq!(snap.params["penalty.k"], WireValue::Float(k), "put {i}");
    }
    rig.shutdown().await;
}

/// Past `commands.rate_hz` a command is shed at the door: refused like a full queue (a
/// `rejected` event for a put, an error reply for a get) and counted in `stats.queue.shed`,
/// while a drag's stream of targets (which coalesces) and run control still get through.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_past_the_rate_limit_are_shed_and_counted_and_drags_and_control_pass() {
    let mut settings = Settings::default();
    settings.commands.rate_hz = 1e-6; // no token comes back within the test
    settings.commands.rate_burst = 5;
    settings.commands.rejection_burst = 1000;
    settings.publish.stats_hz = 50.0;
    let rig = Rig::start_with(settings, false).await;
    let events = rig.events().await;
    let stats = rig.stats().await;
    const N: usize = 30;
    for i in 0..N {
        let cmd = set_params(&[("air.kd", WireValue::Float(1.0 + i as f64 * 1e-3))]);
        rig.put_raw(rig.keys.param(), protocol::encode(&cmd)).await;
    }
    let (mut applied, mut shed) = (0, 0);
    while applied + shed < N {
        let event = events.next().await;
        match event.kind {
            EventKind::Applied => applied += 1,
            EventKind::Rejected => {
                assert_eq!(detail_code(&event), Some("incorrect_state"), "{event:?}");
                let reason = event.reason.as_deref().unwrap_or("");
                assert!(reason.contains("rate limit"), "{event:?}");
                shed += 1;
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(
        (applied, shed),
        (5, N - 5),
        "the burst passes, the rest is shed"
    );
    // The first five values applied, in order: the last applied is the fifth.
    let kd = rig
        .param(&protocol::ParamCmd::Get {
            names: Some(vec!["air.kd".into()]),
        })
        .await;
    let e = kd.expect_err("a get over the limit is refused too");
    assert_eq!(e.code, Code::IncorrectState, "{e:?}");
    assert!(e.message.contains("rate limit"), "{e:?}");
    // A drag put is not limited; run control is not either.
    let drag = protocol::ForceCmd::Drag {
        id: "mouse".into(),
        particle: 0,
        target: [0.0, 0.1, 0.0],
        stiffness: 100.0,
        damping_ratio: 1.0,
        client: None,
        ttl_ms: None,
    };
    rig.put_raw(rig.keys.force(), protocol::encode(&drag)).await;
    let paused = rig
        .control(ControlCmd::Pause {})
        .await
        .expect("pause applies");
    assert_eq!(paused.kind, EventKind::Paused);
    let snap = rig.snapshot().await;
    assert_eq!(snap.params["air.kd"], WireValue::Float(1.0 + 4.0 * 1e-3));
    assert!(
        snap.forces
            .iter()
            .any(|f| matches!(f, protocol::ForceCmd::Drag { id, .. } if id == "mouse")),
        "{:?}",
        snap.forces
    );
    let queue = within("stats counting what was shed", async {
        loop {
            let sample = stats.recv_async().await.expect("stats");
            let stats: Stats = protocol::decode(&sample.payload().to_bytes()).expect("Stats");
            let queue = stats.queue.expect("stats.queue");
            if queue.shed == (N - 5 + 1) as u64 {
                return queue;
            }
            assert!(queue.shed <= (N - 5 + 1) as u64, "{queue:?}");
        }
    })
    .await;
    assert_eq!((queue.refused_commands, queue.refused_control), (0, 0));
    rig.shutdown().await;
}

/// Clients that send at once, each a put and then a snapshot, each see their own put in the
/// snapshot. Their puts reach the daemon on different links, whose callbacks run at the same
/// time; a snapshot waits for the commands counted as queued ahead of it, and that count
/// must not run ahead of the queue's order (a put counted before another client's that was
/// queued first would let a snapshot through without the earlier one applied).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_putting_at_once_each_see_their_own_put_in_the_snapshot_after_it() {
    let rig = Rig::start(false).await;
    const CLIENTS: usize = 4;
    const ROUNDS: usize = 30;
    let mut clients = Vec::new();
    for c in 0..CLIENTS {
        let (session, keys) = (rig.connect().await, rig.keys.clone());
        clients.push(tokio::spawn(async move {
            let id = format!("client-{c}");
            for round in 0..ROUNDS {
                let fy = (round + 1) as f64 * 1e-3;
                let cmd = protocol::ForceCmd::Set {
                    id: id.clone(),
                    particles: vec![0],
                    force: [0.0, fy, 0.0],
                    client: None,
                };
                let put = session
                    .put(keys.force(), protocol::encode(&cmd))
                    .encoding(msgpack());
                within("a put is sent", put.into_future())
                    .await
                    .expect("sent");
                let snap: protocol::Snapshot =
                    crate::common_daemon::ask(&session, keys.snapshot(), None)
                        .await
                        .expect("a snapshot");
                let seen = snap.forces.iter().find_map(|f| match f {
                    protocol::ForceCmd::Set { id: i, force, .. } if *i == id => Some(force[1]),
                    _ => None,
                });
                assert_eq!(seen, Some(fy), "{id}, round {round}: {:?}", snap.forces);
            }
            within("close", session.close().into_future())
                .await
                .expect("closed");
        }));
    }
    for client in clients {
        client.await.expect("every client saw its puts");
    }
    rig.shutdown().await;
}
