//! The daemon on the bus: Zenoh publishers, subscribers and queryables around the stepping thread.
//!
//! [`Daemon::spawn`] declares every key of the protocol, starts the stepping thread and the
//! publisher tasks, and returns a [`DaemonHandle`] that `main` and the tests use alike to stop
//! it. Messages become [`Request`]s on the stepping thread's bounded queue (the callbacks
//! that decode and queue them are in `inlet`); nothing here looks inside the simulation.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Queryable;
use zenoh::sample::SampleKind;
use zenoh::Session;

use super::bus::msgpack;
use super::config::Settings;
use super::drags::Scope;
use super::inlet::{decode_control, decode_force, decode_param, send_reply, Decoder, Inlet};
use super::name::{self, Claim, Ended};
use super::priority;
use super::protocol::{self, Event, EventKind, KeySpace, ProtocolError};
use super::rate::RateLimits;
use super::rejections::Rejections;
use super::states::{publish_state, StatePublishers};
use super::stepper::{Admission, Command, Request, Shared, Stepper, StepperOptions};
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
    #[error(
        "another daemon already simulates '{name}': {key} is held (session {holder}); \
         stop it or start this one with another name"
    )]
    NameTaken {
        name: String,
        key: String,
        holder: String,
    },
}

pub(super) fn zenoh_error(e: impl std::fmt::Display) -> DaemonError {
    DaemonError::Zenoh(e.to_string())
}

/// The longest shutdown waits for the events publisher to send what is queued.
const EVENTS_DRAIN: Duration = Duration::from_millis(500);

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
    /// `P/alive`, until shutdown or until the stepping thread dies.
    alive: Arc<tokio::sync::Mutex<Option<LivelinessToken>>>,
    /// Set when the daemon stops by itself.
    ended: tokio::sync::watch::Receiver<Option<Ended>>,
    /// The events publisher: at shutdown it sends what is queued before it ends.
    events_task: Option<JoinHandle<()>>,
}

/// What a panic carried, as text.
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".to_string())
}

