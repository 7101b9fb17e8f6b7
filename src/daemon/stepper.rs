//! The stepping thread: owns the simulation, applies queued commands at step boundaries, paces.
//!
//! Nothing else touches the simulation. Commands arrive on a bounded queue and are applied
//! only between steps, at most `max_per_step` at a boundary; each outcome goes out as an
//! [`Event`] and, for a command sent as a query, as the reply. After every step the newest
//! state is copied into a latest-value slot ([`Shared::frame`]) that the publishers read at
//! their own rate: the thread never waits on the bus.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio::sync::{mpsc, oneshot};

use super::apply::{self, param_error, to_value, RecordedCommand};
use super::clock::{Pacer, QuantileWindow, RtfMeter, SystemClock};
use super::config::BlowupPolicy;
use super::drags::Drags;
use super::protocol::{
    self, Cg, Code, ControlCmd, Energy, Error, Event, EventKind, ForceCmd, Info, KeySpace, Newton,
    ParamCmd, ParamInfo, ParamKind, Snapshot, Stats, Vec3, WireValue, PROTOCOL_VERSION,
};
use super::record::Recorder;
use super::sync::lock;
use crate::sim::force::UserForceKind;
use crate::sim::guard::{Blowup, Guard};
use crate::sim::params::{Kind, Param, Value};
use crate::sim::{Method, Simulation};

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
    Info,
    Snapshot,
    Shutdown,
}

/// A command, the key it came on, and (for a query) where the reply goes.
#[derive(Debug)]
pub struct Request {
    pub command: Command,
    pub key: String,
    pub reply: Option<Reply>,
}

/// The newest state, copied in after every step.
#[derive(Debug, Default)]
pub struct Frame {
    /// Bumped on every change, so a publisher can skip a state it already sent.
    pub version: u64,
    pub tick: u64,
    pub t: f64,
    pub x: Vec<Vec3>,
    pub v: Vec<Vec3>,
}

/// A `State` message borrowed from a [`Frame`], encoded without copying the arrays.
#[derive(Serialize)]
pub struct StateView<'a> {
    pub tick: u64,
    pub t: f64,
    pub x: &'a [Vec3],
    #[serde(skip_serializing_if = "Option::is_none")]
    pub v: Option<&'a [Vec3]>,
}

impl Frame {
    pub fn view(&self, velocities: bool) -> StateView<'_> {
        StateView {
            tick: self.tick,
            t: self.t,
            x: &self.x,
            v: velocities.then_some(&self.v[..]),
        }
    }
}

/// What the stats publisher reads: timing windows and the latest figures.
#[derive(Debug)]
pub struct Board {
    pub step_us: QuantileWindow,
    pub late_us: QuantileWindow,
    pub rtf: RtfMeter,
    pub missed: u64,
    pub tick: u64,
    pub t: f64,
    pub paused: bool,
    pub integrator: Method,
    pub dt: f64,
    pub rtf_target: f64,
    pub deriv_evals: u64,
    pub cg: Option<Cg>,
    pub newton: Option<Newton>,
    /// Implicit steps that ended unconverged since the start.
    pub unconverged: u64,
    pub energy: Energy,
    pub particles: u32,
}

impl Board {
    /// The `Stats` message of this moment.
    pub fn stats(&mut self) -> Stats {
        Stats {
            tick: self.tick,
            t: self.t,
            paused: self.paused,
            integrator: self.integrator.name().to_string(),
            dt: self.dt,
            rtf_target: self.rtf_target,
            rtf: if self.paused {
                0.0
            } else {
                self.rtf.rtf().unwrap_or(0.0)
            },
            step_us: self.step_us.summary(),
            late_us: self.late_us.summary(),
            missed: self.missed,
            deriv_evals: self.deriv_evals,
            cg: self.cg,
            newton: self.newton,
            energy: self.energy,
            particles: self.particles,
        }
    }
}

