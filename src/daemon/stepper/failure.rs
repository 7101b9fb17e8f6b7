//! Steps that fail or blow up: the state goes back to the last good step, then the loop pauses
//! or (policy `halve_dt`) halves dt and goes on.

use std::collections::BTreeMap;

use super::describe::to_wire;
use super::Stepper;
use crate::daemon::clock::Pacer;
use crate::daemon::config::BlowupPolicy;
use crate::daemon::stepper::apply::RecordedCommand;
use crate::protocol::{Event, EventKind, ParamCmd, WireValue};
use crate::sim::guard::Blowup;
use crate::sim::params::Kind;

impl Stepper {
    /// A step that failed or blew up: the state stays at the last good step, the loop pauses.
    pub(super) fn fail(&mut self, reason: String) {
        let event = Event::new(self.sim.tick(), self.sim.time(), EventKind::Blowup)
            .with_reason(reason.clone())
            .with_detail("integrator", self.sim.method().name())
            .with_detail("dt", self.sim.dt())
            .with_detail("action", "paused");
        self.emit(event);
        let tick = self.sim.tick();
        self.stop_runs(format!("step failed: {reason}; paused at tick {tick}"));
    }

    /// A blow-up: back to the last good state, then pause or (policy `halve_dt`) halve dt
    /// and go on. The event carries what a user needs to see why.
    pub(super) fn blow_up(&mut self, blowup: Blowup) {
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
                self.record(|| {
                    RecordedCommand::Param(ParamCmd::Set {
                        values: [("dt".to_string(), WireValue::Float(dt))].into(),
                    })
                });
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
        let tick = self.sim.tick();
        self.stop_runs(format!("{blowup}; rolled back to tick {tick} and paused"));
    }
}
