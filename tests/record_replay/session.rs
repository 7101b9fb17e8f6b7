//! The interactive session recorded by most tests: its commands and blow-ups, and a recorder
//! driven as the stepping thread drives it, without the threads and the bus.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::{scene, temp, PUSH_Y, SCENE, SCENE_NAME};
use particled::daemon::record::{RecordedCommand, Recorder, Stats};
use particled::daemon::stepper::apply::apply_to_sim;
use particled::protocol::{ControlCmd, ForceCmd, ParamCmd, WireValue};
use particled::sim::Simulation;

fn params(values: &[(&str, WireValue)]) -> RecordedCommand {
    let values: BTreeMap<String, WireValue> = values
        .iter()
        .map(|(n, v)| (n.to_string(), v.clone()))
        .collect();
    RecordedCommand::Param(ParamCmd::Set { values })
}

fn control(cmd: ControlCmd) -> RecordedCommand {
    RecordedCommand::Control(cmd)
}

/// What happens at a step boundary of the session.
#[derive(Clone, Debug)]
pub enum Act {
    /// A command arrives and is applied.
    Apply(RecordedCommand),
    /// The blow-up guard rejects the next step: it is taken and rolled back; then the loop
    /// pauses (and a client resumes it) or, with `halve_dt`, halves dt and goes on.
    BlowUp { halve_dt: bool },
}

/// An interactive session: (steps to run first, then what happens at that boundary).
pub fn session() -> Vec<(u64, Act)> {
    let mut acts: Vec<(u64, Act)> = commands()
        .into_iter()
        .map(|(n, c)| (n, Act::Apply(c)))
        .collect();
    // Under Dormand-Prince, whose step-size controller remembers the rejected step; the
    // loop pauses and is resumed.
    let resumed = acts
        .iter()
        .position(|(_, a)| {
            matches!(
                a,
                Act::Apply(RecordedCommand::Control(ControlCmd::Resume {}))
            )
        })
        .expect("a resume");
    acts.insert(resumed + 1, (3, Act::BlowUp { halve_dt: false }));
    acts.insert(resumed + 2, (0, Act::Apply(control(ControlCmd::Resume {}))));
    // After the reset, with dt halved.
    let reset = acts
        .iter()
        .position(|(_, a)| {
            matches!(
                a,
                Act::Apply(RecordedCommand::Control(ControlCmd::Reset {}))
            )
        })
        .expect("a reset");
    acts.insert(reset + 1, (7, Act::BlowUp { halve_dt: true }));
    acts
}

