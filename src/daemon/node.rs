//! The daemon on the bus: Zenoh publishers, subscribers and queryables around the stepping thread.
//!
//! [`Daemon::spawn`] declares every key of the protocol, starts the stepping thread and the
//! publisher tasks, and returns a [`DaemonHandle`] that `main` and the tests use alike to stop
//! it. Messages become [`Request`]s on the stepping thread's bounded queue; nothing here looks
//! inside the simulation.

use std::sync::atomic::Ordering;
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use zenoh::bytes::ZBytes;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::query::{Query, Queryable};
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

use super::bus::msgpack;
use super::config::Settings;
use super::drags::Scope;
use super::priority;
use super::protocol::{
    self, ControlCmd, Error, Event, EventKind, ForceCmd, KeySpace, ParamCmd, ProtocolError,
};
use super::rejections::Rejections;
use super::states::{publish_state, StatePublishers};
use super::stepper::{Command, Request, Shared, Stepper, StepperOptions};
use super::sync::lock;
use crate::sim::Scene;

/// Everything a daemon needs to start.
pub struct DaemonConfig {
    pub settings: Settings,
    pub scene: Scene,
    /// The `<sim>` key segment; the scene's name when `None`.
    pub name: Option<String>,
    pub zenoh: zenoh::Config,
    /// Start paused (a client then resumes or steps it).
    pub paused: bool,
}

