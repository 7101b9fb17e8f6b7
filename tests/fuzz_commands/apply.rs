//! The apply path: a real stepping thread fed decoded commands through its `Request` queue; a
//! refused command changes nothing, an accepted one leaves a run that still steps or reports a
//! blow-up.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::sync::Arc;
use std::time::Duration;

use crate::commands::{payload, Kind, KINDS};
use crate::count;
use particled::daemon::config::Settings;
use particled::daemon::stepper::{
    Admission, Command, Lane, Request, Shared, Stepper, StepperOptions,
};
use particled::protocol::{self, Code, ControlCmd, Event, EventKind, KeySpace, Snapshot};
use particled::sim::Scene;
use proptest::prelude::*;
use proptest::test_runner::{Config as ProptestConfig, TestCaseError, TestRunner};
use tokio::sync::{mpsc, oneshot};

/// The longest a reply to anything may take before the test calls the daemon stuck.
const STUCK: Duration = Duration::from_secs(10);

fn scene(file: &str) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/scenes")
        .join(file);
    particled::headless::load_scene(&path).expect("the shipped scene loads")
}

/// A stepping thread with nothing but its queue around it, as `Daemon::spawn` makes it.
struct Loop {
    requests: SyncSender<Request>,
    admission: Arc<Admission>,
    shared: Arc<Shared>,
    events: mpsc::UnboundedReceiver<Event>,
    thread: Option<std::thread::JoinHandle<()>>,
    rt: tokio::runtime::Runtime,
    keys: KeySpace,
}

/// What came of one command.
enum Outcome {
    Answered(Result<Vec<u8>, protocol::Error>),
    /// No answer yet: the command runs the loop (resume, run_until, a long step).
    Running(oneshot::Receiver<Result<Vec<u8>, protocol::Error>>),
}

impl Loop {
    fn start(scene: &Scene) -> Loop {
        let settings = Settings::default();
        let keys = KeySpace::new(&settings.key_prefix, &scene.name).expect("keys");
        let admission = Arc::new(Admission::new(
            settings.commands.queue_capacity,
            settings.commands.control_capacity,
        ));
        let (requests, rx) = sync_channel(admission.channel_capacity());
        let (events_tx, events) = mpsc::unbounded_channel();
        let (stepper, shared) = Stepper::new(
            scene.build(),
            StepperOptions {
                name: scene.name.clone(),
                keys: keys.clone(),
                rtf: scene.rtf,
                spin_margin: settings.spin_margin(),
                catch_up: settings.catch_up(),
                max_per_step: settings.commands.max_per_step,
                paused: true,
                guard: settings.guard.clone(),
                admission: admission.clone(),
                session: None,
                check_clients: false,
            },
            rx,
            events_tx,
        )
        .expect("the scene can be paced");
        let thread = std::thread::spawn(move || stepper.run());
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .expect("runtime");
        Loop {
            requests,
            admission,
            shared,
            events,
            thread: Some(thread),
            rt,
            keys,
        }
    }

    fn key(&self, kind: Kind) -> &str {
        match kind {
            Kind::Force => self.keys.force(),
            Kind::Param => self.keys.param(),
            Kind::Control => self.keys.control(),
        }
    }

    fn send(&self, command: Command, key: &str, wait: Duration) -> Result<Outcome, TestCaseError> {
        let (tx, mut rx) = oneshot::channel();
        // A place in the command's lane first, as the bus side takes one, and counted once
        // sent, as the bus side counts it.
        let lane = Lane::of(&command);
        if !self.admission.admit(lane) {
            return Err(TestCaseError::fail("a lane of the queue was full"));
        }
        self.requests
            .try_send(Request {
                command,
                key: key.to_string(),
                reply: Some(tx),
            })
            .map_err(|e| TestCaseError::fail(format!("the queue refused a request: {e}")))?;
        self.admission.count_sent(lane);
        let outcome = self.rt.block_on(async {
            match tokio::time::timeout(wait, &mut rx).await {
                Ok(Ok(result)) => Ok(Some(result)),
                Ok(Err(_)) => Err(TestCaseError::fail(
                    "the stepping thread dropped a reply: it panicked or stopped",
                )),
                Err(_) => Ok(None),
            }
        })?;
        Ok(match outcome {
            Some(result) => Outcome::Answered(result),
            None => Outcome::Running(rx),
        })
    }

