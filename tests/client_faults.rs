//! Faults, end to end: a client process killed or frozen while it holds a force, a router
//! that goes away and comes back, and the secure configuration against the real daemon.
//!
//! What Zenoh 1.10 does underneath, and what the bounds below rest on:
//! - A client's liveliness token goes when its transport closes. When a process is killed
//!   the kernel closes its sockets, so the daemon reads end-of-stream at once: the release
//!   takes milliseconds and the lease plays no part (bound: 3 s).
//! - A frozen process (SIGSTOP; or a machine that drops off the network) keeps its socket
//!   open. The daemon closes the link when nothing has arrived for the *client's* lease
//!   (`transport/link/tx/lease` in the client's config, announced when it connects; 10 s by
//!   default), counted from the last message, and keep-alives come every lease / 4: so the
//!   release comes 7.5 to 10 s after the freeze (10 s in the test below, which freezes the
//!   client just after its last command). The daemon's own lease only decides how fast its
//!   clients notice that the daemon is gone.
//! - Configured `connect` endpoints are retried after a link is lost, in every mode, at
//!   `connect/retry` periods (1 s, doubling, at most 4 s by default). At start-up a peer
//!   (`connect/timeout_ms` -1, `exit_on_failure` false) retries in the background and opens
//!   at once; a client (timeout 0, `exit_on_failure` true) fails to open without its router.
//!
//! The client process is `scripts/drag.py` (python3 with scripts/requirements.txt; without
//! them the tests that run it fail, they do not skip).
#![cfg(unix)]

mod common_daemon;

use std::future::IntoFuture;
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common_daemon::{ask, particle_on_line, within, Events, Rig, TIMEOUT};
use particled::daemon::bus::{
    free_loopback_port, loopback_endpoint, msgpack, open, zenoh_config, BusOptions, Mode,
};
use particled::daemon::config::Settings;
use particled::daemon::protocol::{
    self, ControlCmd, Event, EventKind, ForceCmd, KeySpace, ParamCmd, Snapshot, State, WireValue,
};
use particled::daemon::{Daemon, DaemonConfig, DaemonHandle};
use serde_json::json;
use zenoh::Session;

/// The scene's step.
const DT: f64 = 0.001;
/// Kill to release: the socket closes with the process.
const KILL_BOUND: Duration = Duration::from_secs(3);
/// Freeze to release: the client's default lease (10 s) after its last keep-alive (every
/// 2.5 s), with slack either side for a loaded machine.
const FROZEN_RANGE: (Duration, Duration) = (Duration::from_millis(6500), Duration::from_secs(13));
/// Router back to states and acknowledged commands through it.
const RECONNECT_BOUND: Duration = Duration::from_secs(15);
/// How long the router stays away.
const OUTAGE: Duration = Duration::from_millis(1500);
/// The slowest stepping rate accepted as "still running at rtf = 1" on a loaded machine.
const MIN_TICKS_PER_SECOND: f64 = 0.25 / DT;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn shipped(name: &str) -> PathBuf {
    root().join("config/zenoh").join(name)
}

/// A shipped Zenoh configuration with its endpoints replaced.
fn shipped_config(name: &str, listen: &[u16], connect: &[u16]) -> zenoh::Config {
    zenoh_config(&BusOptions {
        config_file: Some(shipped(name)),
        listen: listen.iter().map(|&p| loopback_endpoint(p)).collect(),
        connect: connect.iter().map(|&p| loopback_endpoint(p)).collect(),
        ..BusOptions::default()
    })
    .unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// A client-mode session (it listens on nothing) of whatever listens on `port`.
async fn client_of(port: u16) -> Session {
    within(
        "open a client",
        open(shipped_config("client.json5", &[], &[port])),
    )
    .await
    .expect("the client session opens")
}

/// Waits up to `limit` for `f`, failing the test with `what` if it does not finish.
async fn within_for<F: IntoFuture>(limit: Duration, what: &str, f: F) -> F::Output {
    match tokio::time::timeout(limit, f.into_future()).await {
        Ok(out) => out,
        Err(_) => panic!("timed out after {limit:?}: {what}"),
    }
}

fn drag_of<'a>(snap: &'a Snapshot, id: &str) -> Option<&'a ForceCmd> {
    snap.forces
        .iter()
        .find(|f| matches!(f, ForceCmd::Drag { id: i, .. } if i == id))
}

