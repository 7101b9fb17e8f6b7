//! A router that goes away and comes back: a peer daemon keeps stepping and publishing on its
//! direct links, a client daemon reconnects, and both are reached through the router again.

use std::future::IntoFuture;
use std::time::{Duration, Instant};

use crate::common_daemon::{ask, particle_on_line, within, Events, PATIENCE, TIMEOUT};
use crate::{client_of, detail, drag_of, set_param, shipped_config, within_for, Ticks};
use particled::daemon::bus::{
    free_loopback_port, loopback_endpoint, msgpack, open, zenoh_config, BusOptions, Mode,
};
use particled::daemon::config::Settings;
use particled::daemon::{Daemon, DaemonConfig, DaemonHandle};
use particled::protocol::{self, Event, EventKind, ForceCmd, KeySpace, Snapshot, WireValue};
use serde_json::json;
use zenoh::Session;

/// The scene's step.
const DT: f64 = 0.001;
/// Router back to states and acknowledged commands through it.
const RECONNECT_BOUND: Duration = Duration::from_secs(15);
/// How long the router stays away at least.
const OUTAGE: Duration = Duration::from_millis(1500);
/// The states a direct link must see while the router is away: the stepping went on.
const STATES_DURING: usize = 20;

/// A Zenoh router on a loopback port, retried while the port is still held by a closing one.
async fn open_router(port: u16) -> Session {
    let config = || {
        zenoh_config(&BusOptions {
            mode: Some(Mode::Router),
            listen: vec![loopback_endpoint(port)],
            multicast_scouting: Some(false),
            ..BusOptions::default()
        })
        .expect("router config")
    };
    let mut last = None;
    for _ in 0..20 {
        match within("open the router", open(config())).await {
            Ok(router) => return router,
            Err(e) => last = Some(e),
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("the router did not open on port {port}: {last:?}");
}

/// A command as a get, sent again until it is answered: right after a (re)connection the
/// daemon's queryables are not known yet on this side, and such a get finds nobody. Only for
/// commands that may be applied twice.
async fn ask_until_answered(
    session: &Session,
    key: &str,
    cmd: &impl serde::Serialize,
    limit: Duration,
) -> Event {
    let payload = protocol::encode(cmd);
    within_for(limit, "an answer", async {
        loop {
            let replies = within(
                "get",
                session
                    .get(key)
                    .payload(payload.clone())
                    .encoding(msgpack())
                    .timeout(Duration::from_millis(500))
                    .into_future(),
            )
            .await
            .expect("get is sent");
            if let Ok(reply) = replies.recv_async().await {
                return match reply.result() {
                    Ok(sample) => {
                        protocol::decode(&sample.payload().to_bytes()).expect("an Event decodes")
                    }
                    Err(e) => {
                        let bytes = e.payload().to_bytes();
                        match protocol::decode::<protocol::Error>(&bytes) {
                            Ok(err) => panic!("{key}: refused: {err}"),
                            Err(_) => panic!("{key}: {}", String::from_utf8_lossy(&bytes)),
                        }
                    }
                };
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
}

/// Starts the daemon on the particle-on-line scene, running, with `zenoh(port)` for a free
/// loopback port (tried again if another process takes it first).
async fn spawn_daemon(zenoh: impl Fn(u16) -> zenoh::Config) -> (DaemonHandle, u16) {
    let mut last = None;
    for _ in 0..5 {
        let port = free_loopback_port().expect("a free loopback port");
        let config = DaemonConfig {
            settings: Settings::default(),
            scene: particle_on_line(),
            name: None,
            zenoh: zenoh(port),
            paused: false,
        };
        match within("start the daemon", Daemon::spawn(config)).await {
            Ok(daemon) => return (daemon, port),
            Err(e) => last = Some(e),
        }
    }
    panic!("the daemon did not start: {last:?}");
}

/// Asserts that the ticks went on between two states (the rate, which depends on the
/// machine, only printed: the stepping going on without the router is seen directly, on the
/// peer daemon's own link, in [`outage`]).
fn assert_kept_stepping(before: (Instant, u64), after: (Instant, u64), what: &str) {
    let seconds = (after.0 - before.0).as_secs_f64();
    let rate = (after.1 - before.1) as f64 / seconds;
    eprintln!(
        "{what}: tick {} -> {} in {seconds:.2} s ({rate:.0} ticks/s, 1/dt = {:.0})",
        before.1,
        after.1,
        1.0 / DT
    );
    assert!(after.1 > before.1, "{what}: the ticks did not go on");
}

/// When the router went, and when it was back.
struct Outage {
    lost: Instant,
    back: Instant,
}

/// The first states through the router, and an acknowledged command.
async fn first_contact(client: &Session, via_router: &Ticks, keys: &KeySpace, since: Instant) {
    let (at, tick) = via_router
        .first_since(since, RECONNECT_BOUND, "a first state through the router")
        .await;
    eprintln!(
        "first state through the router after {:?} (tick {tick})",
        at - since
    );
    let ack = ask_until_answered(
        client,
        keys.param(),
        &set_param("penalty.kd", 25.0),
        RECONNECT_BOUND,
    )
    .await;
    assert_eq!(ack.kind, EventKind::Applied);
}

/// Takes the router away for `OUTAGE`, and, given a link to the daemon that does not go
/// through the router, until that link has seen [`STATES_DURING`] states since (the stepping
/// goes on without the router); then brings it back on the same port.
async fn outage(router: Session, port: u16, direct: Option<&Ticks>) -> (Session, Outage) {
    within("close the router", router.close())
        .await
        .expect("the router closes");
    let lost = Instant::now();
    tokio::time::sleep(OUTAGE).await;
    if let Some(direct) = direct {
        within_for(
            PATIENCE,
            "states on the direct link while the router is away",
            async {
                while direct.since(lost).len() < STATES_DURING {
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
            },
        )
        .await;
    }
    let router = open_router(port).await;
    let back = Instant::now();
    (router, Outage { lost, back })
}

/// After the router is back: states and an acknowledged command through it, within the
/// bound; the stepping went on meanwhile.
async fn recovery(client: &Session, via_router: &Ticks, keys: &KeySpace, outage: &Outage) {
    let before = via_router
        .last_before(outage.lost)
        .expect("states through the router before it went");
    let during: Vec<_> = via_router
        .since(outage.lost + Duration::from_millis(250))
        .into_iter()
        .filter(|(at, _)| *at < outage.back)
        .collect();
    assert!(
        during.is_empty(),
        "states came through a router that was gone: {during:?}"
    );
    let after = via_router
        .first_since(
            outage.back,
            RECONNECT_BOUND,
            "a state through the new router",
        )
        .await;
    let state_time = after.0 - outage.back;
    let ack = ask_until_answered(
        client,
        keys.param(),
        &set_param("penalty.k", 1234.0),
        RECONNECT_BOUND,
    )
    .await;
    let ack_time = outage.back.elapsed();
    assert_eq!(ack.kind, EventKind::Applied);
    eprintln!(
        "router back to: a state through it {state_time:?}, an acknowledged command \
         {ack_time:?}"
    );
    assert!(state_time <= RECONNECT_BOUND && ack_time <= RECONNECT_BOUND);
    assert_kept_stepping(before, after, "across the outage, seen through the router");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_daemon_keeps_stepping_without_its_router_and_reconnects() {
    let router_port = free_loopback_port().expect("a free loopback port");
    // The daemon starts before the router exists: as a peer it opens at once and keeps
    // trying its connect endpoint in the background. It also listens, for the observer.
    let (daemon, daemon_port) =
        spawn_daemon(|port| shipped_config("peer.json5", &[port], &[router_port])).await;
    let keys = daemon.keys().clone();
    let router = open_router(router_port).await;
    let opened = Instant::now();
    let client = client_of(router_port).await;
    let via_router = Ticks::subscribe(&client, &keys).await;
    first_contact(&client, &via_router, &keys, opened).await;

    // A force held through the router, tagged with the client's token.
    let _token = within(
        "client token",
        client
            .liveliness()
            .declare_token(keys.client("remote").expect("valid")),
    )
    .await
    .expect("token");
    let grab = ForceCmd::Drag {
        id: "grab".into(),
        particle: 0,
        target: [0.0, 0.2, 0.0],
        stiffness: 50.0,
        damping_ratio: 1.0,
        client: Some("remote".into()),
        ttl_ms: None,
    };
    ask_until_answered(&client, keys.force(), &grab, TIMEOUT).await;

    // An observer connected to the daemon itself, not through the router.
    let observer = client_of(daemon_port).await;
    let events = Events::subscribe(&observer, keys.events()).await;
    let direct = Ticks::subscribe(&observer, &keys).await;
    direct
        .first_since(Instant::now(), TIMEOUT, "a state on the direct link")
        .await;
    let snap: Snapshot = ask(&observer, keys.snapshot(), None)
        .await
        .expect("snapshot");
    assert_eq!(drag_of(&snap, "grab"), Some(&grab));

    let (router, outage) = outage(router, router_port, Some(&direct)).await;

    // While the router was away: the forces of clients behind it were released...
    let event = events.next_of(EventKind::Released).await;
    assert_eq!(detail(&event, "client"), Some(&json!("remote")));
    assert_eq!(detail(&event, "ids"), Some(&json!(["grab"])));
    // ...and the daemon went on stepping and publishing on its direct link.
    let seen = direct.since(outage.lost);
    let during: Vec<_> = seen.iter().filter(|(at, _)| *at < outage.back).collect();
    assert!(during.windows(2).all(|w| w[1].1 > w[0].1), "{during:?}");
    assert_kept_stepping(
        *during[0],
        **during.last().expect("states"),
        "during the outage, seen directly",
    );

    recovery(&client, &via_router, &keys, &outage).await;
    let snap: Snapshot = ask(&observer, keys.snapshot(), None)
        .await
        .expect("snapshot");
    assert_eq!(snap.params["penalty.k"], WireValue::Float(1234.0));
    assert!(snap.forces.is_empty(), "{:?}", snap.forces);

    within("close the client", client.close())
        .await
        .expect("close");
    within("close the observer", observer.close())
        .await
        .expect("close");
    within("daemon shutdown", daemon.shutdown())
        .await
        .expect("the daemon stops cleanly");
    within("close the router", router.close())
        .await
        .expect("close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_daemon_reconnects_to_its_router() {
    // As README's "Many daemons over a router" runs it: config/zenoh/client.json5. A client
    // cannot open without its router, so the router comes first.
    let router_port = free_loopback_port().expect("a free loopback port");
    let router = open_router(router_port).await;
    let (daemon, _) = spawn_daemon(|_| shipped_config("client.json5", &[], &[router_port])).await;
    let keys = daemon.keys().clone();
    let opened = Instant::now();
    let client = client_of(router_port).await;
    let via_router = Ticks::subscribe(&client, &keys).await;
    first_contact(&client, &via_router, &keys, opened).await;

    let (router, outage) = outage(router, router_port, None).await;
    recovery(&client, &via_router, &keys, &outage).await;

    within("close the client", client.close())
        .await
        .expect("close");
    within("daemon shutdown", daemon.shutdown())
        .await
        .expect("the daemon stops cleanly");
    within("close the router", router.close())
        .await
        .expect("close");
}
