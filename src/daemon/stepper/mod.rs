//! The stepping thread: owns the simulation, applies queued commands at step boundaries, paces.
//!
//! Nothing else touches the simulation. Commands arrive on a bounded queue and are applied
//! only between steps, at most `max_per_step` at a boundary; each outcome goes out as an
//! [`Event`] and, for a command sent as a query, as the reply. After every step the newest
//! finite state is kept, and handed to the state publisher when a publish is due (a
//! triple buffer, `handover`): the thread never waits on the bus or on an encoder. A
//! snapshot is copied at a boundary when a query waits for one (`snapshots`), and `info` is
//! kept encoded; neither goes through the queue.
//!
//! The loop is here; beside it: the run state (`run`), the application of commands (`commands`,
//! through `apply`, the one mapping from commands to simulation calls, which replay shares), failed
//! and blown-up steps (`failure`), the hand-off to the publishers (`shared`, `handover`,
//! `snapshots`), what the daemon says of itself (`describe`), the bounded queue (`queue`), the
//! release of drags whose client froze (`deadman`), the thread's scheduling class (`priority`) and
//! the locking shared with the bus side (`sync`).

pub mod apply;
mod commands;
mod deadman;
mod describe;
mod failure;
mod handover;
pub mod priority;
mod queue;
mod run;
mod shared;
mod snapshots;
pub mod sync;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio::sync::{mpsc, oneshot};

use crate::daemon::clock::{Pacer, QuantileWindow, RtfMeter, StepStart, SystemClock};
use crate::daemon::intake::drags::Drags;
use crate::daemon::record::Recorder;
use crate::protocol::{
    CgStats, Code, ConstraintStats, ControlCmd, Error, Event, EventKind, ForceCmd, KeySpace,
    NewtonStats, ParamCmd,
};
use crate::sim::guard::{Blowup, Guard};
use crate::sim::Simulation;
use apply::RecordedCommand;
pub use handover::{Frame, Handover, Inbox, Outbox, StateView};
pub use queue::{Admission, Lane};
use run::RunState;
use shared::energy;
pub use shared::{Board, Latest, Shared};
use snapshots::SnapshotWriter;
pub use snapshots::{SnapshotDesk, Ticket};
use sync::lock;

/// Where a query's answer goes: the encoded reply, or the error for `reply_err`.
pub type Reply = oneshot::Sender<Result<Vec<u8>, Error>>;

/// What the bus asks of the stepping thread.
#[derive(Debug)]
pub enum Command {
    Force(ForceCmd),
    Param(ParamCmd),
    Control(ControlCmd),
    /// A client's liveliness token went away: release its forces.
    Release {
        client: String,
    },
    /// Drag puts for `id`, coalesced on the bus side: apply the newest one waiting for
    /// `ticket` in [`Shared::drags`], if a later command has not superseded it.
    Drag {
        id: String,
        ticket: u64,
    },
    /// Nothing to apply: wakes a paused loop so that it serves a waiting snapshot.
    Wake,
    Shutdown,
    /// Fault injection, for the supervision test: the stepping thread panics with this
    /// message. Only [`crate::daemon::DaemonHandle::inject_panic`] sends it; no payload
    /// from the bus decodes to it.
    #[doc(hidden)]
    Panic(String),
}

/// A command, the key it came on, and (for a query) where the reply goes.
#[derive(Debug)]
pub struct Request {
    pub command: Command,
    pub key: String,
    pub reply: Option<Reply>,
}

/// Samples kept for the step-time and lateness quantiles.
const WINDOW: usize = 1024;

/// How long a paused thread waits for a command before looking at the shutdown flag.
const PAUSED_POLL: Duration = Duration::from_millis(20);

