//! The daemon's identity: one daemon to a name (a second one refuses to start, and of two
//! that find each other only once running, one gives way), and a dead stepping thread is
//! reported.

use std::future::IntoFuture;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::common_daemon::{ask, connect, particle_on_line, within, Rig, PATIENCE, TIMEOUT};
use particled::daemon::bus::{free_loopback_port, loopback_config};
use particled::daemon::config::Settings;
use particled::daemon::{Daemon, DaemonConfig, DaemonError, Ended};
use particled::protocol::{self, Code, ControlCmd, EventKind, Info};
use zenoh::query::ConsolidationMode;
use zenoh::sample::SampleKind;

/// A daemon refuses to start under a name whose `<sim>/alive` another daemon holds, and its
/// error names the holder's session.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_daemon_under_a_name_in_use_refuses_to_start() {
    let rig = Rig::start(true).await;
    let session = rig.info().await.session.expect("info.session");
    let port = free_loopback_port().expect("a port");
    let config = DaemonConfig {
        settings: Settings::default(),
        scene: particle_on_line(),
        name: None,
        zenoh: loopback_config(port, &[rig.port]).expect("config"),
        paused: true,
    };
    match within("the second daemon", Daemon::spawn(config)).await {
        Err(e @ DaemonError::NameTaken { .. }) => {
            let message = e.to_string();
            assert!(message.contains(&session), "{message}");
            assert!(message.contains("particle_on_line/alive"), "{message}");
        }
        Err(e) => panic!("refused for another reason: {e}"),
        Ok(_) => panic!("a second daemon started under the same name"),
    }
    // The first one is untouched.
    assert!(rig.control(ControlCmd::Step { n: 1 }).await.is_ok());
    rig.shutdown().await;
}

/// The stepping thread is supervised: if it dies, a `stopped` event says why, `P/alive` is
/// withdrawn, later commands are refused, the handle's `ended` says so (`particled run`
/// exits on it), and shutdown reports the panic.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dead_stepping_thread_withdraws_alive_and_says_why() {
    let rig = Rig::start(false).await;
    let events = rig.events().await;
    let alive = within(
        "subscribe to alive",
        rig.client
            .liveliness()
            .declare_subscriber(rig.keys.alive())
            .history(true)
            .into_future(),
    )
    .await
    .expect("liveliness subscriber");
    let first = within("alive is there", alive.recv_async())
        .await
        .expect("a sample");
    assert_eq!(first.kind(), SampleKind::Put);

    rig.daemon.inject_panic("an injected fault");
    let mut rig = rig;
    let ended = within("the handle hears of it", rig.daemon.ended()).await;
    assert!(
        matches!(&ended, Ended::Died(m) if m.contains("an injected fault")),
        "{ended:?}"
    );
    let stopped = events.next_of(EventKind::Stopped).await;
    let reason = stopped.reason.unwrap_or_default();
    assert!(reason.contains("an injected fault"), "{reason}");
    let gone = within("alive is withdrawn", alive.recv_async())
        .await
        .expect("a sample");
    assert_eq!(gone.kind(), SampleKind::Delete);
    let refused = rig
        .control(ControlCmd::Pause {})
        .await
        .expect_err("nobody steps any more");
    assert_eq!(refused.code, Code::Internal, "{refused}");

    let Rig { daemon, client, .. } = rig;
    let stopped = within("shutdown", daemon.shutdown()).await;
    assert!(matches!(stopped, Err(DaemonError::Panicked)), "{stopped:?}");
    client.close().await.expect("the client closes");
}

