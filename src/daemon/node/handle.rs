//! A running daemon's handle: what `main` and the tests hold to wait for it to end by itself
//! or to shut it down, undeclaring every key it declared.

use std::sync::mpsc::SyncSender;
use std::sync::Arc;
use std::time::Duration;

use tokio::task::JoinHandle;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::Queryable;
use zenoh::Session;

use super::name::Ended;
use crate::daemon::error::{zenoh_error, DaemonError};
use crate::daemon::stepper::{Command, Request};
use crate::protocol::KeySpace;

/// The longest shutdown waits for the events publisher to send what is queued.
const EVENTS_DRAIN: Duration = Duration::from_millis(500);

/// A running daemon. Dropping it without [`DaemonHandle::shutdown`] leaves the stepping thread
/// to stop when the process ends.
pub struct DaemonHandle {
    pub(super) name: String,
    pub(super) keys: KeySpace,
    pub(super) session: Session,
    pub(super) requests: SyncSender<Request>,
    pub(super) thread: Option<std::thread::JoinHandle<()>>,
    pub(super) tasks: Vec<JoinHandle<()>>,
    pub(super) subscribers: Vec<Subscriber<()>>,
    pub(super) queryables: Vec<Queryable<()>>,
    /// `P/alive`, until shutdown or until the stepping thread dies.
    pub(super) alive: Arc<tokio::sync::Mutex<Option<LivelinessToken>>>,
    /// Set when the daemon stops by itself.
    pub(super) ended: tokio::sync::watch::Receiver<Option<Ended>>,
    /// The events publisher: at shutdown it sends what is queued before it ends.
    pub(super) events_task: Option<JoinHandle<()>>,
}

impl DaemonHandle {
    /// Fault injection, for the supervision test: makes the stepping thread panic with
    /// `message` at its next boundary. Not reachable from the bus.
    #[doc(hidden)]
    pub fn inject_panic(&self, message: &str) {
        let _ = self.requests.try_send(Request {
            command: Command::Panic(message.to_string()),
            key: String::new(),
            reply: None,
        });
    }

    /// Resolves when the daemon stops by itself: it gave way to another daemon under its
    /// name, or its stepping thread died. Then only [`DaemonHandle::shutdown`] is left.
    pub async fn ended(&mut self) -> Ended {
        loop {
            if let Some(ended) = self.ended.borrow_and_update().clone() {
                return ended;
            }
            if self.ended.changed().await.is_err() {
                // Nobody can say any more: the daemon runs until shut down.
                std::future::pending::<()>().await;
            }
        }
    }

    /// The `<sim>` key segment.
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn keys(&self) -> &KeySpace {
        &self.keys
    }

    /// Stops cleanly: the stepping thread finishes its step, the keys are undeclared, the
    /// session is closed. If the stepping thread had panicked, all of that is still done (its
    /// last events and the `stopped` event go out) and the error says so.
    pub async fn shutdown(mut self) -> Result<(), DaemonError> {
        ask_shutdown(&self.requests).await;
        let thread = self.thread.take();
        let joined = tokio::task::spawn_blocking(move || thread.map(|t| t.join()))
            .await
            .map_err(|_| DaemonError::Panicked)?;
        let panicked = matches!(joined, Some(Err(_)));
        if let Some(token) = self.alive.lock().await.take() {
            token.undeclare().await.map_err(zenoh_error)?;
        }
        for task in self.tasks.drain(..) {
            task.abort();
        }
        for queryable in self.queryables.drain(..) {
            queryable.undeclare().await.map_err(zenoh_error)?;
        }
        for subscriber in self.subscribers.drain(..) {
            subscriber.undeclare().await.map_err(zenoh_error)?;
        }
        // Every sender of events is gone with the thread, the tasks and the callbacks: the
        // publisher sends what is queued (the last outcomes; a `stopped` event if the daemon
        // stopped by itself) and ends.
        if let Some(mut events) = self.events_task.take() {
            if tokio::time::timeout(EVENTS_DRAIN, &mut events)
                .await
                .is_err()
            {
                events.abort();
            }
        }
        self.session.close().await.map_err(zenoh_error)?;
        if panicked {
            return Err(DaemonError::Panicked);
        }
        Ok(())
    }
}

/// Asks the stepping thread to shut down. Shutdown jumps the queue's limits: this waits for
/// room if the queue is full. A send error means the thread has already stopped, and then
/// there is nothing to ask.
pub(super) async fn ask_shutdown(requests: &SyncSender<Request>) {
    let requests = requests.clone();
    let _ = tokio::task::spawn_blocking(move || {
        requests
            .send(Request {
                command: Command::Shutdown,
                key: String::new(),
                reply: None,
            })
            .is_ok()
    })
    .await;
}