/// The loop's configuration.
#[derive(Debug, Clone)]
pub struct StepperOptions {
    pub name: String,
    pub keys: KeySpace,
    pub rtf: f64,
    pub spin_margin: Duration,
    /// Stalls shorter than this are caught up (see [`Pacer::with_catch_up`]).
    pub catch_up: Duration,
    pub max_per_step: usize,
    /// Start paused instead of running.
    pub paused: bool,
    /// What to do about blow-ups.
    pub guard: crate::daemon::config::GuardSettings,
    /// The queue's lanes: the bus side takes a place before it sends, the loop gives it
    /// back as it receives.
    pub admission: Arc<Admission>,
    /// The Zenoh session id `info` shows, if there is a session.
    pub session: Option<String>,
    /// Refuse a force tagged with a client whose token is not alive ([`Shared::clients`]);
    /// off where there is no bus to see tokens on.
    pub check_clients: bool,
}

/// The stepping loop and everything it owns.
pub struct Stepper {
    sim: Simulation,
    opts: StepperOptions,
    rx: Receiver<Request>,
    shared: Arc<Shared>,
    events: mpsc::UnboundedSender<Event>,
    pacer: Pacer,
    rtf_target: f64,
    state: RunState,
    /// A `Shutdown` came, or every sender is gone: the loop ends at the next boundary.
    stop: bool,
    guard: Guard,
    /// A command changed the energy: take a new reference before the next step.
    rebase: bool,
    /// dt halvings the `halve_dt` policy has made.
    halvings: u32,
    /// Where applied commands and states are recorded, if anywhere.
    recorder: Option<Recorder>,
    /// A drag request held over to the next boundary: its id was already dragged at this one.
    carry: Option<Request>,
    /// The ids dragged at the current boundary: the first `n_dragged` slots.
    dragged: Vec<String>,
    n_dragged: usize,
    /// The last good state, and the stepping thread's side of the hand-over.
    outbox: Outbox,
    /// Drags with `ttl_ms`, due for release unless renewed.
    deadlines: deadman::Deadlines,
    /// What `info` shows changed since the cache was last encoded: it is encoded again once
    /// at the end of the boundary (or before the reply to an acknowledged change), so that a
    /// flood of parameter puts costs one encoding a step, not one a command.
    info_stale: bool,
    /// The stepping thread's side of the snapshot desk ([`Shared::snapshots`]).
    snapshots: SnapshotWriter,
    /// Events and replies of the current boundary, sent once its state is handed over.
    held_events: Vec<Held>,
    held_replies: Vec<(Reply, Result<Vec<u8>, Error>)>,
}

impl Stepper {
    /// Builds the loop; fails if `dt / rtf` cannot be paced.
    pub fn new(
        sim: Simulation,
        opts: StepperOptions,
        rx: Receiver<Request>,
        events: mpsc::UnboundedSender<Event>,
    ) -> Result<(Stepper, Arc<Shared>), crate::daemon::clock::ClockError> {
        let pacer = Pacer::new(sim.dt(), opts.rtf, opts.spin_margin)?.with_catch_up(opts.catch_up);
        let n = sim.system.len();
        let frame = Latest {
            tick: sim.tick(),
            t: sim.time(),
        };
        let board = Board {
            step_us: QuantileWindow::new(WINDOW),
            late_us: QuantileWindow::new(WINDOW),
            rtf: RtfMeter::new(Duration::from_secs(1)),
            missed: 0,
            reanchored: 0,
            tick: sim.tick(),
            t: sim.time(),
            paused: opts.paused,
            integrator: sim.method(),
            dt: sim.dt(),
            rtf_target: opts.rtf,
            deriv_evals: 0,
            cg: None,
            newton: None,
            constraints: None,
            unconverged: 0,
            energy: energy(&sim),
            particles: n as u32,
        };
        let (desk, snapshots) = SnapshotDesk::new();
        let shared = Arc::new(Shared {
            frame: Mutex::new(frame),
            states: Handover::new(n),
            board: Mutex::new(board),
            energy_wanted: AtomicBool::new(false),
            drags: Drags::default(),
            info: Mutex::new(Vec::new()),
            clients: Mutex::new(Default::default()),
            states_published: AtomicU64::new(0),
            states_skipped: AtomicU64::new(0),
            snapshots: desk,
        });
        let guard = Guard::new(&sim, opts.guard.energy_factor);
        let mut stepper = Stepper {
            guard,
            rebase: false,
            halvings: 0,
            recorder: None,
            rtf_target: opts.rtf,
            state: if opts.paused {
                RunState::Paused
            } else {
                RunState::Running
            },
            sim,
            opts,
            rx,
            shared: shared.clone(),
            events,
            pacer,
            stop: false,
            carry: None,
            dragged: Vec::new(),
            n_dragged: 0,
            outbox: Outbox::new(n),
            deadlines: deadman::Deadlines::default(),
            info_stale: false,
            snapshots,
            held_events: Vec::new(),
            held_replies: Vec::new(),
        };
        stepper.publish_frame(Instant::now());
        stepper.refresh_info();
        Ok((stepper, shared))
    }

