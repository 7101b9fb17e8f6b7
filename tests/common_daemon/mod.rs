//! An in-process daemon on loopback Zenoh, with a client session of its own, for the daemon
//! integration tests.
#![allow(dead_code)] // not every test uses every helper

use std::future::{Future, IntoFuture};
use std::path::Path;
use std::time::{Duration, Instant};

use particled::daemon::bus::{free_loopback_port, loopback_config, msgpack};
use particled::daemon::config::Settings;
use particled::daemon::{Daemon, DaemonConfig, DaemonHandle};
use particled::protocol::{
    self, ControlCmd, Error, Event, EventKind, ForceCmd, Info, KeySpace, Message, ParamCmd,
    Snapshot,
};
use serde::Serialize;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

/// The longest any single await in these tests may take.
pub const TIMEOUT: Duration = Duration::from_secs(5);

/// How long a test waits for a condition that only the machine's speed can delay (a daemon
/// that steps, a message on its way, a token seen): long, since a loaded 2-core machine can be
/// slow, and costing nothing when all is well, since the wait ends as soon as the condition
/// holds.
pub const PATIENCE: Duration = Duration::from_secs(60);

/// Asks `f` again every few milliseconds until it answers something, which it returns; fails
/// the test, naming `what`, after `limit`.
pub async fn until<T, F, Fut>(what: &str, limit: Duration, mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Option<T>>,
{
    let start = Instant::now();
    loop {
        if let Some(out) = f().await {
            return out;
        }
        assert!(start.elapsed() < limit, "not within {limit:?}: {what}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Runs `f` with a deadline, so that a failure fails the test instead of hanging it.
pub async fn within<F: IntoFuture>(what: &str, f: F) -> F::Output {
    match tokio::time::timeout(TIMEOUT, f.into_future()).await {
        Ok(out) => out,
        Err(_) => panic!("timed out after {TIMEOUT:?}: {what}"),
    }
}

/// The shipped particle-on-line scene.
pub fn particle_on_line() -> particled::sim::Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/particle_on_line.toml");
    particled::headless::load_scene(&path).expect("the shipped scene loads")
}

/// Encodes a JSON-like value as a Python client would (a map with field names).
pub fn python(value: serde_json::Value) -> Vec<u8> {
    protocol::encode(&value)
}

/// A daemon on a loopback port and a client session connected to it.
pub struct Rig {
    pub daemon: DaemonHandle,
    pub client: Session,
    pub keys: KeySpace,
    pub port: u16,
}

impl Rig {
    /// The particle-on-line scene with default settings.
    pub async fn start(paused: bool) -> Rig {
        Rig::start_with(Settings::default(), paused).await
    }

    /// Starts the daemon on a free loopback port (trying again if another process takes the
    /// port first), then connects a client to it.
    pub async fn start_with(settings: Settings, paused: bool) -> Rig {
        Rig::start_scene(settings, particle_on_line(), paused).await
    }

    /// As [`Rig::start_with`], with another scene.
    pub async fn start_scene(
        settings: Settings,
        scene: particled::sim::Scene,
        paused: bool,
    ) -> Rig {
        let mut last_error = None;
        for _ in 0..5 {
            let port = free_loopback_port().expect("a free loopback port");
            let config = DaemonConfig {
                settings: settings.clone(),
                scene: scene.clone(),
                name: None,
                zenoh: loopback_config(port, &[]).expect("daemon config"),
                paused,
            };
            match within("start the daemon", Daemon::spawn(config)).await {
                Ok(daemon) => {
                    let keys = daemon.keys().clone();
                    // The daemon declared everything before the client connects, so every
                    // key is usable as soon as the session is open.
                    let client = connect(port).await;
                    return Rig {
                        daemon,
                        client,
                        keys,
                        port,
                    };
                }
                Err(e) => last_error = Some(e),
            }
        }
        panic!("the daemon did not start: {last_error:?}");
    }

    /// Another client session, connected to the daemon.
    pub async fn connect(&self) -> Session {
        connect(self.port).await
    }

    /// Stops the daemon, then closes the client.
    pub async fn shutdown(self) {
        within("daemon shutdown", self.daemon.shutdown())
            .await
            .expect("the daemon stops cleanly");
        within("client close", self.client.close())
            .await
            .expect("the client closes");
    }

    /// Subscribes to `P/stats`, every message kept in arrival order.
    pub async fn stats(
        &self,
    ) -> zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>> {
        within(
            "subscribe to stats",
            self.client
                .declare_subscriber(self.keys.stats())
                .with(zenoh::handlers::FifoChannel::new(4096))
                .into_future(),
        )
        .await
        .expect("stats subscriber")
    }

    /// Subscribes to `P/events`. Call before sending the commands whose events are wanted.
    pub async fn events(&self) -> Events {
        Events::subscribe(&self.client, self.keys.events()).await
    }

    /// Sends `cmd` as the payload of a get on `key` and decodes the reply.
    pub async fn ask<T: Message>(&self, key: &str, cmd: &impl Serialize) -> Result<T, Error> {
        ask(&self.client, key, Some(protocol::encode(cmd))).await
    }

    pub async fn control(&self, cmd: ControlCmd) -> Result<Event, Error> {
        self.ask(self.keys.control(), &cmd).await
    }

    pub async fn force(&self, cmd: &ForceCmd) -> Result<Event, Error> {
        self.ask(self.keys.force(), cmd).await
    }

    pub async fn param(&self, cmd: &ParamCmd) -> Result<Event, Error> {
        self.ask(self.keys.param(), cmd).await
    }

    pub async fn snapshot(&self) -> Snapshot {
        ask(&self.client, self.keys.snapshot(), None)
            .await
            .expect("a snapshot")
    }

    pub async fn info(&self) -> Info {
        ask(&self.client, self.keys.info(), None)
            .await
            .expect("info")
    }

    /// Puts raw bytes on `key` (fire-and-forget).
    pub async fn put_raw(&self, key: &str, payload: Vec<u8>) {
        within(
            "put",
            self.client
                .put(key, payload)
                .encoding(msgpack())
                .into_future(),
        )
        .await
        .expect("put is sent");
    }
}

/// A client peer on loopback that connects to `port`, with multicast scouting off.
pub async fn connect(port: u16) -> Session {
    let config = loopback_config(0, &[port]).expect("client config");
    within("open a client session", zenoh::open(config))
        .await
        .expect("the client session opens")
}

/// One get on `key` with an optional payload: the decoded reply, or the decoded `Error` of a
/// `reply_err`. Exactly one reply is expected.
pub async fn ask<T: Message>(
    session: &Session,
    key: &str,
    payload: Option<Vec<u8>>,
) -> Result<T, Error> {
    let (_, result) = ask_raw(session, key, payload).await;
    result.map(|bytes| protocol::decode(&bytes).expect("the reply decodes"))
}

/// One get: the reply's key (none for an error) and its payload or decoded `Error`.
pub async fn ask_raw(
    session: &Session,
    key: &str,
    payload: Option<Vec<u8>>,
) -> (Option<String>, Result<Vec<u8>, Error>) {
    let mut get = session.get(key).timeout(TIMEOUT);
    if let Some(payload) = payload {
        get = get.payload(payload).encoding(msgpack());
    }
    let replies = within("get", get.into_future()).await.expect("get is sent");
    let reply = within("reply", replies.recv_async())
        .await
        .unwrap_or_else(|_| panic!("no reply on {key}"));
    let out = match reply.result() {
        Ok(sample) => (
            Some(sample.key_expr().to_string()),
            Ok(sample.payload().to_bytes().into_owned()),
        ),
        Err(e) => {
            let bytes = e.payload().to_bytes();
            let err: Error = protocol::decode(&bytes).expect("a reply_err carries an Error");
            (None, Err(err))
        }
    };
    assert!(
        within("end of replies", replies.recv_async())
            .await
            .is_err(),
        "exactly one reply on {key}"
    );
    out
}

/// The events a client sees on `P/events`, in order.
pub struct Events {
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
}

impl Events {
    pub async fn subscribe(session: &Session, key: &str) -> Events {
        let subscriber = within(
            "subscribe to events",
            session
                .declare_subscriber(key)
                .with(FifoChannel::new(4096))
                .into_future(),
        )
        .await
        .expect("events subscriber");
        Events { subscriber }
    }

    /// The next event.
    pub async fn next(&self) -> Event {
        let sample = within("an event", self.subscriber.recv_async())
            .await
            .expect("the events subscriber is open");
        protocol::decode(&sample.payload().to_bytes()).expect("an event decodes")
    }

    /// The next event of `kind`, skipping the others.
    pub async fn next_of(&self, kind: EventKind) -> Event {
        within("an event of a kind", async {
            loop {
                let event = self.next().await;
                if event.kind == kind {
                    return event;
                }
            }
        })
        .await
    }

    /// Whatever has arrived and not been read.
    pub fn pending(&self) -> Vec<Event> {
        self.subscriber
            .drain()
            .map(|s| protocol::decode(&s.payload().to_bytes()).expect("an event decodes"))
            .collect()
    }
}

/// The `code` an event's `detail` carries, if any.
pub fn detail_code(event: &Event) -> Option<&str> {
    event.detail.as_ref()?.get("code")?.as_str()
}