fn set_param(name: &str, value: f64) -> ParamCmd {
    ParamCmd::Set {
        values: [(name.to_string(), WireValue::Float(value))].into(),
    }
}

/// The `detail` entry `name` of an event.
fn detail<'a>(event: &'a Event, name: &str) -> Option<&'a serde_json::Value> {
    event.detail.as_ref()?.get(name)
}

// --- a client in another process --------------------------------------------------------

/// `scripts/drag.py --client NAME` holding a mouse spring; killed when dropped.
struct DragScript {
    child: Child,
    log: PathBuf,
}

impl DragScript {
    fn spawn(port: u16, sim: &str, client: &str, id: &str) -> DragScript {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let log = std::env::temp_dir().join(format!(
            "particled-client-faults-{}-{client}-{nanos}.log",
            std::process::id()
        ));
        let out = std::fs::File::create(&log).expect("create the script's log");
        let err = out.try_clone().expect("share the log");
        let endpoint = loopback_endpoint(port);
        let child = Command::new("python3")
            .arg("scripts/drag.py")
            .args(["--connect", &endpoint, "--mode", "client", "--sim", sim])
            .args(["--client", client, "--id", id])
            .args(["--target", "0,0.5,0", "--stiffness", "50"])
            .current_dir(root())
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| {
                panic!(
                    "cannot run python3 scripts/drag.py: {e}. These tests need python3 with \
                     scripts/requirements.txt (pip install -r scripts/requirements.txt)"
                )
            });
        DragScript { child, log }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Panics with the script's output if it has exited.
    fn assert_running(&mut self) {
        if let Some(status) = self.child.try_wait().expect("poll the script") {
            panic!("drag.py exited early ({status}):\n{}", self.log());
        }
    }

