//! The bus side of the command queue: decoding puts and queries in Zenoh's callbacks, in
//! the order they arrive, into the stepping thread's queue, and the replies.

use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::Arc;

use tokio::sync::{mpsc, oneshot};
use zenoh::bytes::ZBytes;
use zenoh::query::Query;
use zenoh::sample::Sample;

use crate::daemon::bus::msgpack;
use crate::daemon::intake::drags::Scope;
use crate::daemon::intake::rate::RateLimits;
use crate::daemon::intake::rejections::Rejections;
use crate::daemon::stepper::sync::lock;
use crate::daemon::stepper::{Admission, Command, Lane, Request, Shared};
use crate::protocol::{self, ControlCmd, Error, Event, EventKind, ForceCmd, ParamCmd};

/// How a command is decoded from its payload.
pub(crate) type Decoder = fn(&[u8], usize) -> Result<Command, Error>;

pub(crate) fn decode_force(p: &[u8], limit: usize) -> Result<Command, Error> {
    Ok(Command::Force(protocol::decode_bounded::<ForceCmd>(
        p, limit,
    )?))
}

pub(crate) fn decode_param(p: &[u8], limit: usize) -> Result<Command, Error> {
    Ok(Command::Param(protocol::decode_bounded::<ParamCmd>(
        p, limit,
    )?))
}

pub(crate) fn decode_control(p: &[u8], limit: usize) -> Result<Command, Error> {
    Ok(Command::Control(protocol::decode_bounded::<ControlCmd>(
        p, limit,
    )?))
}

/// What the bus callbacks share: the queue into the stepping thread, the events queue, and
/// the limits.
#[derive(Clone)]
pub(crate) struct Inlet {
    pub(crate) requests: SyncSender<Request>,
    /// Held across a send and its count, so that the queue's order and `Admission::sent`
    /// agree when callbacks of several clients run at once (a snapshot's ticket relies on
    /// it). Never held across a wait: the send does not block.
    pub(crate) send_order: Arc<std::sync::Mutex<()>>,
    pub(crate) admission: Arc<Admission>,
    pub(crate) events: mpsc::UnboundedSender<Event>,
    pub(crate) shared: Arc<Shared>,
    pub(crate) rejections: Arc<Rejections>,
    pub(crate) rates: Arc<RateLimits>,
    pub(crate) max_payload: usize,
    pub(crate) runtime: tokio::runtime::Handle,
}

impl Inlet {
    /// Queues a request in its lane; a full lane is an error for the sender, never a wait.
    pub(crate) fn send(
        &self,
        request: Request,
    ) -> Result<(), (Error, Option<crate::daemon::stepper::Reply>)> {
        let lane = Lane::of(&request.command);
        let coalesced = matches!(request.command, Command::Drag { .. });
        if lane == Lane::Commands
            && !coalesced
            && !self.rates.admit(&request.key, std::time::Instant::now())
        {
            self.admission.count_shed();
            let message = format!(
                "over the rate limit of {} commands a second on this key \
                 (commands.rate_hz): shed; try again",
                self.rates.rate()
            );
            return Err((Error::incorrect_state(message), request.reply));
        }
        if !self.admission.admit(lane) {
            let message = format!("the {} queue is full; try again", lane.name());
            return Err((Error::incorrect_state(message), request.reply));
        }
        let order = lock(&self.send_order);
        let refused = match self.requests.try_send(request) {
            Ok(()) => {
                self.admission.count_sent(lane);
                return Ok(());
            }
            Err(TrySendError::Full(r)) => (
                Error::incorrect_state("the command queue is full; try again"),
                r.reply,
            ),
            Err(TrySendError::Disconnected(r)) => {
                (Error::internal("the daemon is shutting down"), r.reply)
            }
        };
        drop(order);
        self.admission.release(lane);
        Err(refused)
    }

    /// A put that could not be taken: published as a `rejected` event, or counted into the
    /// next summary when its key and code are past their burst.
    pub(crate) fn reject_put(&self, key: &str, e: &Error) {
        if !self
            .rejections
            .admit(key, e.code, &e.message, std::time::Instant::now())
        {
            return;
        }
        let (tick, t) = {
            let frame = lock(&self.shared.frame);
            (frame.tick, frame.t)
        };
        let event = Event::new(tick, t, EventKind::Rejected)
            .with_key(key)
            .with_reason(e.message.clone())
            .with_detail("code", e.code.as_str());
        if self.events.send(event).is_err() {
            tracing::debug!("a rejection after the events publisher stopped");
        }
    }