    /// Records every applied command and the states (every K ticks, from this one on).
    pub fn with_recorder(mut self, mut recorder: Recorder) -> Self {
        recorder.state_of(&self.sim);
        self.recorder = Some(recorder);
        self
    }

    /// Records a command if a recorder runs; the command is built only then.
    fn record(&mut self, command: impl FnOnce() -> RecordedCommand) {
        if let Some(r) = &mut self.recorder {
            r.command(self.sim.tick(), self.sim.time(), command());
        }
    }

    /// Runs until a `Shutdown` command arrives or every sender is gone.
    pub fn run(mut self) {
        while !self.stop {
            if matches!(self.state, RunState::Paused) {
                self.offer_paused();
                self.send_events();
                self.serve_snapshot();
                if self.carry.is_some() {
                    self.drain();
                }
                match self.rx.recv_timeout(PAUSED_POLL) {
                    Ok(request) => {
                        self.opts.admission.release(Lane::of(&request.command));
                        self.handle(request);
                        self.drain();
                    }
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => break,
                }
                self.expire_drags();
                self.serve_energy();
                self.pacer.restart();
                if !matches!(self.state, RunState::Paused) {
                    // Resumed or stepping: what this boundary did goes out now, not after
                    // the first step.
                    self.offer_paused();
                    self.send_events();
                }
                continue;
            }
            // `step n` runs back to back; running follows the schedule.
            let start = if matches!(self.state, RunState::Stepping { .. }) {
                None
            } else {
                Some(self.pacer.wait(&SystemClock))
            };
            self.drain();
            self.expire_drags();
            if self.stop || matches!(self.state, RunState::Paused) {
                if start.is_some() {
                    self.pacer.took_no_step();
                }
                self.send_events();
                continue;
            }
            self.step_once(start);
            self.send_events();
            self.serve_snapshot();
        }
        self.send_events();
        // Anything still waiting learns that the daemon stopped.
        let stopped = || Error::new(Code::Internal, "the daemon is shutting down");
        if let Some(run) = std::mem::replace(&mut self.state, RunState::Paused).into_run() {
            reply_now(run.reply, Err(stopped()));
        }
        for request in self.carry.take().into_iter().chain(self.rx.try_iter()) {
            reply_now(request.reply, Err(stopped()));
        }
        if let Some(mut recorder) = self.recorder.take() {
            recorder.final_state_of(&self.sim);
            match recorder.finish() {
                Ok(stats) => tracing::info!("recording closed: {stats:?}"),
                Err(e) => tracing::error!("recording not closed cleanly: {e}"),
            }
        }
    }