    /// Sends and waits up to [`STUCK`] for the answer.
    fn ask(
        &self,
        command: Command,
        what: &str,
    ) -> Result<Result<Vec<u8>, protocol::Error>, TestCaseError> {
        let key = self.keys.control().to_string();
        match self.send(command, &key, STUCK)? {
            Outcome::Answered(result) => Ok(result),
            Outcome::Running(_) => Err(TestCaseError::fail(format!(
                "no answer to {what} in {STUCK:?}"
            ))),
        }
    }

    fn wait(
        &self,
        rx: oneshot::Receiver<Result<Vec<u8>, protocol::Error>>,
        what: &str,
    ) -> Result<Result<Vec<u8>, protocol::Error>, TestCaseError> {
        self.rt.block_on(async {
            match tokio::time::timeout(STUCK, rx).await {
                Ok(Ok(result)) => Ok(result),
                Ok(Err(_)) => Err(TestCaseError::fail("the stepping thread dropped a reply")),
                Err(_) => Err(TestCaseError::fail(format!(
                    "no answer to {what} in {STUCK:?}"
                ))),
            }
        })
    }

    /// A snapshot from the desk, as the bus side asks for one.
    fn snapshot(&self) -> Result<Snapshot, TestCaseError> {
        let desk = &self.shared.snapshots;
        let ticket = desk.ask(&self.admission, || {
            let _ = self.requests.try_send(Request {
                command: Command::Wake,
                key: self.keys.snapshot().to_string(),
                reply: None,
            });
        });
        let answer = self
            .rt
            .block_on(async { tokio::time::timeout(STUCK, desk.answer(ticket)).await })
            .map_err(|_| TestCaseError::fail(format!("no snapshot in {STUCK:?}")))?;
        let bytes = answer.map_err(|e| TestCaseError::fail(format!("snapshot refused: {e}")))?;
        let snap: Snapshot =
            protocol::decode(&bytes).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let finite = snap
            .x
            .iter()
            .chain(&snap.v)
            .flatten()
            .all(|c| c.is_finite());
        prop_assert!(finite, "a non-finite state: {:?} {:?}", snap.x, snap.v);
        Ok(snap)
    }

    fn events(&mut self) -> Vec<Event> {
        let mut out = Vec::new();
        while let Ok(event) = self.events.try_recv() {
            out.push(event);
        }
        out
    }

    fn pause(&self) -> Result<(), TestCaseError> {
        let paused = self.ask(Command::Control(ControlCmd::Pause {}), "pause")?;
        prop_assert!(paused.is_ok(), "pause refused: {:?}", paused);
        Ok(())
    }

    fn stop(mut self) -> Result<(), TestCaseError> {
        let _ = self.requests.send(Request {
            command: Command::Shutdown,
            key: String::new(),
            reply: None,
        });
        let joined = self.thread.take().map(|t| t.join());
        prop_assert!(
            !matches!(joined, Some(Err(_))),
            "the stepping thread panicked"
        );
        Ok(())
    }
}

struct Tally {
    payloads: AtomicU64,
    undecodable: AtomicU64,
    refused: AtomicU64,
    read: AtomicU64,
    applied: AtomicU64,
    blowups: AtomicU64,
    steps_after: AtomicU64,
}

static TALLY: Tally = Tally {
    payloads: AtomicU64::new(0),
    undecodable: AtomicU64::new(0),
    refused: AtomicU64::new(0),
    read: AtomicU64::new(0),
    applied: AtomicU64::new(0),
    blowups: AtomicU64::new(0),
    steps_after: AtomicU64::new(0),
};

fn decode_command(kind: Kind, bytes: &[u8], limit: usize) -> Result<Command, protocol::Error> {
    Ok(match kind {
        Kind::Force => Command::Force(protocol::decode_bounded(bytes, limit)?),
        Kind::Param => Command::Param(protocol::decode_bounded(bytes, limit)?),
        Kind::Control => Command::Control(protocol::decode_bounded(bytes, limit)?),
    })
}

