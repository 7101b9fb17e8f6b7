//! Bad input and floods against a running daemon: a corpus of bad payloads as puts and gets, a
//! burst of mouse-spring updates, and subscribers that stop reading. This file holds the
//! helpers the modules share: a put that waits for room, and an events subscriber.

#[path = "../common_daemon/mod.rs"]
mod common_daemon;

mod corpus;
mod floods;
mod payloads;
mod subscribers;

use std::future::IntoFuture;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common_daemon::{within, PATIENCE};
use particled::daemon::bus::msgpack;
use particled::protocol::{self, Event};
use serde_json::Value;
use zenoh::qos::CongestionControl;
use zenoh::Session;

/// Puts `payload` on `key`, waiting for room rather than letting Zenoh drop it.
async fn put(session: &Session, key: &str, payload: Vec<u8>) {
    within(
        "put",
        session
            .put(key, payload)
            .encoding(msgpack())
            .congestion_control(CongestionControl::Block)
            .into_future(),
    )
    .await
    .expect("put is sent");
}

/// The events a callback collects, never blocking the client session.
#[derive(Clone, Default)]
struct Collected(Arc<Mutex<Vec<Event>>>);

impl Collected {
    async fn subscribe(session: &Session, key: &str) -> (Self, zenoh::pubsub::Subscriber<()>) {
        let collected = Collected::default();
        let sink = collected.0.clone();
        let subscriber = within(
            "subscribe to events",
            session.declare_subscriber(key).callback(move |sample| {
                let event: Event =
                    protocol::decode(&sample.payload().to_bytes()).expect("an event decodes");
                sink.lock().unwrap().push(event);
            }),
        )
        .await
        .expect("events subscriber");
        (collected, subscriber)
    }

    fn take(&self) -> Vec<Event> {
        std::mem::take(&mut *self.0.lock().unwrap())
    }

    /// Every event up to (not including) the first whose `cmd` is `marker`, which is consumed;
    /// later events stay.
    async fn until(&self, marker: &Value) -> Vec<Event> {
        let start = Instant::now();
        loop {
            {
                let mut all = self.0.lock().unwrap();
                if let Some(i) = all.iter().position(|e| e.cmd.as_ref() == Some(marker)) {
                    let before: Vec<Event> = all.drain(..=i).collect();
                    return before[..i].to_vec();
                }
            }
            assert!(start.elapsed() < PATIENCE, "no event for {marker}");
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }
}