/// Watches the stepping thread: if it dies, a `stopped` event says why and `P/alive` is
/// withdrawn, so that nobody takes the daemon for a running one. (A thread that ends
/// normally, at shutdown, drops `death` unsent.)
async fn supervise(
    death: oneshot::Receiver<String>,
    alive: Arc<tokio::sync::Mutex<Option<LivelinessToken>>>,
    events: mpsc::UnboundedSender<Event>,
    shared: Arc<Shared>,
    ended: tokio::sync::watch::Sender<Option<Ended>>,
) {
    let Ok(reason) = death.await else {
        return;
    };
    tracing::error!("the stepping thread died: {reason}");
    let (tick, t) = {
        let board = lock(&shared.board);
        (board.tick, board.t)
    };
    let event = Event::new(tick, t, EventKind::Stopped)
        .with_reason(format!("the stepping thread panicked: {reason}"));
    let _ = events.send(event);
    if let Some(token) = alive.lock().await.take() {
        if let Err(e) = token.undeclare().await {
            tracing::warn!("P/alive not withdrawn: {e}");
        }
    }
    // Last: whoever waits on `ended` shuts down, and the event must be on its way by then.
    let _ = ended.send(Some(Ended::Died(reason)));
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
            zenoh: mut zconfig,
            paused,
        } = config;
        let name = name.unwrap_or_else(|| scene.name.clone());
        let keys = KeySpace::new(&settings.key_prefix, &name)?;
        let mut sim = scene.build();
        sim.system.user.set_limit(settings.commands.max_forces);

        let batching = if settings.publish.batching {
            "true"
        } else {
            "false"
        };
        zconfig
            .insert_json5("transport/link/tx/queue/batching/enabled", batching)
            .map_err(zenoh_error)?;
        let session = zenoh::open(zconfig).await.map_err(zenoh_error)?;
        if let Some(holder) = name::holder(&session, &keys).await? {
            return Err(DaemonError::NameTaken {
                name,
                key: keys.alive().to_string(),
                holder,
            });
        }
        let session_id = session.zid().to_string();

        let admission = Arc::new(Admission::new(
            settings.commands.queue_capacity,
            settings.commands.control_capacity,
        ));
        let (requests, rx) = sync_channel(admission.channel_capacity());
        let (events_tx, events_rx) = mpsc::unbounded_channel();
        let (stepper, shared) = Stepper::new(
            sim,
            StepperOptions {
                name: name.clone(),
                keys: keys.clone(),
                rtf: scene.rtf,
                spin_margin: settings.spin_margin(),
                catch_up: settings.catch_up(),
                max_per_step: settings.commands.max_per_step,
                paused,
                guard: settings.guard.clone(),
                admission: admission.clone(),
                session: Some(session_id.clone()),
                check_clients: true,
            },
            rx,
            events_tx.clone(),
        )?;
        let stepper = match recorder {
            Some(recorder) => stepper.with_recorder(recorder),
            None => stepper,
        };

        let rejections = Arc::new(Rejections::new(
            settings.commands.rejection_burst,
            settings.rejection_window(),
        ));
        let inlet = Inlet {
            requests: requests.clone(),
            send_order: Arc::default(),
            admission,
            events: events_tx,
            shared: shared.clone(),
            rejections: rejections.clone(),
            rates: Arc::new(RateLimits::new(
                settings.commands.rate_hz,
                settings.commands.rate_burst,
                [keys.force(), keys.param()],
            )),
            max_payload: settings.commands.max_payload_bytes,
            runtime: tokio::runtime::Handle::current(),
        };

        // States may be dropped under congestion (a newer one follows); events never are,
        // and go ahead of states.
        let state = declare_publisher(&session, keys.state(), Qos::Latest).await?;
        let state_packed = declare_publisher(&session, keys.state_packed(), Qos::Latest).await?;
        let state_packed_f32 =
            declare_publisher(&session, keys.state_packed_f32(), Qos::Latest).await?;
        let stats = declare_publisher(&session, keys.stats(), Qos::Latest).await?;
        let events = declare_publisher(&session, keys.events(), Qos::Outcome).await?;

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
                    .callback(move |query| query_inlet.on_query(query_key.clone(), decode, query))
                    .await
                    .map_err(zenoh_error)?,
            );
        }
        // `info` and `snapshot` are answered from what the stepping thread keeps for them,
        // never through the queue.
        // A daemon that gave way to another under its name stops answering as that name.
        let withdrawn = Arc::new(AtomicBool::new(false));
        let (info_shared, info_key, info_withdrawn, runtime) = (
            shared.clone(),
            keys.info().to_string(),
            withdrawn.clone(),
            tokio::runtime::Handle::current(),
        );
        queryables.push(
            session
                .declare_queryable(keys.info())
                .callback(move |query| {
                    let answer = if info_withdrawn.load(Ordering::SeqCst) {
                        Err(protocol::Error::incorrect_state(
                            "this daemon gave way to another under its name",
                        ))
                    } else {
                        Ok(lock(&info_shared.info).clone())
                    };
                    let key = info_key.clone();
                    runtime.spawn(async move { send_reply(&key, query, answer).await });
                })
                .await
                .map_err(zenoh_error)?,
        );
        let (query_inlet, query_key) = (inlet.clone(), keys.snapshot().to_string());
        queryables.push(
            session
                .declare_queryable(keys.snapshot())
                .callback(move |query| query_inlet.on_snapshot(query_key.clone(), query))
                .await
                .map_err(zenoh_error)?,
        );

        // A client's token going away releases the forces it tagged.
        let (release_inlet, release_keys) = (inlet.clone(), keys.clone());
        subscribers.push(
            session
                .liveliness()
                .declare_subscriber(keys.clients())
                .history(true)
                .callback(move |sample| {
                    let Some(client) = release_keys.client_of(sample.key_expr().as_str()) else {
                        return;
                    };
                    let mut clients = lock(&release_inlet.shared.clients);
                    if sample.kind() != SampleKind::Delete {
                        clients.insert(client.to_string());
                        return;
                    }
                    clients.remove(client);
                    drop(clients);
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
        let (died, death) = oneshot::channel();
        let thread = std::thread::Builder::new()
            .name(format!("step-{name}"))
            .spawn(move || {
                if let Err(e) = priority::apply_to_current_thread(priority) {
                    tracing::warn!("stepping thread at normal priority: {e}");
                }
                let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| stepper.run()));
                if let Err(panic) = run {
                    let _ = died.send(panic_message(panic.as_ref()));
                    std::panic::resume_unwind(panic);
                }
            })
            .map_err(DaemonError::Thread)?;
        let supervisor_events = inlet.events.clone();

        let tasks = vec![
            tokio::spawn(publish_state(
                StatePublishers {
                    plain: state,
                    packed: state_packed,
                    packed_f32: state_packed_f32,
                },
                shared.clone(),
                settings.state_period(),
                settings.publish.velocities,
            )),
            tokio::spawn(publish_stats(
                stats,
                shared.clone(),
                inlet.admission.clone(),
                settings.stats_period(),
            )),
        ];
        let events_task = tokio::spawn(publish_events(
            events,
            events_rx,
            rejections,
            shared.clone(),
        ));

        // Declared last, so that whoever sees it can use every other key at once.
        let token = session
            .liveliness()
            .declare_token(keys.alive())
            .await
            .map_err(zenoh_error)?;
        let alive = Arc::new(tokio::sync::Mutex::new(Some(token)));
        let (ended_tx, ended) = tokio::sync::watch::channel(None);
        let mut tasks = tasks;
        tasks.push(tokio::spawn(supervise(
            death,
            alive.clone(),
            supervisor_events.clone(),
            shared.clone(),
            ended_tx.clone(),
        )));
        // Deletes of `P/alive` this daemon did not cause: another holder's withdrawal.
        let deletes = Arc::new(name::Deletes::new());
        let seen = deletes.clone();
        subscribers.push(
            session
                .liveliness()
                .declare_subscriber(keys.alive())
                .callback(move |sample| {
                    if sample.kind() == SampleKind::Delete {
                        seen.saw_delete();
                    }
                })
                .await
                .map_err(zenoh_error)?,
        );
        let claim = Claim {
            deletes,
            session: session.clone(),
            keys: keys.clone(),
            name: name.clone(),
            own: session_id,
            alive: alive.clone(),
            withdrawn,
            events: supervisor_events,
            shared: shared.clone(),
            requests: requests.clone(),
            ended: ended_tx,
        };
        // Another daemon that started in the same instant: one of the two gives way now.
        let rivals = name::rivals(&session, &keys, &claim.own).await;
        let handle = |tasks| DaemonHandle {
            name: name.clone(),
            keys: keys.clone(),
            session: session.clone(),
            requests: requests.clone(),
            thread: Some(thread),
            tasks,
            subscribers,
            queryables,
            alive,
            ended,
            events_task: Some(events_task),
        };
        if let Some(holder) = name::gives_way_to(&claim.own, &rivals).cloned() {
            claim.give_way(&holder).await;
            // Their senders of events go first, so that the events publisher can end.
            drop((claim, inlet));
            handle(tasks).shutdown().await?;
            return Err(DaemonError::NameTaken {
                key: keys.alive().to_string(),
                name,
                holder,
            });
        }
        tasks.push(tokio::spawn(name::watch(claim, !rivals.is_empty())));
        tracing::info!(
            "simulating '{}' on {}/** ({} particles)",
            name,
            keys.root(),
            scene.system().len()
        );
        Ok(handle(tasks))
    }
}

