//! The daemon on the bus: everything it declares around the stepping thread.
//!
//! [`Daemon::spawn`] opens the session, makes sure no other daemon holds its name, builds
//! the stepper, and declares in this order: the publishers (`publish`), the command keys
//! (`commands`), `P/info` and `P/snapshot` (`queries`), the clients' tokens (`clients`). It
//! then starts the stepping thread, its supervisor (`thread`) and the publisher tasks,
//! declares `P/alive` last, and settles the name with a rival that started in the same instant
//! (`name`). It returns a [`DaemonHandle`] (`handle`) that `main` and the tests use alike to
//! stop it. Messages become [`Request`](crate::daemon::stepper::Request)s on the stepping
//! thread's bounded queue (the callbacks that decode and queue them are in `intake`);
//! nothing here looks inside the simulation.

mod clients;
mod commands;
mod handle;
pub mod name;
mod queries;
mod thread;

use std::sync::atomic::AtomicBool;
use std::sync::mpsc::{sync_channel, SyncSender};
use std::sync::Arc;

use tokio::sync::mpsc;
use zenoh::pubsub::Subscriber;
use zenoh::query::Queryable;
use zenoh::Session;

use crate::daemon::config::Settings;
use crate::daemon::error::{zenoh_error, DaemonError};
use crate::daemon::publish::Publishers;
use crate::daemon::record::Recorder;
use crate::daemon::stepper::{Admission, Request, Shared, Stepper, StepperOptions};
use crate::protocol::{Event, KeySpace};
use crate::sim::Scene;
pub use handle::DaemonHandle;
use name::Claim;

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

/// The entry point: `Daemon::spawn(config).await` starts one.
pub struct Daemon;

/// The subscribers and queryables the node declared, undeclared at shutdown.
#[derive(Default)]
struct Declarations {
    subscribers: Vec<Subscriber<()>>,
    queryables: Vec<Queryable<()>>,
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
        recorder: Option<Recorder>,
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

        let session = open_session(&settings, zconfig).await?;
        if let Some(holder) = name::holder(&session, &keys).await? {
            return Err(DaemonError::NameTaken {
                name,
                key: keys.alive().to_string(),
                holder,
            });
        }
        let session_id = session.zid().to_string();

        let Stepping {
            stepper,
            shared,
            admission,
            requests,
            events,
            events_rx,
        } = stepping(
            &settings,
            &scene,
            &name,
            &keys,
            paused,
            &session_id,
            recorder,
        )?;
        let inlet = commands::inlet(&settings, &keys, &requests, admission, events, &shared);

        let publishers = Publishers::declare(&session, &keys).await?;
        let mut declared = Declarations::default();
        commands::declare(&session, &keys, &inlet, &mut declared).await?;
        // A daemon that gave way to another under its name stops answering as that name.
        let withdrawn = Arc::new(AtomicBool::new(false));
        let info = queries::declare_info(&session, &keys, &shared, &withdrawn).await?;
        declared.queryables.push(info);
        let snapshot = queries::declare_snapshot(&session, &keys, &inlet).await?;
        declared.queryables.push(snapshot);
        declared
            .subscribers
            .push(clients::declare(&session, &keys, &inlet).await?);

        let (thread, death) = thread::start(stepper, &name, settings.pacing.priority)?;
        let publishing = publishers.start(
            &settings,
            &shared,
            inlet.admission.clone(),
            events_rx,
            inlet.rejections.clone(),
        );

        // Declared last, so that whoever sees it can use every other key at once.
        let token = session
            .liveliness()
            .declare_token(keys.alive())
            .await
            .map_err(zenoh_error)?;
        let alive = Arc::new(tokio::sync::Mutex::new(Some(token)));
        let (ended_tx, ended) = tokio::sync::watch::channel(None);
        let mut tasks = publishing.states_and_stats;
        tasks.push(tokio::spawn(thread::supervise(
            death,
            alive.clone(),
            inlet.events.clone(),
            shared.clone(),
            ended_tx.clone(),
        )));
        // Deletes of `P/alive` this daemon did not cause: another holder's withdrawal.
        let (deletes_seen, deletes) = name::watch_deletes(&session, &keys).await?;
        declared.subscribers.push(deletes_seen);
        let claim = Claim {
            deletes,
            session: session.clone(),
            keys: keys.clone(),
            name: name.clone(),
            own: session_id,
            alive: alive.clone(),
            withdrawn,
            events: inlet.events.clone(),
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
            subscribers: declared.subscribers,
            queryables: declared.queryables,
            alive,
            ended,
            events_task: Some(publishing.events),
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

/// Opens the session, with Zenoh's batching as `publish.batching` says.
async fn open_session(
    settings: &Settings,
    mut zconfig: zenoh::Config,
) -> Result<Session, DaemonError> {
    let batching = if settings.publish.batching {
        "true"
    } else {
        "false"
    };
    zconfig
        .insert_json5("transport/link/tx/queue/batching/enabled", batching)
        .map_err(zenoh_error)?;
    Ok(crate::daemon::bus::open(zconfig).await?)
}

/// The stepping thread before it starts, what it shares with the bus side, and the ends of
/// its command queue and of the events channel.
struct Stepping {
    stepper: Stepper,
    shared: Arc<Shared>,
    admission: Arc<Admission>,
    requests: SyncSender<Request>,
    events: mpsc::UnboundedSender<Event>,
    events_rx: mpsc::UnboundedReceiver<Event>,
}

/// Builds the stepper of `scene` as the settings say, with its bounded command queue; fails
/// if `dt / rtf` cannot be paced.
fn stepping(
    settings: &Settings,
    scene: &Scene,
    name: &str,
    keys: &KeySpace,
    paused: bool,
    session: &str,
    recorder: Option<Recorder>,
) -> Result<Stepping, DaemonError> {
    let mut sim = scene.build();
    sim.system.user.set_limit(settings.commands.max_forces);
    let admission = Arc::new(Admission::new(
        settings.commands.queue_capacity,
        settings.commands.control_capacity,
    ));
    let (requests, rx) = sync_channel(admission.channel_capacity());
    let (events, events_rx) = mpsc::unbounded_channel();
    let options = StepperOptions {
        name: name.to_string(),
        keys: keys.clone(),
        rtf: scene.rtf,
        spin_margin: settings.spin_margin(),
        catch_up: settings.catch_up(),
        max_per_step: settings.commands.max_per_step,
        paused,
        guard: settings.guard.clone(),
        admission: admission.clone(),
        session: Some(session.to_string()),
        check_clients: true,
    };
    let (stepper, shared) = Stepper::new(sim, options, rx, events.clone())?;
    let stepper = match recorder {
        Some(recorder) => stepper.with_recorder(recorder),
        None => stepper,
    };
    Ok(Stepping {
        stepper,
        shared,
        admission,
        requests,
        events,
        events_rx,
    })
}