/// The commands of the session: (steps to run first, then the command).
pub fn commands() -> Vec<(u64, RecordedCommand)> {
    use WireValue::{Float, Int, Str};
    vec![
        (
            10,
            RecordedCommand::Force(ForceCmd::Set {
                id: "push".into(),
                particles: vec![2, 3],
                force: [0.3, PUSH_Y, 0.0],
                client: Some("alice".into()),
            }),
        ),
        (
            7,
            RecordedCommand::Force(ForceCmd::Drag {
                id: "mouse".into(),
                particle: 4,
                target: [1.0, 0.5, 0.2],
                stiffness: 400.0,
                damping_ratio: 0.7,
                client: Some("bob".into()),
                ttl_ms: None,
            }),
        ),
        (5, control(ControlCmd::Pause {})),
        (
            0,
            params(&[
                ("integrator", Str("dopri5".into())),
                // Tight enough for several substeps a tick, so that the controller's step size
                // carries over from one tick to the next.
                ("integrator.tol", Float(1e-11)),
            ]),
        ),
        (0, control(ControlCmd::Step { n: 3 })),
        (3, control(ControlCmd::Resume {})),
        (
            8,
            RecordedCommand::Force(ForceCmd::Impulse {
                particles: vec![1],
                force: [0.0, 5.0, 0.0],
            }),
        ),
        (
            6,
            params(&[("dt", Float(0.001)), ("chain.ks", Float(350.0))]),
        ),
        (9, params(&[("integrator", Str("implicit_euler".into()))])),
        // The loop's own parameter: nothing changes in the numbers.
        (12, params(&[("rtf", Float(4.0))])),
        // A CG that cannot converge: the steps go on, marked unconverged, ...
        (
            4,
            params(&[
                ("integrator.cg_max_iter", Int(1)),
                ("integrator.cg_tol", Float(1e-15)),
            ]),
        ),
        // ...until the cap is lifted (the resume is refused: the run never paused).
        (2, params(&[("integrator.cg_max_iter", Int(500))])),
        (0, control(ControlCmd::Resume {})),
        (
            4,
            RecordedCommand::Force(ForceCmd::Clear {
                id: Some("push".into()),
            }),
        ),
        (
            5,
            RecordedCommand::Release {
                client: "bob".into(),
            },
        ),
        (6, control(ControlCmd::Reset {})),
        (
            11,
            params(&[
                ("integrator", Str("symplectic_euler".into())),
                ("floor.restitution", Float(0.9)),
            ]),
        ),
        (0, control(ControlCmd::RunUntil { t: 0.05 })),
        (
            20,
            RecordedCommand::Force(ForceCmd::Drag {
                id: "mouse".into(),
                particle: 3,
                target: [0.5, 0.8, 0.0],
                stiffness: 900.0,
                damping_ratio: 1.0,
                client: None,
                ttl_ms: None,
            }),
        ),
        (17, RecordedCommand::Force(ForceCmd::Clear { id: None })),
    ]
}

/// What the stepping thread does, without the threads and the bus: commands at the step
/// boundary (recorded with the tick and time they were applied at), a state after every
/// change of it, a failed step recorded and the loop paused until the next command.
pub fn record_session(path: &Path, every: u64, script: &[(u64, Act)]) -> Stats {
    let mut rec = Recorder::start(path, SCENE, SCENE_NAME, every).expect("recorder");
    let mut sim = scene().build();
    rec.state_of(&sim);
    for (steps, act) in script {
        run(&mut sim, &mut rec, *steps);
        let (tick, t) = (sim.tick(), sim.time());
        match act {
            Act::Apply(cmd) => {
                apply_to_sim(&mut sim, cmd).expect("the session's commands apply");
                rec.command(tick, t, cmd.clone());
                if matches!(cmd, RecordedCommand::Control(ControlCmd::Reset {})) {
                    rec.state_of(&sim);
                }
            }
            Act::BlowUp { halve_dt } => {
                let v3 = |p: &particled::sim::Vec3| [p.x, p.y, p.z];
                let x: Vec<[f64; 3]> = sim.x().iter().map(v3).collect();
                let v: Vec<[f64; 3]> = sim.v().iter().map(v3).collect();
                sim.step().expect("the step the guard rejects");
                sim.restore(tick, t, &x, &v);
                rec.rolled_back(tick, t, "energy growth");
                if *halve_dt {
                    let halve = params(&[("dt", WireValue::Float(sim.dt() / 2.0))]);
                    apply_to_sim(&mut sim, &halve).expect("halves dt");
                    rec.command(tick, t, halve);
                }
            }
        }
    }
    run(&mut sim, &mut rec, 13);
    rec.final_state_of(&sim);
    rec.finish().expect("finish")
}

/// Steps up to `n` times; a failed step is recorded and ends the run (the loop pauses).
fn run(sim: &mut Simulation, rec: &mut Recorder, n: u64) {
    for _ in 0..n {
        match sim.step() {
            Ok(_) => rec.state_of(sim),
            Err(e) => {
                rec.step_failed(sim.tick(), sim.time(), &e.to_string());
                return;
            }
        }
    }
}

pub fn recorded(name: &str) -> (PathBuf, Stats) {
    let path = temp(name);
    let stats = record_session(&path, 5, &session());
    (path, stats)
}