    /// Applies up to `max_per_step` queued commands, and at most one drag per force id: a
    /// second drag request for an id already dragged at this boundary waits for the next one
    /// (by then it carries the newest target), so a mouse stream costs one application and one
    /// `applied` event per step however fast it arrives.
    ///
    /// While a control command or a snapshot waits, everything ahead of it is applied at this
    /// boundary, past `max_per_step` and the one-drag-per-id rule, so that run control takes
    /// effect, and a snapshot is answered, at the next boundary and still in arrival order.
    fn drain(&mut self) {
        self.n_dragged = 0;
        let mut applied = 0;
        loop {
            let admission = &self.opts.admission;
            let urgent = admission.control_waiting()
                || self
                    .shared
                    .snapshots
                    .waits_for_commands(admission.handled());
            if applied >= self.opts.max_per_step && !urgent {
                break;
            }
            let request = match self.carry.take() {
                Some(request) => request,
                None => match self.receive() {
                    Ok(request) => request,
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => {
                        self.stop = true;
                        break;
                    }
                },
            };
            applied += 1;
            if let Command::Drag { id, .. } = &request.command {
                // While paused no step follows to coalesce for: apply it now, in order.
                let stepping = !matches!(self.state, RunState::Paused);
                if stepping && !urgent && self.dragged[..self.n_dragged].iter().any(|d| d == id) {
                    self.carry = Some(request);
                    break;
                }
                // Reuse the slots' strings: no allocation once an id has been seen.
                match self.dragged.get_mut(self.n_dragged) {
                    Some(slot) => slot.clone_from(id),
                    None => self.dragged.push(id.clone()),
                }
                self.n_dragged += 1;
            }
            self.handle(request);
            if self.stop {
                break;
            }
        }
        self.flush_info();
    }

    /// Copies the run for the snapshot desk if a query waits for it.
    fn serve_snapshot(&mut self) {
        let paused = matches!(self.state, RunState::Paused);
        if self.snapshots.wanted(&self.shared.snapshots, paused) {
            // Copied here, encoded by the query it answers, off this thread.
            let snapshot = self.snapshot();
            let handled = self.opts.admission.handled();
            self.snapshots.publish(handled, snapshot);
        }
    }

    /// Encodes `info` again if what it shows changed.
    pub(super) fn flush_info(&mut self) {
        if std::mem::take(&mut self.info_stale) {
            self.refresh_info();
        }
    }

    /// The next request, its place in its lane given back.
    fn receive(&mut self) -> Result<Request, TryRecvError> {
        let request = self.rx.try_recv()?;
        self.opts.admission.release(Lane::of(&request.command));
        Ok(request)
    }

    /// Takes one step: `start` is where the pacer put it, `None` when nothing paces it.
    fn step_once(&mut self, start: Option<StepStart>) {
        self.snapshots.touch(&self.shared.snapshots);
        if std::mem::take(&mut self.rebase) {
            self.guard.rebase(&self.sim);
        }
        self.guard.before_step(&self.sim);
        let started = Instant::now();
        let result = self.sim.step();
        let took = started.elapsed();
        match result {
            Ok(report) => {
                if let Err(blowup) = self.guard.check(&self.sim, self.sim.dt()) {
                    self.blow_up(blowup);
                    return;
                }
                // Placed on the pacer's schedule, not by the clock: see `handover`. A
                // re-anchored schedule starts again at this step.
                let scheduled = start.map_or_else(Instant::now, |s| {
                    if s.reanchored {
                        s.at
                    } else {
                        s.at - s.late
                    }
                });
                if !self.publish_frame(scheduled) {
                    self.blow_up(Blowup::NonFinite {
                        tick: self.sim.tick(),
                    });
                    return;
                }
                // The energy goes on the board with the tick it belongs to: when the stats
                // publisher asked for it, and at the step a `step n` or `run_until` stops at.
                let wanted = self.shared.energy_wanted.swap(false, Ordering::Relaxed)
                    || self.state.stops_after(&self.sim);
                let e = wanted.then(|| energy(&self.sim));
                let mut board = lock(&self.shared.board);
                if let Some(e) = e {
                    board.energy = e;
                }
                board.step_us.record_micros(took);
                if let Some(start) = start {
                    board.late_us.record_micros(start.late);
                }
                board.missed = self.pacer.missed();
                board.reanchored = self.pacer.reanchored();
                board.rtf.record(Instant::now(), self.sim.time());
                board.tick = self.sim.tick();
                board.t = self.sim.time();
                board.deriv_evals = report.deriv_evals as u64;
                let implicit = self.sim.method().is_implicit();
                board.cg = implicit.then_some(CgStats {
                    iters: report.cg_iters,
                    residual: report.cg_residual,
                });
                board.unconverged += u64::from(!report.converged);
                let constraints = self.sim.system.constraints();
                if !constraints.is_empty() {
                    let degraded = board.constraints.map_or(0, |c| c.degraded);
                    board.constraints = Some(ConstraintStats {
                        force: constraints.force_norm(),
                        iters: report.constraint_iters,
                        residual: report.constraint_residual,
                        degraded: degraded + u64::from(report.constraint_degraded),
                        drift: report.drift.max,
                        drift_unprojected: report.drift.unprojected,
                        projection_passes: report.drift.passes,
                    });
                }
                board.newton = implicit.then_some(NewtonStats {
                    iters: report.newton_iters,
                    backtracks: report.line_search_backtracks,
                    converged: report.converged,
                    residual: report.newton_residual,
                    unconverged: board.unconverged,
                });
            }
            Err(e) => {
                if let Some(r) = &mut self.recorder {
                    r.step_failed(self.sim.tick(), self.sim.time(), &e.to_string());
                }
                self.fail(e.to_string());
                return;
            }
        }
        self.after_step();
    }

