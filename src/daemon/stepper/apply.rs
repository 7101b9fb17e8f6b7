//! The one mapping from applied commands to simulation calls, shared by the stepping thread and replay.
//!
//! A recording is only as good as this mapping: replay re-applies the recorded commands
//! through the same functions the stepping thread applied them with, so the two cannot drift
//! apart. Only what changes the numerics lives here; pacing (`rtf`), pausing and stepping are
//! the loop's business and do not touch the simulation.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::protocol::{Code, ControlCmd, Error, ForceCmd, ParamCmd, WireValue};
use crate::sim::force::UserForceError;
use crate::sim::params::{ParamError, Value};
use crate::sim::Simulation;

/// Parameters that belong to the loop rather than the simulation: never passed to
/// [`Simulation::set_params`].
pub const LOOP_PARAMS: [&str; 1] = ["rtf"];

/// A command as the stepping thread applied it at a step boundary: what a recording stores
/// and what replay applies again.
///
/// Encoded as `{kind: "force" | "param" | "control" | "release", cmd: {...}}`, where `cmd` is
/// the protocol message as on the wire (`{op: "set", ...}`) or, for `release`, `{client}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "cmd", rename_all = "snake_case")]
pub enum RecordedCommand {
    Force(ForceCmd),
    Param(ParamCmd),
    Control(ControlCmd),
    /// A client's liveliness token went away and its forces were released.
    Release {
        client: String,
    },
}

/// Applies a command that the stepping thread applied, with the same effect on the
/// simulation: forces, parameters other than `rtf`, `reset` and client release. `pause`,
/// `resume`, `step`, `run_until` and `param get` change when steps happen, not what a step
/// computes, so they do nothing here.
pub fn apply_to_sim(sim: &mut Simulation, cmd: &RecordedCommand) -> Result<(), Error> {
    match cmd {
        RecordedCommand::Force(cmd) => apply_force(sim, cmd),
        RecordedCommand::Param(ParamCmd::Set { values }) => set_params(sim, &sim_params(values)),
        RecordedCommand::Param(ParamCmd::Get { .. }) => Ok(()),
        RecordedCommand::Control(ControlCmd::Reset {}) => {
            sim.reset();
            Ok(())
        }
        RecordedCommand::Control(_) => Ok(()),
        RecordedCommand::Release { client } => {
            sim.release_client(client);
            Ok(())
        }
    }
}

/// Validates a force command and applies it.
pub fn apply_force(sim: &mut Simulation, cmd: &ForceCmd) -> Result<(), Error> {
    cmd.validate()?;
    match cmd {
        ForceCmd::Set {
            id,
            particles,
            force,
            client,
        } => sim.set_constant_force(id, particles, *force, client.as_deref()),
        ForceCmd::Drag {
            id,
            particle,
            target,
            stiffness,
            damping_ratio,
            client,
            ttl_ms: _,
        } => sim.set_drag(
            id,
            *particle,
            *target,
            *stiffness,
            *damping_ratio,
            client.as_deref(),
        ),
        ForceCmd::Impulse { particles, force } => sim.add_impulse(particles, *force),
        ForceCmd::Clear { id } => sim.clear_forces(id.as_deref()).map(|_| ()),
    }
    .map_err(force_error)
}

/// The simulation's share of a `param set`: every value but the loop's ([`LOOP_PARAMS`]),
/// in name order, converted to simulation values.
pub fn sim_params(values: &BTreeMap<String, WireValue>) -> Vec<(String, Value)> {
    values
        .iter()
        .filter(|(name, _)| !LOOP_PARAMS.contains(&name.as_str()))
        .map(|(name, value)| (name.clone(), to_value(value)))
        .collect()
}

/// Sets simulation parameters together (all or none). An empty list does nothing at all; in
/// particular it does not restart the integrator, as a `set` of `rtf` alone must not.
pub fn set_params(sim: &mut Simulation, values: &[(String, Value)]) -> Result<(), Error> {
    if values.is_empty() {
        return Ok(());
    }
    sim.set_params(values).map_err(param_error)
}

/// A wire value as a simulation parameter value.
pub fn to_value(w: &WireValue) -> Value {
    match w {
        WireValue::Bool(b) => Value::Bool(*b),
        WireValue::Int(i) => Value::Int(*i),
        WireValue::Float(x) => Value::Float(*x),
        WireValue::Str(s) => Value::Str(s.clone()),
        WireValue::Vec3(v) => Value::Vec3(*v),
    }
}