/// How a publisher's messages travel.
#[derive(Clone, Copy)]
enum Qos {
    /// A value the next one replaces (state, stats): dropped under congestion, at the
    /// data priority, and express (its batch goes out at once): a state carries a command's
    /// effect. (The session's own batching is `publish.batching`.)
    Latest,
    /// An outcome (events): never dropped (blocking congestion control), at a priority
    /// above the states'.
    Outcome,
}

async fn declare_publisher(
    session: &Session,
    key: &str,
    qos: Qos,
) -> Result<Publisher<'static>, DaemonError> {
    let publisher = session
        .declare_publisher(key.to_string())
        .encoding(msgpack());
    let publisher = match qos {
        Qos::Latest => publisher
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::Data)
            .express(true),
        Qos::Outcome => publisher
            .congestion_control(CongestionControl::Block)
            .priority(Priority::InteractiveLow),
    };
    publisher.await.map_err(zenoh_error)
}

/// Whether anybody subscribes to `publisher`'s key (if Zenoh cannot say, assume so).
pub(super) async fn matching(publisher: &Publisher<'_>) -> bool {
    publisher
        .matching_status()
        .await
        .map(|s| s.matching())
        .unwrap_or(true)
}

/// How long the stats publisher waits for the stepping thread to compute the energy it
/// asked for: more than a paused loop's poll (20 ms), less than a stats period.
const ENERGY_PATIENCE: Duration = Duration::from_millis(40);

/// Publishes `Stats` at `period` when somebody listens.
async fn publish_stats(
    publisher: Publisher<'static>,
    shared: Arc<Shared>,
    admission: Arc<Admission>,
    period: Duration,
) {
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        interval.tick().await;
        // Ask for a fresh energy figure; it is computed between steps.
        shared.energy_wanted.store(true, Ordering::Relaxed);
        if !matching(&publisher).await {
            continue;
        }
        // Wait for it (the next step boundary, or the paused loop's next poll), so that the
        // energy sent is this moment's, not the last round's: a state that blew up to
        // megajoules must not go out beside the energy it had before.
        let asked = tokio::time::Instant::now();
        let patience = (period / 2).min(ENERGY_PATIENCE);
        while shared.energy_wanted.load(Ordering::Relaxed) && asked.elapsed() < patience {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        let mut stats = lock(&shared.board).stats();
        stats.queue = Some(admission.figures());
        stats.states = Some(protocol::StateCounts {
            published: shared.states_published.load(Ordering::Relaxed),
            skipped: shared.states_skipped.load(Ordering::Relaxed),
        });
        if let Err(e) = publisher.put(protocol::encode(&stats)).await {
            tracing::warn!("stats not published: {e}");
        }
    }
}

/// Publishes events in order, and the summaries of counted refusals as their windows close.
async fn publish_events(
    publisher: Publisher<'static>,
    mut events: mpsc::UnboundedReceiver<Event>,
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