/// One payload through the decoder and, if it decodes, through the stepping thread.
fn apply_one(lp: &mut Loop, kind: Kind, bytes: &[u8]) -> Result<(), TestCaseError> {
    count(&TALLY.payloads);
    let limit = Settings::default().commands.max_payload_bytes;
    let command = match decode_command(kind, bytes, limit) {
        Ok(command) => command,
        Err(e) => {
            prop_assert_eq!(e.code, Code::BadRequest);
            count(&TALLY.undecodable);
            return Ok(());
        }
    };
    let shown = format!("{command:?}");
    let before = lp.snapshot()?;
    lp.events();
    let key = lp.key(kind).to_string();
    // A command that can leave the loop running is followed by a pause at once, without
    // waiting on the clock; any other must be answered (a refusal included) within STUCK.
    let runs = matches!(
        &command,
        Command::Control(
            ControlCmd::Resume {} | ControlCmd::RunUntil { .. } | ControlCmd::Step { .. }
        )
    );
    let outcome = lp.send(command, &key, if runs { Duration::ZERO } else { STUCK })?;
    let answer = match outcome {
        Outcome::Answered(result) => Some(result),
        Outcome::Running(rx) if runs => {
            // Pause it: the pause applies after it, in order, and its own answer must come
            // (done, interrupted, or refused: a refusal has its `rejected` event).
            lp.pause()?;
            match lp.wait(rx, &shown)? {
                Ok(_) => None,
                Err(e) => Some(Err(e)),
            }
        }
        Outcome::Running(_) => {
            return Err(TestCaseError::fail(format!(
                "no answer to {shown} in {STUCK:?}"
            )))
        }
    };
    let events = lp.events();
    let refused = match &answer {
        Some(Err(e)) => events
            .iter()
            .any(|ev| ev.kind == EventKind::Rejected && ev.key.as_deref() == Some(&key))
            .then_some(e),
        _ => None,
    };
    if let Some(e) = refused {
        count(&TALLY.refused);
        prop_assert!(!e.message.is_empty());
        let after = lp.snapshot()?;
        prop_assert_eq!(&after, &before, "refused ({}) but changed: {}", e, shown);
        return Ok(());
    }
    if events.is_empty() && matches!(answer, Some(Ok(_))) {
        // A read (param get): nothing may change.
        count(&TALLY.read);
        let after = lp.snapshot()?;
        prop_assert_eq!(&after, &before, "a read changed the run: {}", shown);
        return Ok(());
    }
    count(&TALLY.applied);
    // Accepted: it still steps, or says why not.
    lp.pause()?;
    let paused = lp.snapshot()?;
    lp.events();
    let stepped = lp.ask(Command::Control(ControlCmd::Step { n: 3 }), "step 3")?;
    let after = lp.snapshot()?;
    match stepped {
        Ok(_) => {
            count(&TALLY.steps_after);
            prop_assert_eq!(after.tick, paused.tick + 3, "after {}", shown);
        }
        Err(e) => {
            count(&TALLY.blowups);
            prop_assert_eq!(e.code, Code::Blowup, "{} after {}", e, shown);
            let blowup = lp
                .events()
                .into_iter()
                .any(|ev| ev.kind == EventKind::Blowup);
            prop_assert!(
                blowup,
                "a failed step without a blowup event: {} after {}",
                e,
                shown
            );
        }
    }
    let info = particled::daemon::stepper::sync::lock(&lp.shared.info).clone();
    let info: Result<protocol::Info, _> = protocol::decode(&info);
    prop_assert!(info.is_ok(), "{:?}", info.err());
    Ok(())
}

#[test]
fn decoded_commands_through_the_stepping_thread_never_hurt_it() {
    let scenes = [scene("particle_on_line.toml"), scene("chain.toml")];
    let config = ProptestConfig {
        cases: 2_000,
        failure_persistence: None,
        ..ProptestConfig::default()
    };
    let mut runner = TestRunner::new(config);
    let strategy = (
        0..scenes.len(),
        proptest::collection::vec(
            proptest::sample::select(KINDS.to_vec()).prop_flat_map(|k| (Just(k), payload(k))),
            1..10,
        ),
    );
    let result = runner.run(&strategy, |(which, payloads)| {
        let mut lp = Loop::start(&scenes[which]);
        for (kind, bytes) in &payloads {
            apply_one(&mut lp, *kind, bytes)?;
        }
        lp.stop()
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    let t = &TALLY;
    let n = |c: &AtomicU64| c.load(Ordering::Relaxed);
    eprintln!(
        "apply path: 2000 cases, {} payloads: {} undecodable, {} refused by the stepping thread \
         (state unchanged), {} reads, {} applied ({} stepped on, {} reported a blow-up)",
        n(&t.payloads),
        n(&t.undecodable),
        n(&t.refused),
        n(&t.read),
        n(&t.applied),
        n(&t.steps_after),
        n(&t.blowups),
    );
}