/// A parameter error as the protocol reports it.
pub fn param_error(e: ParamError) -> Error {
    let code = match e {
        ParamError::NotFound { .. } => Code::NotFound,
        ParamError::WrongType { .. } | ParamError::Invalid { .. } => Code::BadRequest,
        ParamError::NonFinite { .. }
        | ParamError::OutOfRange { .. }
        | ParamError::NotAChoice { .. } => Code::OutOfRange,
    };
    Error::new(code, e.to_string())
}

/// A user-force error as the protocol reports it.
pub fn force_error(e: UserForceError) -> Error {
    let code = match e {
        UserForceError::NoParticle { .. } | UserForceError::NotFound { .. } => Code::NotFound,
        UserForceError::NonFinite { .. } | UserForceError::OutOfRange { .. } => Code::OutOfRange,
        UserForceError::TooMany { .. } => Code::IncorrectState,
    };
    Error::new(code, e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol;

    const SCENE: &str = r#"
name = "apply"
[run]
integrator = "dopri5"
dt = 0.01
[[particles]]
x = [0.0, 1.0, 0.0]
mass = 1.0
[forces.gravity]
type = "gravity"
g = [0.0, -9.81, 0.0]
"#;

    fn sim() -> Simulation {
        crate::sim::Scene::parse(SCENE, "apply.toml")
            .expect("scene")
            .build()
    }

    #[test]
    fn rtf_is_left_to_the_loop() {
        let mut values = BTreeMap::new();
        values.insert("rtf".to_string(), WireValue::Float(2.0));
        values.insert("dt".to_string(), WireValue::Float(0.02));
        assert_eq!(
            sim_params(&values),
            vec![("dt".to_string(), Value::Float(0.02))]
        );
        let mut s = sim();
        let cmd = RecordedCommand::Param(ParamCmd::Set { values });
        apply_to_sim(&mut s, &cmd).expect("applies");
        assert_eq!(s.dt(), 0.02);
    }

    /// `rtf` alone must leave the integrator's carried state (Dormand-Prince's FSAL stage)
    /// alone, exactly as the stepping thread does, or replay would drift.
    #[test]
    fn rtf_alone_does_not_restart_the_integrator() {
        let mut a = sim();
        let mut b = sim();
        a.step().expect("step");
        b.step().expect("step");
        let mut values = BTreeMap::new();
        values.insert("rtf".to_string(), WireValue::Float(5.0));
        apply_to_sim(&mut a, &RecordedCommand::Param(ParamCmd::Set { values })).expect("ok");
        for _ in 0..10 {
            a.step().expect("step");
            b.step().expect("step");
        }
        for (xa, xb) in a.x().iter().zip(b.x()) {
            for k in 0..3 {
                assert_eq!(xa[k].to_bits(), xb[k].to_bits());
            }
        }
    }

    #[test]
    fn errors_carry_protocol_codes() {
        let mut s = sim();
        let cmd = RecordedCommand::Force(ForceCmd::Set {
            id: "f".into(),
            particles: vec![7],
            force: [1.0, 0.0, 0.0],
            client: None,
        });
        assert_eq!(apply_to_sim(&mut s, &cmd).unwrap_err().code, Code::NotFound);
        let mut values = BTreeMap::new();
        values.insert("dt".to_string(), WireValue::Float(-1.0));
        let cmd = RecordedCommand::Param(ParamCmd::Set { values });
        assert_eq!(
            apply_to_sim(&mut s, &cmd).unwrap_err().code,
            Code::OutOfRange
        );
    }

    #[test]
    fn encoding_round_trips() {
        let mut values = BTreeMap::new();
        values.insert("dt".to_string(), WireValue::Float(0.1 + 0.2));
        values.insert("integrator.cg_max_iter".to_string(), WireValue::Int(50));
        values.insert("integrator".to_string(), WireValue::Str("rk4".into()));
        values.insert(
            "gravity.g".to_string(),
            WireValue::Vec3([0.0, -1.5, 1e-300]),
        );
        for cmd in [
            RecordedCommand::Param(ParamCmd::Set { values }),
            RecordedCommand::Force(ForceCmd::Drag {
                id: "m".into(),
                particle: 0,
                target: [1.0, 2.0, 3.0],
                stiffness: 100.0,
                damping_ratio: 0.5,
                client: Some("c".into()),
                ttl_ms: None,
            }),
            RecordedCommand::Control(ControlCmd::Pause {}),
            RecordedCommand::Control(ControlCmd::Step { n: 3 }),
            RecordedCommand::Release { client: "c".into() },
        ] {
            let bytes = protocol::encode(&cmd);
            let back: RecordedCommand = rmp_serde::from_slice(&bytes).expect("decodes");
            assert_eq!(back, cmd);
        }
    }
}