/// State shared between the stepping thread and the publishers.
#[derive(Debug)]
pub struct Shared {
    pub frame: Mutex<Frame>,
    pub board: Mutex<Board>,
    /// Set by the stats publisher; the stepping thread then computes the energy once.
    pub energy_wanted: AtomicBool,
    /// Signalled after every new frame, so the state publisher sends it without polling.
    pub frame_ready: tokio::sync::Notify,
    /// Drag puts waiting in the queue, newest target per id.
    pub drags: Drags,
}

/// Samples kept for the step-time and lateness quantiles.
const WINDOW: usize = 1024;

/// How long a paused thread waits for a command before looking at the shutdown flag.
const PAUSED_POLL: Duration = Duration::from_millis(20);

/// A run of `step n` in progress.
#[derive(Debug)]
struct Stepping {
    remaining: u64,
    reply: Option<Reply>,
    key: String,
    cmd: ControlCmd,
}

/// A `run_until` in progress.
#[derive(Debug)]
struct Until {
    t: f64,
    reply: Option<Reply>,
    key: String,
    cmd: ControlCmd,
}

/// The loop's configuration.
#[derive(Debug, Clone)]
pub struct StepperOptions {
    pub name: String,
    pub keys: KeySpace,
    pub rtf: f64,
    pub spin_margin: Duration,
    pub max_per_step: usize,
    /// Start paused instead of running.
    pub paused: bool,
    /// What to do about blow-ups.
    pub guard: super::config::Guard,
}

/// The stepping loop and everything it owns.
pub struct Stepper {
    sim: Simulation,
    opts: StepperOptions,
    rx: Receiver<Request>,
    shared: Arc<Shared>,
    events: mpsc::Sender<Event>,
    pacer: Pacer,
    rtf_target: f64,
    paused: bool,
    stepping: Option<Stepping>,
    until: Option<Until>,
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
}

impl Stepper {
    /// Builds the loop; fails if `dt / rtf` cannot be paced.
    pub fn new(
        sim: Simulation,
        opts: StepperOptions,
        rx: Receiver<Request>,
        events: mpsc::Sender<Event>,
    ) -> Result<(Stepper, Arc<Shared>), super::clock::ClockError> {
        let pacer = Pacer::new(sim.dt(), opts.rtf, opts.spin_margin)?;
        let n = sim.system.len();
        let frame = Frame {
            version: 0,
            tick: sim.tick(),
            t: sim.time(),
            x: vec![[0.0; 3]; n],
            v: vec![[0.0; 3]; n],
        };
        let board = Board {
            step_us: QuantileWindow::new(WINDOW),
            late_us: QuantileWindow::new(WINDOW),
            rtf: RtfMeter::new(Duration::from_secs(1)),
            missed: 0,
            tick: sim.tick(),
            t: sim.time(),
            paused: opts.paused,
            integrator: sim.method(),
            dt: sim.dt(),
            rtf_target: opts.rtf,
            deriv_evals: 0,
            cg: None,
            newton: None,
            unconverged: 0,
            energy: energy(&sim),
            particles: n as u32,
        };
        let shared = Arc::new(Shared {
            frame: Mutex::new(frame),
            board: Mutex::new(board),
            energy_wanted: AtomicBool::new(false),
            frame_ready: tokio::sync::Notify::new(),
            drags: Drags::default(),
        });
        let guard = Guard::new(&sim, opts.guard.energy_factor);
        let mut stepper = Stepper {
            guard,
            rebase: false,
            halvings: 0,
            recorder: None,
            rtf_target: opts.rtf,
            paused: opts.paused,
            sim,
            opts,
            rx,
            shared: shared.clone(),
            events,
            pacer,
            stepping: None,
            until: None,
            stop: false,
            carry: None,
            dragged: Vec::new(),
            n_dragged: 0,
        };
        stepper.publish_frame();
        Ok((stepper, shared))
    }