    /// Waits until the daemon holds the script's spring.
    async fn wait_for_force(&mut self, rig: &Rig, id: &str, client: &str) -> ForceCmd {
        let start = Instant::now();
        loop {
            self.assert_running();
            let snap = rig.snapshot().await;
            if let Some(force) = drag_of(&snap, id) {
                assert_eq!(force.client(), Some(client), "{force:?}");
                return force.clone();
            }
            assert!(
                start.elapsed() < Duration::from_secs(15),
                "drag.py's force never arrived:\n{}",
                self.log()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Sends a signal with kill(1) (the crate has no libc binding of its own).
    fn signal(&self, name: &str) {
        let status = Command::new("kill")
            .args([format!("-{name}"), self.pid().to_string()])
            .status()
            .expect("run kill");
        assert!(status.success(), "kill -{name} {}", self.pid());
    }
}

impl Drop for DragScript {
    fn drop(&mut self) {
        // SIGKILL ends a stopped process too.
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.log);
    }
}

/// Polls the snapshot until force `id` is gone; the instant it was first seen gone.
async fn force_gone(rig: &Rig, id: &str, limit: Duration) -> Instant {
    let start = Instant::now();
    loop {
        let snap = rig.snapshot().await;
        if drag_of(&snap, id).is_none() {
            return Instant::now();
        }
        assert!(
            start.elapsed() < limit,
            "force {id} still held after {limit:?}"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// The `released` event for `client`, and when it arrived (to within the polling period;
/// polled, because `Events` waits at most `TIMEOUT` for one event).
async fn released(events: &Events, client: &str, limit: Duration) -> (Instant, Event) {
    within_for(limit, "a released event", async {
        loop {
            let found = events.pending().into_iter().find(|e| {
                e.kind == EventKind::Released && detail(e, "client") == Some(&json!(client))
            });
            if let Some(event) = found {
                return (Instant::now(), event);
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_client_s_force_is_released_at_once() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    let mut script = DragScript::spawn(rig.port, rig.daemon.name(), "victim", "grab");
    let force = script.wait_for_force(&rig, "grab", "victim").await;
    assert_eq!(
        force,
        ForceCmd::Drag {
            id: "grab".into(),
            particle: 0,
            target: [0.0, 0.5, 0.0],
            stiffness: 50.0,
            damping_ratio: 1.0,
            client: Some("victim".into()),
        }
    );

    let killed = Instant::now();
    script.child.kill().expect("SIGKILL");
    let status = script.child.wait().expect("reap the script");
    assert_eq!(status.signal(), Some(9), "killed, not exited: {status}");
    let (gone, (event_at, event)) = tokio::join!(
        force_gone(&rig, "grab", KILL_BOUND + TIMEOUT),
        released(&events, "victim", KILL_BOUND + TIMEOUT)
    );
    let (gone, event_at) = (gone - killed, event_at - killed);
    eprintln!(
        "SIGKILL to release: force gone from the snapshot after {gone:?}, \
         released event after {event_at:?}"
    );
    assert!(gone <= KILL_BOUND, "force held {gone:?} after the kill");
    assert!(
        event_at <= KILL_BOUND,
        "released event {event_at:?} after the kill"
    );
    assert_eq!(detail(&event, "ids"), Some(&json!(["grab"])));
    assert!(event.reason.unwrap_or_default().contains("victim"));
    assert!(rig.snapshot().await.forces.is_empty());

    rig.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frozen_client_s_force_is_released_when_its_lease_expires() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    let mut script = DragScript::spawn(rig.port, rig.daemon.name(), "sleeper", "hold");
    script.wait_for_force(&rig, "hold", "sleeper").await;

    let frozen = Instant::now();
    script.signal("STOP");
    let limit = FROZEN_RANGE.1 + TIMEOUT;
    let (gone, (event_at, event)) = tokio::join!(
        force_gone(&rig, "hold", limit),
        released(&events, "sleeper", limit)
    );
    let (gone, event_at) = (gone - frozen, event_at - frozen);
    eprintln!(
        "SIGSTOP to release (the client's 10 s lease): force gone after {gone:?}, \
         released event after {event_at:?}"
    );
    assert!(
        (FROZEN_RANGE.0..=FROZEN_RANGE.1).contains(&gone),
        "a frozen client's force went after {gone:?}, expected the lease ({FROZEN_RANGE:?})"
    );
    assert!(
        event_at <= FROZEN_RANGE.1,
        "released event after {event_at:?}"
    );
    assert_eq!(detail(&event, "ids"), Some(&json!(["hold"])));

    rig.shutdown().await;
}

// --- a router that goes away ------------------------------------------------------------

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

/// Every state a session receives, with its arrival time.
struct Ticks {
    seen: Arc<Mutex<Vec<(Instant, u64)>>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl Ticks {
    async fn subscribe(session: &Session, keys: &KeySpace) -> Ticks {
        let seen: Arc<Mutex<Vec<(Instant, u64)>>> = Arc::default();
        let sink = seen.clone();
        let subscriber = within(
            "subscribe to state",
            session
                .declare_subscriber(keys.state())
                .callback(move |sample| {
                    let state: State =
                        protocol::decode(&sample.payload().to_bytes()).expect("a State decodes");
                    sink.lock().unwrap().push((Instant::now(), state.tick));
                }),
        )
        .await
        .expect("state subscriber");
        Ticks {
            seen,
            _subscriber: subscriber,
        }
    }

    /// The states that arrived at or after `since`.
    fn since(&self, since: Instant) -> Vec<(Instant, u64)> {
        let seen = self.seen.lock().unwrap();
        seen.iter()
            .copied()
            .filter(|(at, _)| *at >= since)
            .collect()
    }

    /// The last state to arrive before `instant`.
    fn last_before(&self, instant: Instant) -> Option<(Instant, u64)> {
        let seen = self.seen.lock().unwrap();
        seen.iter().copied().rfind(|(at, _)| *at < instant)
    }

    /// The first state to arrive at or after `since`, waiting up to `limit` for it.
    async fn first_since(&self, since: Instant, limit: Duration, what: &str) -> (Instant, u64) {
        within_for(limit, what, async {
            loop {
                if let Some(first) = self.since(since).first() {
                    return *first;
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        })
        .await
    }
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

/// Asserts that the ticks went on at rtf = 1 (within a loaded machine's slack) between two
/// states: the stepping did not wait for the bus.
fn assert_kept_stepping(before: (Instant, u64), after: (Instant, u64), what: &str) {
    let seconds = (after.0 - before.0).as_secs_f64();
    let rate = (after.1 - before.1) as f64 / seconds;
    eprintln!(
        "{what}: tick {} -> {} in {seconds:.2} s ({rate:.0} ticks/s)",
        before.1, after.1
    );
    assert!(
        rate >= MIN_TICKS_PER_SECOND,
        "{what}: {rate:.0} ticks/s, the daemon stalled"
    );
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

/// Takes the router away for `OUTAGE` and brings it back on the same port.
async fn outage(router: Session, port: u16) -> (Session, Outage) {
    within("close the router", router.close())
        .await
        .expect("the router closes");
    let lost = Instant::now();
    tokio::time::sleep(OUTAGE).await;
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

    let (router, outage) = outage(router, router_port).await;

    // While the router was away: the forces of clients behind it were released...
    let event = events.next_of(EventKind::Released).await;
    assert_eq!(detail(&event, "client"), Some(&json!("remote")));
    assert_eq!(detail(&event, "ids"), Some(&json!(["grab"])));
    // ...and the daemon went on stepping and publishing on its direct link.
    let seen = direct.since(outage.lost);
    let during: Vec<_> = seen.iter().filter(|(at, _)| *at < outage.back).collect();
    assert!(
        during.len() >= 20,
        "only {} states on the direct link during a {OUTAGE:?} outage",
        during.len()
    );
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

    let (router, outage) = outage(router, router_port).await;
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

// --- access control ---------------------------------------------------------------------

/// secure.json5 on a loopback port, with the example dictionary.
fn secure_daemon_config(port: u16) -> zenoh::Config {
    let mut config = shipped_config("secure.json5", &[port], &[]);
    let dictionary = shipped("credentials.example.txt");
    config
        .insert_json5(
            "transport/auth/usrpwd/dictionary_file",
            &json!(dictionary.to_string_lossy()).to_string(),
        )
        .expect("dictionary path");
    config
}

/// secure-client.json5 pointed at `port`, logging in as `user`.
fn secure_client(port: u16, user: &str, password: &str) -> zenoh::Config {
    let mut config = shipped_config("secure-client.json5", &[], &[port]);
    for (key, value) in [
        ("transport/auth/usrpwd/user", user),
        ("transport/auth/usrpwd/password", password),
    ] {
        config
            .insert_json5(key, &json!(value).to_string())
            .expect("credentials");
    }
    config
}

/// A get that must reach nobody: no reply, not even an error, before its timeout.
async fn unanswered(session: &Session, key: &str, payload: Vec<u8>) {
    let replies = within(
        "get",
        session
            .get(key)
            .payload(payload)
            .encoding(msgpack())
            .timeout(Duration::from_millis(300))
            .into_future(),
    )
    .await
    .expect("get is sent");
    if let Ok(reply) = within("end of replies", replies.recv_async()).await {
        panic!("a viewer's get on {key} was answered: {:?}", reply.result());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_secure_config_lets_viewers_read_and_only_operators_command() {
    let (daemon, port) = {
        let mut last = None;
        let mut started = None;
        for _ in 0..5 {
            let port = free_loopback_port().expect("a free loopback port");
            let config = DaemonConfig {
                settings: Settings::default(),
                scene: particle_on_line(),
                name: None,
                zenoh: secure_daemon_config(port),
                paused: true,
            };
            match within("start the secure daemon", Daemon::spawn(config)).await {
                Ok(daemon) => {
                    started = Some((daemon, port));
                    break;
                }
                Err(e) => last = Some(e),
            }
        }
        started.unwrap_or_else(|| panic!("the secure daemon did not start: {last:?}"))
    };
    let keys = daemon.keys().clone();

    // No session without a user and password from the dictionary.
    let anonymous = shipped_config("client.json5", &[], &[port]);
    assert!(within("anonymous", open(anonymous)).await.is_err());
    let guess = secure_client(port, "operator", "guess");
    assert!(within("wrong password", open(guess)).await.is_err());
    let nobody = secure_client(port, "nobody", "change-this-viewer-password");
    assert!(within("unknown user", open(nobody)).await.is_err());

    let viewer = within(
        "viewer",
        open(secure_client(port, "viewer", "change-this-viewer-password")),
    )
    .await
    .expect("the viewer logs in");
    let operator = within(
        "operator",
        open(secure_client(
            port,
            "operator",
            "change-this-operator-password",
        )),
    )
    .await
    .expect("the operator logs in");

    // The viewer reads: info, snapshot, events, state.
    let events = Events::subscribe(&viewer, keys.events()).await;
    let states = Ticks::subscribe(&viewer, &keys).await;
    let subscribed = Instant::now();
    let info: protocol::Info = ask(&viewer, "particled/*/info", None).await.expect("info");
    assert_eq!(info.name, daemon.name());
    let before: Snapshot = ask(&viewer, keys.snapshot(), None).await.expect("snapshot");

    // Every command of the viewer's, as a put and as a get, changes nothing.
    let attempts: Vec<(&str, Vec<u8>)> = vec![
        (
            keys.force(),
            protocol::encode(&ForceCmd::Set {
                id: "intruder".into(),
                particles: vec![0],
                force: [0.0, 9.0, 0.0],
                client: None,
            }),
        ),
        (keys.param(), protocol::encode(&set_param("penalty.k", 1.0))),
        (
            keys.param(),
            protocol::encode(&ParamCmd::Get { names: None }),
        ),
        (keys.control(), protocol::encode(&ControlCmd::Step { n: 5 })),
        (keys.control(), protocol::encode(&ControlCmd::Resume {})),
        (keys.control(), protocol::encode(&ControlCmd::Reset {})),
    ];
    for (key, payload) in &attempts {
        within(
            "viewer put",
            viewer
                .put(*key, payload.clone())
                .encoding(msgpack())
                .into_future(),
        )
        .await
        .expect("the put is sent");
        unanswered(&viewer, key, payload.clone()).await;
    }
    // A query after them on the same link: they reached the daemon (and were dropped) first.
    let after: Snapshot = ask(&viewer, keys.snapshot(), None).await.expect("snapshot");
    assert_eq!(after.tick, before.tick, "paused, and no step got through");
    assert_eq!(after.x, before.x);
    assert_eq!(after.params, before.params);
    assert_eq!(after.forces, before.forces);
    assert!(after.forces.is_empty());

    // The operator's commands are acknowledged and applied; as a get and as a put.
    let pull = ForceCmd::Set {
        id: "pull".into(),
        particles: vec![0],
        force: [0.0, 2.0, 0.0],
        client: None,
    };
    let ack: Event = ask(&operator, keys.force(), Some(protocol::encode(&pull)))
        .await
        .expect("the operator's force is set");
    assert_eq!(ack.kind, EventKind::Applied);
    let ack: Event = ask(
        &operator,
        keys.param(),
        Some(protocol::encode(&set_param("penalty.k", 2000.0))),
    )
    .await
    .expect("the operator's parameter is set");
    assert_eq!(ack.kind, EventKind::Applied);
    within(
        "operator put",
        operator
            .put(keys.control(), protocol::encode(&ControlCmd::Step { n: 3 }))
            .encoding(msgpack())
            .into_future(),
    )
    .await
    .expect("the put is sent");

    // Events come in order: the first ones the viewer sees are the operator's.
    let first = events.next().await;
    assert_eq!(first.kind, EventKind::Applied, "{first:?}");
    assert_eq!(first.key.as_deref(), Some(keys.force()), "{first:?}");
    let second = events.next().await;
    assert_eq!(second.key.as_deref(), Some(keys.param()), "{second:?}");
    let third = events.next().await;
    assert_eq!(third.kind, EventKind::Applied, "{third:?}");
    assert_eq!(third.key.as_deref(), Some(keys.control()), "{third:?}");
    let finished = events.next_of(EventKind::Paused).await;
    assert_eq!(finished.tick, before.tick + 3);
    // The steps published states, and the viewer reads them.
    within("a state after the steps", async {
        while !states
            .since(subscribed)
            .iter()
            .any(|(_, t)| *t > before.tick)
        {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await;

    let snap: Snapshot = ask(&viewer, keys.snapshot(), None).await.expect("snapshot");
    assert_eq!(snap.tick, before.tick + 3);
    assert_eq!(snap.params["penalty.k"], WireValue::Float(2000.0));
    assert_eq!(snap.forces, vec![pull]);

    within("close the viewer", viewer.close())
        .await
        .expect("close");
    within("close the operator", operator.close())
        .await
        .expect("close");
    within("daemon shutdown", daemon.shutdown())
        .await
        .expect("the daemon stops cleanly");
}
