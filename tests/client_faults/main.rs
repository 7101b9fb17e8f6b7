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
//! The client process is `scripts/drag.py`, run by the project's Python (tests/common's
//! `python()`: $PARTICLED_PYTHON, or the .venv that scripts/test makes); without it the tests
//! that run it fail, they do not skip.
//!
//! Modules: `client_process` (a killed or frozen drag.py), `router` (a router that goes away),
//! `secure` (the access-control configuration); the shared helpers are here.
#![cfg(unix)]

mod client_process;
#[path = "../common/mod.rs"]
mod common;
#[path = "../common_daemon/mod.rs"]
mod common_daemon;
mod router;
mod secure;

use std::future::IntoFuture;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common_daemon::within;
use particled::daemon::bus::{loopback_endpoint, open, zenoh_config, BusOptions};
use particled::protocol::{self, Event, ForceCmd, KeySpace, ParamCmd, Snapshot, State, WireValue};
use zenoh::Session;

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