/// Two daemons under one name that find each other only after both have started: `b`
/// starts first, alone, trying every 2 s to reach a port where `a` then starts. Neither
/// sees the other's `<sim>/alive` before declaring its own (and Zenoh shows one token for
/// the two of them), so it is the look every second for another daemon's `info` that finds
/// them: within a few seconds exactly one of them runs, the other's handle `ended` names
/// the survivor's session, and only the survivor answers `info` under the name. (Which of
/// the two gives way is `name::gives_way_to`'s rule, tested on its own. Should `a` reach `b`
/// before its own start is done, its start fails with `NameTaken` instead; that is counted
/// as the same outcome.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn of_two_daemons_under_one_name_that_meet_late_one_gives_way() {
    let (port_a, port_b) = (
        free_loopback_port().expect("a port"),
        free_loopback_port().expect("a port"),
    );
    let config = |listen: u16, connect: &[u16]| {
        let mut zenoh = loopback_config(listen, connect).expect("config");
        zenoh
            .insert_json5("connect/retry", r#"{ "period_init_ms": 2000 }"#)
            .expect("a retry period");
        DaemonConfig {
            settings: Settings::default(),
            scene: particle_on_line(),
            name: None,
            zenoh,
            paused: true,
        }
    };
    let b = within("b starts alone", Daemon::spawn(config(port_b, &[port_a])))
        .await
        .expect("b starts");
    // A client of both daemons, watching the name's liveliness before `a` exists (it reaches
    // `a` once `a` listens): Zenoh shows it one `P/alive`, whichever holds it, and it sees
    // every withdrawal from here on.
    let watcher = {
        let config = loopback_config(0, &[port_a, port_b]).expect("watcher config");
        within("the watcher's session", zenoh::open(config))
            .await
            .expect("the watcher opens")
    };
    let (_alive, seen) = watch_alive(&watcher, b.keys().alive()).await;
    let mut running = vec![(port_b, b)];
    let mut gave_way = Vec::new();
    match within("a starts", Daemon::spawn(config(port_a, &[]))).await {
        Ok(a) => running.push((port_a, a)),
        Err(DaemonError::NameTaken { holder, .. }) => gave_way.push(holder),
        Err(e) => panic!("a refused for another reason: {e}"),
    }
    // Whether one of the two will give way (and withdraw its token) rather than `a` refusing
    // at its start.
    let meet = running.len() == 2;
    let survivor = if running.len() == 2 {
        let (mut a, mut b) = (running.pop().expect("a"), running.pop().expect("b"));
        let (which, ended) = tokio::time::timeout(Duration::from_secs(15), async {
            tokio::select! {
                ended = a.1.ended() => ('a', ended),
                ended = b.1.ended() => ('b', ended),
            }
        })
        .await
        .expect("one of the two gives way");
        let Ended::GaveWay { holder } = ended else {
            panic!("{which}: {ended:?}")
        };
        gave_way.push(holder);
        let (stays, goes) = if which == 'a' { (b, a) } else { (a, b) };
        goes.1
            .shutdown()
            .await
            .expect("the one that gave way shuts down");
        stays
    } else {
        running.pop().expect("b")
    };
    let client = connect(survivor.0).await;
    let answers = within(
        "info of every daemon under the name",
        client
            .get(survivor.1.keys().info())
            .consolidation(ConsolidationMode::None)
            .timeout(TIMEOUT)
            .into_future(),
    )
    .await
    .expect("asked");
    let mut sessions = Vec::new();
    while let Ok(reply) = answers.recv_async().await {
        if let Ok(sample) = reply.result() {
            let info: Info = protocol::decode(&sample.payload().to_bytes()).expect("Info");
            sessions.push(info.session.expect("info.session"));
        }
    }
    assert_eq!(sessions.len(), 1, "{sessions:?}");
    assert_eq!(
        gave_way, sessions,
        "the one that gave way names the survivor"
    );
    // Whatever the watcher saw while the two met (a daemon that gives way withdraws its
    // token; the survivor declares its own again), the name ends alive to it.
    ends_alive(&seen, meet).await;
    let tokens = within(
        "the watcher asks who is alive",
        watcher
            .liveliness()
            .get(survivor.1.keys().alive())
            .timeout(TIMEOUT)
            .into_future(),
    )
    .await
    .expect("asked");
    let mut alive = 0;
    while let Ok(reply) = tokens.recv_async().await {
        alive += usize::from(reply.result().is_ok());
    }
    assert!(alive >= 1, "P/alive is held after the give-way");
    watcher.close().await.expect("the watcher closes");
    client.close().await.expect("the client closes");
    survivor
        .1
        .shutdown()
        .await
        .expect("the survivor shuts down");
}

/// Another session declares the name's token and withdraws it (as a daemon that gives way
/// does): the daemon's own liveliness subscriber sees the delete and the daemon declares
/// its token again (its clients may see the key deleted and put back), and the name ends
/// alive to a client of the daemon.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foreign_withdrawal_of_the_name_s_token_leaves_the_name_alive() {
    let rig = Rig::start(true).await;
    let (_alive, seen) = watch_alive(&rig.client, rig.keys.alive()).await;
    let impostor = connect(rig.port).await;
    // The impostor's link to the daemon is up once the daemon answers it: its token's
    // declaration and withdrawal then reach the daemon, in that order.
    let _: Info = ask(&impostor, rig.keys.info(), None)
        .await
        .expect("info to the impostor");
    let token = within(
        "a foreign token",
        impostor
            .liveliness()
            .declare_token(rig.keys.alive())
            .into_future(),
    )
    .await
    .expect("declared");
    within("its withdrawal", token.undeclare().into_future())
        .await
        .expect("withdrawn");
    ends_alive(&seen, true).await;
    assert!(rig.info().await.session.is_some(), "still answering");
    impostor.close().await.expect("the impostor closes");
    rig.shutdown().await;
}

/// A liveliness subscriber (with history) on `key` from `session`, and the kinds of the
/// samples it has seen, in order.
async fn watch_alive(
    session: &zenoh::Session,
    key: &str,
) -> (zenoh::pubsub::Subscriber<()>, Arc<Mutex<Vec<SampleKind>>>) {
    let seen: Arc<Mutex<Vec<SampleKind>>> = Arc::default();
    let sink = seen.clone();
    let subscriber = within(
        "a liveliness subscriber",
        session
            .liveliness()
            .declare_subscriber(key)
            .history(true)
            .callback(move |sample| sink.lock().unwrap().push(sample.kind()))
            .into_future(),
    )
    .await
    .expect("subscribed");
    (subscriber, seen)
}

/// Waits until the last sample seen is a put, and, when a token under the name was withdrawn
/// while `seen` was collected (`withdrawn`), until a delete has been seen too: the put then
/// came after it (the daemon that holds the name declared its token again). Fails after
/// [`PATIENCE`].
async fn ends_alive(seen: &Mutex<Vec<SampleKind>>, withdrawn: bool) {
    let what = if withdrawn {
        "P/alive deleted, then put again"
    } else {
        "P/alive put"
    };
    let settled = || {
        let seen = seen.lock().unwrap();
        let alive = seen.last() == Some(&SampleKind::Put);
        (alive && (!withdrawn || seen.contains(&SampleKind::Delete))).then_some(())
    };
    let outcome = tokio::time::timeout(PATIENCE, async {
        while settled().is_none() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    assert!(
        outcome.is_ok(),
        "not within {PATIENCE:?}: {what}; the samples of P/alive: {:?}",
        seen.lock().unwrap()
    );
    eprintln!("the samples of P/alive: {:?}", seen.lock().unwrap());
}