    fn event<C: Serialize>(&self, kind: EventKind, key: &str, cmd: &C) -> Event {
        Event::new(self.sim.tick(), self.sim.time(), kind)
            .with_key(key)
            .with_cmd(cmd)
    }

    /// Publishes an event, once the boundary's state is handed over ([`Stepper::send_events`]):
    /// waking the events publisher before would put its thread in the way of the step whose
    /// state carries the command's effect. The events queue has no bound, so the stepping
    /// thread neither waits on the bus nor drops an outcome: what it holds is bounded by the
    /// commands applied (at most the queue's capacity at a boundary), and its publisher sends
    /// with blocking congestion control.
    fn emit(&mut self, event: Event) {
        self.held_events.push(Held::Event(event));
    }

    /// Holds a query's answer, to go with its event ([`Stepper::emit`]): it is sent
    /// ([`reply_now`]) after the boundary's state is handed over, and after the events, so
    /// that whoever has the reply can find the event.
    fn hold_reply(&mut self, to: Option<Reply>, result: Result<Vec<u8>, Error>) {
        if let Some(to) = to {
            self.held_replies.push((to, result));
        }
    }

    /// Sends the events of this boundary to their publisher (it refuses only once the
    /// daemon is shutting down), then the replies.
    fn send_events(&mut self) {
        for held in self.held_events.drain(..) {
            if self.events.send(held.into_event()).is_err() {
                tracing::debug!("an event after the events publisher stopped");
            }
        }
        for (to, result) in self.held_replies.drain(..) {
            reply_now(Some(to), result);
        }
    }
}

/// A stepping thread that ends mid-boundary (a panic) still publishes the events of the
/// commands it applied; their replies learn that it stopped.
impl Drop for Stepper {
    fn drop(&mut self) {
        for held in self.held_events.drain(..) {
            let _ = self.events.send(held.into_event());
        }
    }
}

/// An event of the current boundary, held until its state is handed over. The `applied`
/// event of a force put is built only then: turning its command into the event's document
/// is most of what a force costs the boundary, and none of it need come before the step.
enum Held {
    Event(Event),
    AppliedForce {
        tick: u64,
        t: f64,
        key: String,
        cmd: ForceCmd,
    },
}

impl Held {
    fn into_event(self) -> Event {
        match self {
            Held::Event(event) => event,
            Held::AppliedForce { tick, t, key, cmd } => Event::new(tick, t, EventKind::Applied)
                .with_key(key)
                .with_cmd(&cmd),
        }
    }
}

/// Sends a query's answer at once (a held one, or one for a query that will never be applied).
fn reply_now(to: Option<Reply>, result: Result<Vec<u8>, Error>) {
    if let Some(to) = to {
        // The asker may have given up (timed out); nothing to do then.
        let _ = to.send(result);
    }
}