/// Why a daemon could not start or stop cleanly.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error("invalid key: {0}")]
    Key(#[from] ProtocolError),
    #[error("cannot pace the scene: {0}")]
    Pacing(#[from] super::clock::ClockError),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("the stepping thread could not start: {0}")]
    Thread(std::io::Error),
    #[error("the stepping thread panicked")]
    Panicked,
}

fn zenoh_error(e: impl std::fmt::Display) -> DaemonError {
    DaemonError::Zenoh(e.to_string())
}

/// The entry point: `Daemon::spawn(config).await` starts one.
pub struct Daemon;

/// A running daemon. Dropping it without [`DaemonHandle::shutdown`] leaves the stepping thread
/// to stop when the process ends.
pub struct DaemonHandle {
    name: String,
    keys: KeySpace,
    session: Session,
    requests: SyncSender<Request>,
    thread: Option<std::thread::JoinHandle<()>>,
    tasks: Vec<JoinHandle<()>>,
    subscribers: Vec<Subscriber<()>>,
    queryables: Vec<Queryable<()>>,
    alive: Option<LivelinessToken>,
}

/// The command of a query that takes no payload.
type MakeCommand = fn() -> Command;

/// How a command is decoded from its payload.
type Decoder = fn(&[u8], usize) -> Result<Command, Error>;

fn decode_force(p: &[u8], limit: usize) -> Result<Command, Error> {
    Ok(Command::Force(protocol::decode_bounded::<ForceCmd>(
        p, limit,
    )?))
}

fn decode_param(p: &[u8], limit: usize) -> Result<Command, Error> {
    Ok(Command::Param(protocol::decode_bounded::<ParamCmd>(
        p, limit,
    )?))
}

fn decode_control(p: &[u8], limit: usize) -> Result<Command, Error> {
    Ok(Command::Control(protocol::decode_bounded::<ControlCmd>(
        p, limit,
    )?))
}

/// What the bus callbacks share: the queue into the stepping thread, the events queue, and
/// the limits.
#[derive(Clone)]
struct Inlet {
    requests: SyncSender<Request>,
    events: mpsc::Sender<Event>,
    shared: Arc<Shared>,
    rejections: Arc<Rejections>,
    max_payload: usize,
    runtime: tokio::runtime::Handle,
}

impl Inlet {
    /// Queues a request; a full queue is an error for the sender, never a wait.
    fn send(&self, request: Request) -> Result<(), (Error, Option<super::stepper::Reply>)> {
        match self.requests.try_send(request) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(r)) => Err((
                Error::incorrect_state("the command queue is full; try again"),
                r.reply,
            )),
            Err(TrySendError::Disconnected(r)) => {
                Err((Error::internal("the daemon is shutting down"), r.reply))
            }
        }
    }

    /// A put that could not be taken: published as a `rejected` event, or counted into the
    /// next summary when its key and code are past their burst.
    fn reject_put(&self, key: &str, e: &Error) {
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
        if self.events.try_send(event).is_err() {
            tracing::warn!("events queue full: a rejection was not published");
        }
    }

    /// Queues a request, superseding the waiting drag puts that a force command comes after.
    fn queue(&self, request: Request) -> Result<(), (Error, Option<super::stepper::Reply>)> {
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

    fn on_put(&self, key: &str, decode: Decoder, sample: &Sample) {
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

    /// Answers a query: decode, queue, wait for the stepping thread, reply on `key`.
    fn on_query(
        &self,
        key: String,
        decode: Option<Decoder>,
        fixed: Option<MakeCommand>,
        query: Query,
    ) {
        let inlet = self.clone();
        self.runtime.spawn(async move {
            let command = match (decode, fixed) {
                (Some(decode), _) => {
                    let payload = query
                        .payload()
                        .map(|p| p.to_bytes().into_owned())
                        .unwrap_or_default();
                    decode(&payload, inlet.max_payload)
                }
                (None, Some(make)) => Ok(make()),
                (None, None) => Err(Error::internal("no command for this key")),
            };
            let result = match command {
                Err(e) => {
                    inlet.reject_put(&key, &e);
                    Err(e)
                }
                Ok(command) => {
                    let (tx, rx) = oneshot::channel();
                    let request = Request {
                        command,
                        key: key.clone(),
                        reply: Some(tx),
                    };
                    match inlet.queue(request) {
                        Ok(()) => rx.await.unwrap_or_else(|_| {
                            Err(Error::internal("the daemon stopped before answering"))
                        }),
                        Err((e, _)) => Err(e),
                    }
                }
            };
            let sent = match result {
                Ok(bytes) => {
                    query
                        .reply(key.as_str(), ZBytes::from(bytes))
                        .encoding(msgpack())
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
        });
    }
}

impl Daemon {
    /// Opens the Zenoh session, declares the protocol's keys, and starts stepping.
    pub async fn spawn(config: DaemonConfig) -> Result<DaemonHandle, DaemonError> {
        Daemon::spawn_recording(config, None).await
    }

    /// The same, writing every applied command and the states to `recorder` (off the
    /// stepping thread) for `particled replay`.
    pub async fn spawn_recording(
        config: DaemonConfig,
        recorder: Option<super::record::Recorder>,
    ) -> Result<DaemonHandle, DaemonError> {
        let DaemonConfig {
            settings,
            scene,
            name,
            zenoh: zconfig,
            paused,
        } = config;
        let name = name.unwrap_or_else(|| scene.name.clone());
        let keys = KeySpace::new(&settings.key_prefix, &name)?;
        let sim = scene.build();

        let (requests, rx) = sync_channel(settings.commands.queue_capacity);
        let (events_tx, events_rx) = mpsc::channel(settings.commands.queue_capacity.max(64));
        let (stepper, shared) = Stepper::new(
            sim,
            StepperOptions {
                name: name.clone(),
                keys: keys.clone(),
                rtf: scene.rtf,
                spin_margin: settings.spin_margin(),
                max_per_step: settings.commands.max_per_step,
                paused,
                guard: settings.guard.clone(),
            },
            rx,
            events_tx.clone(),
        )?;
        let stepper = match recorder {
            Some(recorder) => stepper.with_recorder(recorder),
            None => stepper,
        };

        let session = zenoh::open(zconfig).await.map_err(zenoh_error)?;
        let rejections = Arc::new(Rejections::new(
            settings.commands.rejection_burst,
            settings.rejection_window(),
        ));
        let inlet = Inlet {
            requests: requests.clone(),
            events: events_tx,
            shared: shared.clone(),
            rejections: rejections.clone(),
            max_payload: settings.commands.max_payload_bytes,
            runtime: tokio::runtime::Handle::current(),
        };

        let state = declare_publisher(&session, keys.state()).await?;
        let state_packed = declare_publisher(&session, keys.state_packed()).await?;
        let stats = declare_publisher(&session, keys.stats()).await?;
        let events = declare_publisher(&session, keys.events()).await?;

        let mut subscribers = Vec::new();
        let mut queryables = Vec::new();
        let commands: [(&str, Decoder); 3] = [
            (keys.force(), decode_force),
            (keys.param(), decode_param),
            (keys.control(), decode_control),
        ];
        for (key, decode) in commands {
            let (put_inlet, put_key) = (inlet.clone(), key.to_string());
            subscribers.push(
                session
                    .declare_subscriber(key)
                    .callback(move |sample| put_inlet.on_put(&put_key, decode, &sample))
                    .await
                    .map_err(zenoh_error)?,
            );
            let (query_inlet, query_key) = (inlet.clone(), key.to_string());
            queryables.push(
                session
                    .declare_queryable(key)
                    .callback(move |query| {
                        query_inlet.on_query(query_key.clone(), Some(decode), None, query)
                    })
                    .await
                    .map_err(zenoh_error)?,
            );
        }
        let fixed: [(&str, MakeCommand); 2] = [
            (keys.info(), || Command::Info),
            (keys.snapshot(), || Command::Snapshot),
        ];
        for (key, make) in fixed {
            let (query_inlet, query_key) = (inlet.clone(), key.to_string());
            queryables.push(
                session
                    .declare_queryable(key)
                    .callback(move |query| {
                        query_inlet.on_query(query_key.clone(), None, Some(make), query)
                    })
                    .await
                    .map_err(zenoh_error)?,
            );
        }

        // A client's token going away releases the forces it tagged.
        let (release_inlet, release_keys) = (inlet.clone(), keys.clone());
        subscribers.push(
            session
                .liveliness()
                .declare_subscriber(keys.clients())
                .history(true)
                .callback(move |sample| {
                    if sample.kind() != SampleKind::Delete {
                        return;
                    }
                    let Some(client) = release_keys.client_of(sample.key_expr().as_str()) else {
                        return;
                    };
                    let request = Request {
                        command: Command::Release {
                            client: client.to_string(),
                        },
                        key: sample.key_expr().to_string(),
                        reply: None,
                    };
                    // A release must not be lost to a full queue: wait for room off the bus.
                    release_inlet.shared.drags.supersede(Scope::Client(client));
                    let requests = release_inlet.requests.clone();
                    release_inlet.runtime.spawn_blocking(move || {
                        let _ = requests.send(request);
                    });
                })
                .await
                .map_err(zenoh_error)?,
        );

        let priority = settings.pacing.priority;
        let thread = std::thread::Builder::new()
            .name(format!("step-{name}"))
            .spawn(move || {
                if let Err(e) = priority::apply_to_current_thread(priority) {
                    tracing::warn!("stepping thread at normal priority: {e}");
                }
                stepper.run()
            })
            .map_err(DaemonError::Thread)?;

        let tasks = vec![
            tokio::spawn(publish_state(
                StatePublishers {
                    plain: state,
                    packed: state_packed,
                },
                shared.clone(),
                settings.state_period(),
                settings.publish.velocities,
            )),
            tokio::spawn(publish_stats(
                stats,
                shared.clone(),
                settings.stats_period(),
            )),
            tokio::spawn(publish_events(
                events,
                events_rx,
                rejections,
                shared.clone(),
            )),
        ];

        // Declared last, so that whoever sees it can use every other key at once.
        let alive = session
            .liveliness()
            .declare_token(keys.alive())
            .await
            .map_err(zenoh_error)?;
        tracing::info!(
            "simulating '{}' on {}/** ({} particles)",
            name,
            keys.root(),
            scene.system().len()
        );
        Ok(DaemonHandle {
            name,
            keys,
            session,
            requests,
            thread: Some(thread),
            tasks,
            subscribers,
            queryables,
            alive: Some(alive),
        })
    }
}

async fn declare_publisher(
    session: &Session,
    key: &str,
) -> Result<Publisher<'static>, DaemonError> {
    session
        .declare_publisher(key.to_string())
        .encoding(msgpack())
        .await
        .map_err(zenoh_error)
}

/// Whether anybody subscribes to `publisher`'s key (if Zenoh cannot say, assume so).
pub(super) async fn matching(publisher: &Publisher<'_>) -> bool {
    publisher
        .matching_status()
        .await
        .map(|s| s.matching())
        .unwrap_or(true)
}

/// Publishes `Stats` at `period` when somebody listens.
async fn publish_stats(publisher: Publisher<'static>, shared: Arc<Shared>, period: Duration) {
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        interval.tick().await;
        // Ask for a fresh energy figure for the next round; it is computed between steps.
        shared.energy_wanted.store(true, Ordering::Relaxed);
        if !matching(&publisher).await {
            continue;
        }
        let stats = lock(&shared.board).stats();
        if let Err(e) = publisher.put(protocol::encode(&stats)).await {
            tracing::warn!("stats not published: {e}");
        }
    }
}

/// Publishes events in order, and the summaries of counted refusals as their windows close.
async fn publish_events(
    publisher: Publisher<'static>,
    mut events: mpsc::Receiver<Event>,
    rejections: Arc<Rejections>,
    shared: Arc<Shared>,
) {
    let mut windows = tokio::time::interval(rejections.window());
    windows.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        // Queued events first: a summary never overtakes the refusals admitted before it.
        let batch = tokio::select! {
            biased;
            event = events.recv() => match event {
                Some(event) => vec![event],
                None => break,
            },
            _ = windows.tick() => {
                let closed = rejections.flush(std::time::Instant::now());
                if closed.is_empty() {
                    continue;
                }
                let (tick, t) = {
                    let frame = lock(&shared.frame);
                    (frame.tick, frame.t)
                };
                closed.iter().map(|s| s.event(tick, t)).collect()
            }
        };
        for event in batch {
            if let Err(e) = publisher.put(protocol::encode(&event)).await {
                tracing::warn!("event not published: {e}");
            }
        }
    }
}

impl DaemonHandle {
    /// The `<sim>` key segment.
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn keys(&self) -> &KeySpace {
        &self.keys
    }

    /// Stops cleanly: the stepping thread finishes its step, the keys are undeclared, the
    /// session is closed.
    pub async fn shutdown(mut self) -> Result<(), DaemonError> {
        // Shutdown jumps the queue's limits: wait for room if it is full.
        let requests = self.requests.clone();
        let _ = tokio::task::spawn_blocking(move || {
            // A send error means the thread has already stopped: nothing to ask.
            requests
                .send(Request {
                    command: Command::Shutdown,
                    key: String::new(),
                    reply: None,
                })
                .is_ok()
        })
        .await;
        let thread = self.thread.take();
        let joined = tokio::task::spawn_blocking(move || thread.map(|t| t.join()))
            .await
            .map_err(|_| DaemonError::Panicked)?;
        if let Some(Err(_)) = joined {
            return Err(DaemonError::Panicked);
        }
        if let Some(token) = self.alive.take() {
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
        self.session.close().await.map_err(zenoh_error)?;
        Ok(())
    }
}