    /// Queues a request, superseding the waiting drag puts that a force command comes after.
    pub(crate) fn queue(
        &self,
        request: Request,
    ) -> Result<(), (Error, Option<crate::daemon::stepper::Reply>)> {
        let force = match &request.command {
            Command::Force(cmd) => Some(cmd.clone()),
            _ => None,
        };
        match force.as_ref().and_then(Scope::of) {
            Some(scope) => self
                .shared
                .drags
                .queue_superseding(scope, || self.send(request)),
            None => self.send(request),
        }
    }

    pub(crate) fn on_put(&self, key: &str, decode: Decoder, sample: &Sample) {
        let payload = sample.payload().to_bytes();
        match decode(&payload, self.max_payload) {
            Ok(Command::Force(cmd @ ForceCmd::Drag { .. })) => self.put_drag(key, cmd),
            Ok(command) => {
                let request = Request {
                    command,
                    key: key.to_string(),
                    reply: None,
                };
                if let Err((e, _)) = self.queue(request) {
                    self.reject_put(key, &e);
                }
            }
            Err(e) => self.reject_put(key, &e),
        }
    }

    /// A drag put replaces the one still waiting for its id, or queues the request that will
    /// apply the newest: a mouse's stream of targets takes one place in the queue per id.
    fn put_drag(&self, key: &str, cmd: ForceCmd) {
        let id = cmd.id().unwrap_or_default().to_string();
        let offered = self.shared.drags.offer(&id, cmd, |ticket| {
            self.send(Request {
                command: Command::Drag {
                    id: id.clone(),
                    ticket,
                },
                key: key.to_string(),
                reply: None,
            })
        });
        if let Err((e, _)) = offered {
            self.reject_put(key, &e);
        }
    }

    /// Answers a query: decode and queue in the bus's callback, so that queries and puts
    /// reach the stepping thread in the order they arrived; then wait for the answer off
    /// the callback and reply on `key`.
    pub(crate) fn on_query(&self, key: String, decode: Decoder, query: Query) {
        let payload = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let command = decode(&payload, self.max_payload);
        let answer = match command {
            Err(e) => {
                self.reject_put(&key, &e);
                Err(e)
            }
            Ok(command) => {
                let (tx, rx) = oneshot::channel();
                let request = Request {
                    command,
                    key: key.clone(),
                    reply: Some(tx),
                };
                match self.queue(request) {
                    Ok(()) => Ok(rx),
                    Err((e, _)) => Err(e),
                }
            }
        };
        self.runtime.spawn(async move {
            let result = match answer {
                Ok(rx) => rx.await.unwrap_or_else(|_| {
                    Err(Error::internal("the daemon stopped before answering"))
                }),
                Err(e) => Err(e),
            };
            send_reply(&key, query, result).await;
        });
    }

    /// Answers `P/snapshot` (whatever payload comes is ignored) from the snapshot desk: the
    /// ticket is taken here, in the bus's callback, so that the answer comes after every
    /// command that arrived before the query; the wait and the encoding are off the callback.
    pub(crate) fn on_snapshot(&self, key: String, query: Query) {
        let desk = &self.shared.snapshots;
        let ticket = desk.ask(&self.admission, || {
            let wake = Request {
                command: Command::Wake,
                key: key.clone(),
                reply: None,
            };
            // A full channel wakes the loop by itself.
            let _ = self.requests.try_send(wake);
        });
        let shared = self.shared.clone();
        self.runtime.spawn(async move {
            let result = shared.snapshots.answer(ticket).await;
            send_reply(&key, query, result).await;
        });
    }
}

/// Replies to `query` with the encoded answer or the error, without batching (replies
/// travel with the query's congestion control, which blocks rather than drops).
pub(crate) async fn send_reply(key: &str, query: Query, result: Result<Vec<u8>, Error>) {
    let sent = match result {
        Ok(bytes) => {
            query
                .reply(key, ZBytes::from(bytes))
                .encoding(msgpack())
                .express(true)
                .await
        }
        Err(e) => {
            query
                .reply_err(ZBytes::from(protocol::encode(&e)))
                .encoding(msgpack())
                .await
        }
    };
    if let Err(e) = sent {
        tracing::debug!("reply on {key} not sent: {e}");
    }
}