    /// Records every applied command and the states (every K ticks, from this one on).
    pub fn with_recorder(mut self, mut recorder: Recorder) -> Self {
        recorder.state_of(&self.sim);
        self.recorder = Some(recorder);
        self
    }

    fn record(&mut self, command: RecordedCommand) {
        if let Some(r) = &mut self.recorder {
            r.command(self.sim.tick(), self.sim.time(), command);
        }
    }

    /// Runs until a `Shutdown` command arrives or every sender is gone.
    pub fn run(mut self) {
        while !self.stop {
            if self.paused && self.stepping.is_none() {
                if self.carry.is_some() {
                    self.drain();
                }
                match self.rx.recv_timeout(PAUSED_POLL) {
                    Ok(request) => {
                        self.handle(request);
                        self.drain();
                    }
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => break,
                }
                self.serve_energy();
                self.pacer.restart();
                continue;
            }
            // `step n` runs back to back; running follows the schedule.
            let start = if self.stepping.is_some() {
                None
            } else {
                Some(self.pacer.wait(&SystemClock))
            };
            self.drain();
            if self.stop || (self.paused && self.stepping.is_none()) {
                continue;
            }
            self.step_once(start.map(|s| s.late));
        }
        // Anything still waiting learns that the daemon stopped.
        let stopped = || Error::new(Code::Internal, "the daemon is shutting down");
        if let Some(s) = self.stepping.take() {
            reply(s.reply, Err(stopped()));
        }
        if let Some(u) = self.until.take() {
            reply(u.reply, Err(stopped()));
        }
        for request in self.carry.take().into_iter().chain(self.rx.try_iter()) {
            reply(request.reply, Err(stopped()));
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
    fn drain(&mut self) {
        self.n_dragged = 0;
        for _ in 0..self.opts.max_per_step {
            let request = match self.carry.take() {
                Some(request) => request,
                None => match self.rx.try_recv() {
                    Ok(request) => request,
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => {
                        self.stop = true;
                        break;
                    }
                },
            };
            if let Command::Drag { id, .. } = &request.command {
                // While paused no step follows to coalesce for: apply it now, in order.
                let stepping = !self.paused || self.stepping.is_some();
                if stepping && self.dragged[..self.n_dragged].iter().any(|d| d == id) {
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
    }

    fn step_once(&mut self, late: Option<Duration>) {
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
                if !self.publish_frame() {
                    self.blow_up(Blowup::NonFinite {
                        tick: self.sim.tick(),
                    });
                    return;
                }
                let mut board = lock(&self.shared.board);
                board.step_us.record_micros(took);
                if let Some(late) = late {
                    board.late_us.record_micros(late);
                }
                board.missed = self.pacer.missed();
                board.rtf.record(Instant::now(), self.sim.time());
                board.tick = self.sim.tick();
                board.t = self.sim.time();
                board.deriv_evals = report.deriv_evals as u64;
                let implicit = self.sim.method().is_implicit();
                board.cg = implicit.then_some(Cg {
                    iters: report.cg_iters,
                    residual: report.cg_residual,
                });
                board.unconverged += u64::from(!report.converged);
                board.newton = implicit.then_some(Newton {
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
        self.serve_energy();
        self.after_step();
    }

    /// Finishes `step n` and `run_until` when their time comes.
    fn after_step(&mut self) {
        if let Some(s) = &mut self.stepping {
            s.remaining -= 1;
            if s.remaining == 0 {
                let s = self.stepping.take().expect("checked above");
                // Whoever sent the step as a put learns here that the steps are done.
                let done = self
                    .event(EventKind::Paused, &s.key, &s.cmd)
                    .with_reason("step finished");
                self.emit(done);
                let event = self.event(EventKind::Applied, &s.key, &s.cmd);
                reply(s.reply, Ok(protocol::encode(&event)));
            }
        }
        if self.until_reached() {
            self.finish_until();
        }
    }

    /// Whether a `run_until` is at the first tick at or past its time, allowing for the
    /// rounding of t += dt.
    fn until_reached(&self) -> bool {
        self.until
            .as_ref()
            .is_some_and(|u| self.sim.time() >= u.t - 1e-9 * self.sim.dt())
    }

    /// Pauses at the end of a `run_until` and answers it.
    fn finish_until(&mut self) {
        if let Some(u) = self.until.take() {
            self.set_paused(true);
            let event = self
                .event(EventKind::Paused, &u.key, &u.cmd)
                .with_reason("run_until reached its time");
            self.emit(event.clone());
            reply(u.reply, Ok(protocol::encode(&event)));
        }
    }

    /// A step that failed or blew up: the state stays at the last good step, the loop pauses.
    fn fail(&mut self, reason: String) {
        let event = Event::new(self.sim.tick(), self.sim.time(), EventKind::Blowup)
            .with_reason(reason.clone())
            .with_detail("integrator", self.sim.method().name())
            .with_detail("dt", self.sim.dt())
            .with_detail("action", "paused");
        self.emit(event);
        self.stop_runs(&reason);
    }

    /// Pauses, and answers a `step` or `run_until` in progress with the failure.
    fn stop_runs(&mut self, reason: &str) {
        self.set_paused(true);
        let failed = || Error::new(Code::Internal, format!("step failed: {reason}"));
        if let Some(s) = self.stepping.take() {
            reply(s.reply, Err(failed()));
        }
        if let Some(u) = self.until.take() {
            reply(u.reply, Err(failed()));
        }
    }

    /// A blow-up: back to the last good state, then pause or (policy `halve_dt`) halve dt
    /// and go on. The event carries what a user needs to see why.
    fn blow_up(&mut self, blowup: Blowup) {
        let history: Vec<[f64; 2]> = self
            .guard
            .history()
            .into_iter()
            .map(|(tick, e)| [tick as f64, e])
            .collect();
        self.roll_back();
        if let Some(r) = &mut self.recorder {
            r.rolled_back(self.sim.tick(), self.sim.time(), &blowup.to_string());
        }
        let params: BTreeMap<String, WireValue> = self
            .sim
            .params()
            .iter()
            .filter(|p| p.kind == Kind::Float && p.name.contains('.'))
            .filter(|p| !p.name.starts_with("integrator."))
            .map(|p| (p.name.clone(), to_wire(&p.value)))
            .collect();
        let failed_dt = self.sim.dt();
        let mut event = Event::new(self.sim.tick(), self.sim.time(), EventKind::Blowup)
            .with_reason(blowup.to_string())
            .with_detail("integrator", self.sim.method().name())
            .with_detail("dt", failed_dt)
            .with_detail("rolled_back_to", self.sim.tick())
            .with_detail("params", serde_json::to_value(&params).unwrap_or_default())
            .with_detail(
                "energy_history",
                serde_json::to_value(&history).unwrap_or_default(),
            );
        self.guard.rebase(&self.sim);
        let policy = &self.opts.guard;
        if policy.policy == BlowupPolicy::HalveDt && self.halvings < policy.max_halvings {
            let dt = failed_dt / 2.0;
            let paced = Pacer::new(dt, self.rtf_target, self.opts.spin_margin).is_ok();
            if paced && self.sim.set_dt(dt).is_ok() {
                self.halvings += 1;
                self.record(RecordedCommand::Param(ParamCmd::Set {
                    values: [("dt".to_string(), WireValue::Float(dt))].into(),
                }));
                let _ = self.pacer.set_rate(dt, self.rtf_target);
                self.refresh_board();
                event = event
                    .with_detail("action", "halved_dt")
                    .with_detail("new_dt", dt);
                self.emit(event);
                return;
            }
        }
        self.emit(event.with_detail("action", "paused"));
        self.stop_runs(&blowup.to_string());
    }

    /// Puts the simulation back to the state in the latest-value slot, which only ever
    /// holds finite states.
    fn roll_back(&mut self) {
        let frame = lock(&self.shared.frame);
        self.sim.restore(frame.tick, frame.t, &frame.x, &frame.v);
    }

    /// Copies the state into the latest-value slot; false (and nothing copied) if it is
    /// not finite, so no NaN is ever published.
    fn publish_frame(&mut self) -> bool {
        let (x, v) = (self.sim.x(), self.sim.v());
        let finite = x
            .iter()
            .chain(v)
            .all(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite());
        if !finite {
            return false;
        }
        let mut frame = lock(&self.shared.frame);
        for (dst, src) in frame.x.iter_mut().zip(x) {
            *dst = [src.x, src.y, src.z];
        }
        for (dst, src) in frame.v.iter_mut().zip(v) {
            *dst = [src.x, src.y, src.z];
        }
        frame.tick = self.sim.tick();
        frame.t = self.sim.time();
        frame.version += 1;
        drop(frame);
        if let Some(r) = &mut self.recorder {
            r.state_of(&self.sim);
        }
        self.shared.frame_ready.notify_one();
        true
    }

    /// Computes the energy if the stats publisher asked for it.
    fn serve_energy(&mut self) {
        if self.shared.energy_wanted.swap(false, Ordering::Relaxed) {
            let e = energy(&self.sim);
            lock(&self.shared.board).energy = e;
        }
    }

    fn set_paused(&mut self, paused: bool) {
        self.paused = paused;
        let mut board = lock(&self.shared.board);
        board.paused = paused;
        board.rtf.clear();
        drop(board);
        self.pacer.restart();
    }

    /// Refreshes what the stats show of the configuration.
    fn refresh_board(&mut self) {
        let mut board = lock(&self.shared.board);
        board.integrator = self.sim.method();
        board.dt = self.sim.dt();
        board.rtf_target = self.rtf_target;
        board.tick = self.sim.tick();
        board.t = self.sim.time();
        board.energy = energy(&self.sim);
    }

    fn event<C: Serialize>(&self, kind: EventKind, key: &str, cmd: &C) -> Event {
        Event::new(self.sim.tick(), self.sim.time(), kind)
            .with_key(key)
            .with_cmd(cmd)
    }

    /// Publishes an event; if the events queue is full the event is dropped (the stepping
    /// thread never waits on the bus) and counted in the log.
    fn emit(&self, event: Event) {
        if self.events.try_send(event).is_err() {
            tracing::warn!("events queue full: an event was dropped");
        }
    }

    fn handle(&mut self, request: Request) {
        let Request {
            command,
            key,
            reply: to,
        } = request;
        // Parameter changes and resets move the energy at once: the guard takes a new
        // reference. (Forces need none: their work is counted as they do it.)
        if matches!(command, Command::Param(_) | Command::Control(_)) {
            self.rebase = true;
            self.halvings = 0;
        }
        match command {
            Command::Force(cmd) => {
                let outcome = self.apply_force(&cmd);
                if outcome.is_ok() {
                    self.record(RecordedCommand::Force(cmd.clone()));
                }
                self.answer(outcome, &key, &cmd, to);
            }
            Command::Drag { id, ticket } => {
                if let Some(cmd) = self.shared.drags.take(&id, ticket) {
                    let outcome = self.apply_force(&cmd);
                    if outcome.is_ok() {
                        self.record(RecordedCommand::Force(cmd.clone()));
                    }
                    self.answer(outcome, &key, &cmd, to);
                }
            }
            Command::Param(cmd) => {
                let outcome = match &cmd {
                    ParamCmd::Set { values } => cmd
                        .validate()
                        .and_then(|()| self.apply_params(values))
                        .map(|_| None),
                    ParamCmd::Get { names } => {
                        if to.is_none() {
                            Err(Error::bad_request(
                                "param get is a query: send it with get, not put",
                            ))
                        } else {
                            self.read_params(names.as_deref()).map(Some)
                        }
                    }
                };
                match outcome {
                    Ok(Some(values)) => reply(to, Ok(protocol::encode(&values))),
                    Ok(None) => {
                        self.record(RecordedCommand::Param(cmd.clone()));
                        self.answer(Ok(()), &key, &cmd, to)
                    }
                    Err(e) => self.answer(Err(e), &key, &cmd, to),
                }
            }
            Command::Control(cmd) => self.apply_control(cmd, key, to),
            Command::Release { client } => {
                self.record(RecordedCommand::Release {
                    client: client.clone(),
                });
                let ids = self.sim.release_client(&client);
                if !ids.is_empty() {
                    let event = Event::new(self.sim.tick(), self.sim.time(), EventKind::Released)
                        .with_reason(format!("client '{client}' went away"))
                        .with_detail("client", client.as_str())
                        .with_detail("ids", ids);
                    self.emit(event);
                }
            }
            Command::Info => reply(to, Ok(protocol::encode(&self.info()))),
            Command::Snapshot => reply(to, Ok(protocol::encode(&self.snapshot()))),
            Command::Shutdown => self.stop = true,
        }
    }

    /// Publishes the outcome of a command and answers its query, if it came as one.
    fn answer<C: Serialize>(
        &mut self,
        outcome: Result<(), Error>,
        key: &str,
        cmd: &C,
        to: Option<Reply>,
    ) {
        match outcome {
            Ok(()) => {
                let event = self.event(EventKind::Applied, key, cmd);
                self.emit(event.clone());
                reply(to, Ok(protocol::encode(&event)));
            }
            Err(e) => self.reject(e, key, cmd, to),
        }
    }

    fn reject<C: Serialize>(&mut self, e: Error, key: &str, cmd: &C, to: Option<Reply>) {
        let event = self
            .event(EventKind::Rejected, key, cmd)
            .with_reason(e.message.clone())
            .with_detail("code", e.code.as_str());
        self.emit(event);
        reply(to, Err(e));
    }

    fn apply_force(&mut self, cmd: &ForceCmd) -> Result<(), Error> {
        apply::apply_force(&mut self.sim, cmd)
    }

    /// Sets parameters together: `rtf` (the loop's) and the simulation's. All are checked
    /// before any is applied.
    fn apply_params(&mut self, values: &BTreeMap<String, WireValue>) -> Result<(), Error> {
        let mut rtf = None;
        let mut sim_values = Vec::with_capacity(values.len());
        for (name, value) in values {
            if name == "rtf" {
                let spec = rtf_param(self.rtf_target);
                rtf = Some(spec.check(&to_value(value)).map_err(param_error)?.as_f64());
            } else {
                sim_values.push((name.clone(), to_value(value)));
            }
        }
        // The new pacing must be possible before anything changes.
        let dt = match sim_values.iter().find(|(n, _)| n == "dt") {
            Some((_, v)) => v.as_f64(),
            None => self.sim.dt(),
        };
        let new_rtf = rtf.unwrap_or(self.rtf_target);
        if dt.is_finite() && dt > 0.0 {
            if let Err(e) = Pacer::new(dt, new_rtf, self.opts.spin_margin) {
                return Err(Error::out_of_range(e.to_string()));
            }
        }
        let before = (self.sim.dt(), self.rtf_target);
        if !sim_values.is_empty() {
            self.sim.set_params(&sim_values).map_err(param_error)?;
        }
        self.rtf_target = new_rtf;
        self.pacer
            .set_rate(self.sim.dt(), self.rtf_target)
            .map_err(|e| Error::internal(e.to_string()))?;
        // Only a new rate restarts the measurement: a flood of other sets must not blank it.
        if (self.sim.dt(), self.rtf_target) != before {
            lock(&self.shared.board).rtf.clear();
        }
        self.refresh_board();
        Ok(())
    }

    fn read_params(&self, names: Option<&[String]>) -> Result<BTreeMap<String, WireValue>, Error> {
        let all = self.params();
        match names {
            None => Ok(all.into_iter().map(|p| (p.name, p.value)).collect()),
            Some(names) => names
                .iter()
                .map(|name| {
                    all.iter()
                        .find(|p| &p.name == name)
                        .map(|p| (name.clone(), p.value.clone()))
                        .ok_or_else(|| Error::not_found(format!("unknown parameter '{name}'")))
                })
                .collect(),
        }
    }

    fn apply_control(&mut self, cmd: ControlCmd, key: String, to: Option<Reply>) {
        if let Err(e) = cmd.validate() {
            return self.reject(e, &key, &cmd, to);
        }
        match cmd {
            ControlCmd::Pause {} => {
                if let Some(s) = self.stepping.take() {
                    reply(
                        s.reply,
                        Err(Error::incorrect_state(format!(
                            "step interrupted by pause at tick {}",
                            self.sim.tick()
                        ))),
                    );
                }
                if let Some(u) = self.until.take() {
                    reply(
                        u.reply,
                        Err(Error::incorrect_state(format!(
                            "run_until interrupted by pause at tick {}",
                            self.sim.tick()
                        ))),
                    );
                }
                self.set_paused(true);
                self.control_event(EventKind::Paused, &key, &cmd, to);
            }
            ControlCmd::Resume {} => {
                if self.stepping.is_some() {
                    return self.reject(
                        Error::incorrect_state("a step is in progress"),
                        &key,
                        &cmd,
                        to,
                    );
                }
                self.set_paused(false);
                self.control_event(EventKind::Resumed, &key, &cmd, to);
            }
            ControlCmd::Reset {} => {
                let interrupted = || Error::incorrect_state("interrupted by reset");
                if let Some(s) = self.stepping.take() {
                    reply(s.reply, Err(interrupted()));
                }
                if let Some(u) = self.until.take() {
                    reply(u.reply, Err(interrupted()));
                }
                self.record(RecordedCommand::Control(cmd.clone()));
                self.sim.reset();
                self.publish_frame();
                lock(&self.shared.board).rtf.clear();
                self.refresh_board();
                self.pacer.restart();
                self.control_event(EventKind::Reset, &key, &cmd, to);
            }
            ControlCmd::Step { n } => {
                if !self.paused {
                    return self.reject(
                        Error::incorrect_state("step runs only while paused; pause first"),
                        &key,
                        &cmd,
                        to,
                    );
                }
                if self.stepping.is_some() {
                    return self.reject(
                        Error::incorrect_state("a step is already in progress"),
                        &key,
                        &cmd,
                        to,
                    );
                }
                let event = self.event(EventKind::Applied, &key, &cmd);
                self.emit(event);
                self.stepping = Some(Stepping {
                    remaining: n,
                    reply: to,
                    key,
                    cmd,
                });
            }
            ControlCmd::RunUntil { t } => {
                if self.stepping.is_some() {
                    return self.reject(
                        Error::incorrect_state("a step is in progress"),
                        &key,
                        &cmd,
                        to,
                    );
                }
                if let Some(u) = self.until.take() {
                    reply(
                        u.reply,
                        Err(Error::incorrect_state("replaced by a later run_until")),
                    );
                }
                let event = self.event(EventKind::Applied, &key, &cmd);
                self.emit(event);
                self.until = Some(Until {
                    t,
                    reply: to,
                    key,
                    cmd,
                });
                if self.until_reached() {
                    self.finish_until();
                } else {
                    self.set_paused(false);
                }
            }
        }
    }

    fn control_event(&mut self, kind: EventKind, key: &str, cmd: &ControlCmd, to: Option<Reply>) {
        let event = self.event(kind, key, cmd);
        self.emit(event.clone());
        reply(to, Ok(protocol::encode(&event)));
    }

    /// Every parameter: the simulation's and the loop's `rtf`.
    fn params(&self) -> Vec<ParamInfo> {
        let mut params: Vec<ParamInfo> = self.sim.params().iter().map(param_info).collect();
        params.insert(2, param_info(&rtf_param(self.rtf_target)));
        params
    }

    fn info(&self) -> Info {
        Info {
            protocol: PROTOCOL_VERSION,
            name: self.opts.name.clone(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            particles: self.sim.system.len() as u32,
            integrators: Method::names().into_iter().map(String::from).collect(),
            integrator: self.sim.method().name().to_string(),
            dt: self.sim.dt(),
            rtf_target: self.rtf_target,
            params: self.params(),
            keys: self.opts.keys.keys(),
            additions: protocol::ADDITIONS.iter().map(|a| a.to_string()).collect(),
        }
    }

    fn snapshot(&self) -> Snapshot {
        let v3 = |p: &crate::sim::Vec3| [p.x, p.y, p.z];
        Snapshot {
            tick: self.sim.tick(),
            t: self.sim.time(),
            x: self.sim.x().iter().map(v3).collect(),
            v: self.sim.v().iter().map(v3).collect(),
            params: self
                .params()
                .into_iter()
                .map(|p| (p.name, p.value))
                .collect(),
            forces: self
                .sim
                .system
                .user
                .forces()
                .iter()
                .map(|f| match &f.kind {
                    UserForceKind::Constant(c) => ForceCmd::Set {
                        id: f.id.clone(),
                        particles: c.particles.clone(),
                        force: v3(&c.force),
                        client: f.client.clone(),
                    },
                    UserForceKind::Mouse(m) => ForceCmd::Drag {
                        id: f.id.clone(),
                        particle: m.particle,
                        target: v3(&m.target),
                        stiffness: m.stiffness,
                        damping_ratio: m.damping_ratio,
                        client: f.client.clone(),
                    },
                })
                .collect(),
        }
    }
}

fn reply(to: Option<Reply>, result: Result<Vec<u8>, Error>) {
    if let Some(to) = to {
        // The asker may have given up (timed out); nothing to do then.
        let _ = to.send(result);
    }
}

fn energy(sim: &Simulation) -> Energy {
    let e = sim.energy();
    Energy {
        kinetic: e.kinetic,
        potential: e.potential,
        total: e.total,
    }
}

/// The loop's own parameter.
fn rtf_param(rtf: f64) -> Param {
    Param::float(
        "rtf",
        rtf,
        "real-time factor: simulated seconds per wall second; 0 runs as fast as possible",
    )
    .at_least(0.0)
    .at_most(1e6)
}

fn to_wire(v: &Value) -> WireValue {
    match v {
        Value::Bool(b) => WireValue::Bool(*b),
        Value::Int(i) => WireValue::Int(*i),
        Value::Float(x) => WireValue::Float(*x),
        Value::Str(s) => WireValue::Str(s.clone()),
        Value::Vec3(v) => WireValue::Vec3(*v),
    }
}

fn param_info(p: &Param) -> ParamInfo {
    let bound = |b: Option<f64>| {
        b.map(|x| match p.kind {
            Kind::Int => WireValue::Int(x as i64),
            _ => WireValue::Float(x),
        })
    };
    let mut doc = p.doc.clone();
    if let Some(choices) = &p.choices {
        doc = format!("{doc} (one of: {})", choices.join(", "));
    }
    if p.min_exclusive {
        doc = format!("{doc} (must be > min)");
    }
    ParamInfo {
        name: p.name.clone(),
        kind: match p.kind {
            Kind::Bool => ParamKind::Bool,
            Kind::Int => ParamKind::Int,
            Kind::Float => ParamKind::Float,
            Kind::Vec3 => ParamKind::Vec3,
            Kind::Str => ParamKind::String,
        },
        value: to_wire(&p.value),
        min: bound(p.min),
        max: bound(p.max),
        doc,
    }
}
