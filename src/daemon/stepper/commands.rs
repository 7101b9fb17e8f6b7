//! The application of commands at a step boundary: forces, parameters and run control, each
//! answered with an event and, for a query, a reply.

use std::collections::BTreeMap;
use std::time::Instant;

use serde::Serialize;

use super::describe::rtf_param;
use super::run::{until_reached, Run, RunState};
use super::{Command, Held, Reply, Request, Stepper};
use crate::daemon::clock::Pacer;
use crate::daemon::stepper::apply::{self, param_error, to_value, RecordedCommand};
use crate::daemon::stepper::sync::lock;
use crate::protocol::{self, ControlCmd, Error, Event, EventKind, ForceCmd, ParamCmd, WireValue};

impl Stepper {
    pub(super) fn handle(&mut self, request: Request) {
        let Request {
            command,
            key,
            reply: to,
        } = request;
        let lane = super::Lane::of(&command);
        if !matches!(command, Command::Wake) {
            self.snapshots.touch(&self.shared.snapshots);
        }
        match command {
            Command::Force(cmd) => self.force(cmd, &key, to),
            Command::Drag { id, ticket } => {
                if let Some(cmd) = self.shared.drags.take(&id, ticket) {
                    self.force(cmd, &key, to);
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
                    Ok(Some(values)) => self.hold_reply(to, Ok(protocol::encode(&values))),
                    Ok(None) => {
                        self.energy_moved();
                        if to.is_some() {
                            // Whoever waits for this reply may ask `info` next.
                            self.flush_info();
                        }
                        self.record(|| RecordedCommand::Param(cmd.clone()));
                        let warning = self.unfit_warning(&cmd);
                        let event = self.event(EventKind::Applied, &key, &cmd);
                        let event = match warning {
                            Some(w) => event.with_detail("warning", w),
                            None => event,
                        };
                        if to.is_some() {
                            self.hold_reply(to, Ok(protocol::encode(&event)));
                        }
                        self.emit(event);
                    }
                    Err(e) => self.answer(Err(e), &key, &cmd, to),
                }
            }
            Command::Control(cmd) => self.apply_control(cmd, key, to),
            Command::Release { client } => {
                self.record(|| RecordedCommand::Release {
                    client: client.clone(),
                });
                let ids = self.sim.release_client(&client);
                for id in &ids {
                    self.deadlines.forget(id);
                }
                if !ids.is_empty() {
                    let event = Event::new(self.sim.tick(), self.sim.time(), EventKind::Released)
                        .with_reason(format!("client '{client}' went away"))
                        .with_detail("client", client.as_str())
                        .with_detail("ids", ids);
                    self.emit(event);
                }
            }
            Command::Wake => {}
            Command::Shutdown => self.stop = true,
            Command::Panic(message) => panic!("{message}"),
        }
        self.opts.admission.count_handled(lane);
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
                if to.is_some() {
                    self.hold_reply(to, Ok(protocol::encode(&event)));
                }
                self.emit(event);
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
        self.hold_reply(to, Err(e));
    }

    /// The simulation's warning ([`crate::sim::Simulation::warning`]) after an applied
    /// `param set` that chose the integrator or the step: the scene says the integrator
    /// cannot hold it there. Logged, and carried by the `applied` event as
    /// `detail.warning`.
    fn unfit_warning(&self, cmd: &ParamCmd) -> Option<String> {
        let ParamCmd::Set { values } = cmd else {
            return None;
        };
        if !values.contains_key("integrator") && !values.contains_key("dt") {
            return None;
        }
        let warning = self.sim.warning()?;
        tracing::warn!("{}: {warning}", self.opts.name);
        Some(warning)
    }

    /// An applied `param set` or a reset moved the energy at once: the guard takes a new
    /// reference before the next step, and the `halve_dt` policy its full budget again.
    /// Nothing else does: a `param get`, `pause`, `resume` or `step` leaves the energy where
    /// it was, so a client polling the daemon cannot switch the energy check off. (Forces
    /// need no new reference either: the guard counts their work as they do it.)
    fn energy_moved(&mut self) {
        self.rebase = true;
        self.halvings = 0;
    }

    /// Releases the drags whose `ttl_ms` ran out without a renewal: each one cleared (and
    /// recorded as a clear, so a replay does the same), with a `released` event.
    pub(super) fn expire_drags(&mut self) {
        if self.deadlines.is_empty() {
            return;
        }
        let now = Instant::now();
        while let Some(id) = self.deadlines.pop_expired(now) {
            if self.sim.clear_forces(Some(&id)).is_err() {
                continue;
            }
            self.record(|| {
                RecordedCommand::Force(ForceCmd::Clear {
                    id: Some(id.clone()),
                })
            });
            let event = Event::new(self.sim.tick(), self.sim.time(), EventKind::Released)
                .with_reason(format!("drag '{id}' was not renewed within its ttl_ms"))
                .with_detail("ids", vec![id]);
            self.emit(event);
            self.snapshots.touch(&self.shared.snapshots);
        }
    }

    /// Applies a force command; once applied, its deadman deadline (if any) is noted and
    /// it is recorded. Answered either way.
    fn force(&mut self, cmd: ForceCmd, key: &str, to: Option<Reply>) {
        let outcome = self.apply_force(&cmd);
        if outcome.is_ok() {
            self.deadlines.note(&cmd, Instant::now());
            self.record(|| RecordedCommand::Force(cmd.clone()));
            if to.is_none() {
                let (tick, t) = (self.sim.tick(), self.sim.time());
                let key = key.to_string();
                self.held_events
                    .push(Held::AppliedForce { tick, t, key, cmd });
                return;
            }
        }
        self.answer(outcome, key, &cmd, to);
    }

    fn apply_force(&mut self, cmd: &ForceCmd) -> Result<(), Error> {
        if let Some(client) = cmd.client().filter(|_| self.opts.check_clients) {
            if !lock(&self.shared.clients).contains(client) {
                let token = self.opts.keys.client(client).unwrap_or_default();
                return Err(Error::not_found(format!(
                    "client '{client}' is not alive: declare the liveliness token {token} \
                     before tagging forces with it"
                )));
            }
        }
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
                let interrupted = match std::mem::replace(&mut self.state, RunState::Paused) {
                    RunState::Stepping { run, .. } => Some(("step", run)),
                    RunState::Until { run, .. } => Some(("run_until", run)),
                    RunState::Running | RunState::Paused => None,
                };
                if let Some((what, run)) = interrupted {
                    self.hold_reply(
                        run.reply,
                        Err(Error::incorrect_state(format!(
                            "{what} interrupted by pause at tick {}",
                            self.sim.tick()
                        ))),
                    );
                }
                self.enter(RunState::Paused);
                self.control_event(EventKind::Paused, &key, &cmd, to);
            }
            ControlCmd::Resume {} => {
                if matches!(self.state, RunState::Stepping { .. }) {
                    return self.reject(
                        Error::incorrect_state("a step is in progress"),
                        &key,
                        &cmd,
                        to,
                    );
                }
                // A `run_until` in progress goes on; otherwise the loop runs.
                let next = match std::mem::replace(&mut self.state, RunState::Running) {
                    until @ RunState::Until { .. } => until,
                    _ => RunState::Running,
                };
                self.enter(next);
                self.control_event(EventKind::Resumed, &key, &cmd, to);
            }
            ControlCmd::Reset {} => {
                if let Some(run) = self.state.interrupt() {
                    self.hold_reply(
                        run.reply,
                        Err(Error::incorrect_state("interrupted by reset")),
                    );
                }
                self.record(|| RecordedCommand::Control(cmd.clone()));
                self.sim.reset();
                self.energy_moved();
                self.publish_frame(Instant::now());
                lock(&self.shared.board).rtf.clear();
                self.refresh_board();
                self.pacer.restart();
                self.control_event(EventKind::Reset, &key, &cmd, to);
            }
            ControlCmd::Step { n } => {
                let refusal = match self.state {
                    RunState::Paused => None,
                    RunState::Running | RunState::Until { .. } => {
                        Some("step runs only while paused; pause first")
                    }
                    RunState::Stepping { .. } => Some("a step is already in progress"),
                };
                if let Some(refusal) = refusal {
                    return self.reject(Error::incorrect_state(refusal), &key, &cmd, to);
                }
                let event = self.event(EventKind::Applied, &key, &cmd);
                self.emit(event);
                self.state = RunState::Stepping {
                    remaining: n,
                    run: Run {
                        reply: to,
                        key,
                        cmd,
                    },
                };
            }
            ControlCmd::RunUntil { t } => {
                if matches!(self.state, RunState::Stepping { .. }) {
                    return self.reject(
                        Error::incorrect_state("a step is in progress"),
                        &key,
                        &cmd,
                        to,
                    );
                }
                let replaced = match &mut self.state {
                    RunState::Until { run, .. } => run.reply.take(),
                    _ => None,
                };
                self.hold_reply(
                    replaced,
                    Err(Error::incorrect_state("replaced by a later run_until")),
                );
                let event = self.event(EventKind::Applied, &key, &cmd);
                self.emit(event);
                let run = Run {
                    reply: to,
                    key,
                    cmd,
                };
                if until_reached(&self.sim, t) {
                    self.finish_until(run);
                } else {
                    self.enter(RunState::Until { t, run });
                }
            }
        }
    }

    fn control_event(&mut self, kind: EventKind, key: &str, cmd: &ControlCmd, to: Option<Reply>) {
        let event = self.event(kind, key, cmd);
        self.emit(event.clone());
        self.hold_reply(to, Ok(protocol::encode(&event)));
    }
}
