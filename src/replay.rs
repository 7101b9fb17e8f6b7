//! Replaying a recording: the scene rebuilt, the commands applied at their ticks, every state checked bit for bit.
//!
//! The simulation is deterministic (the same scene and the same commands at the same ticks
//! give the same bits), and the daemon only decides *when* steps happen: pausing, `step n`,
//! `run_until` and the pacing change nothing in what a step computes. So a recording is
//! replayed as one sequence, in file order: before each record, step until the simulation's
//! tick is the record's; then apply the command (through [`apply_to_sim`], the function the
//! stepping thread applies it with), attempt the step that failed (and roll it back if the
//! loop did), or compare the state, every float by its bits.
//! File order rather than tick order, because a `reset` sets the tick back to 0.

use std::fmt;
use std::io::Read;
use std::path::Path;

use crate::daemon::record::{Entry, ReadError, Reader, StateRecord, StepFailureRecord};
use crate::daemon::stepper::apply::apply_to_sim;
use crate::sim::{Scene, SceneError, Simulation, Vec3};

/// How strict to be.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplayOptions {
    /// Replay a file that lost states (but no command or step failure), checking the states
    /// it has. A file that lost a command or a step failure is always refused.
    pub allow_lost_states: bool,
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    /// The scene record's name (what its text was parsed as).
    pub scene: String,
    /// Commands applied.
    pub commands: u64,
    /// Recorded step failures that failed again the same way, and rolled-back steps taken
    /// and rolled back again.
    pub step_failures: u64,
    /// States equal to the recording's, every float bit for bit.
    pub states_matched: u64,
    /// Steps taken.
    pub steps: u64,
    /// Where the replay ended.
    pub tick: u64,
    pub t: f64,
    /// Whether the file has its end record (a recording finished cleanly).
    pub complete: bool,
    /// Why the file ends before its end record (cut off by a crash, say): everything before
    /// the cut was replayed.
    pub stopped_early: Option<String>,
    /// States the recorder dropped (only with [`ReplayOptions::allow_lost_states`]).
    pub lost_states: u64,
    /// The first difference; the replay stops there.
    pub mismatch: Option<Mismatch>,
}

impl ReplayReport {
    /// True when nothing differed.
    pub fn matched(&self) -> bool {
        self.mismatch.is_none()
    }
}

impl fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.mismatch {
            None => write!(
                f,
                "'{}': {} states match bit for bit ({} commands, {} step failures, {} steps; \
                 ended at tick {}, t = {})",
                self.scene,
                self.states_matched,
                self.commands,
                self.step_failures,
                self.steps,
                self.tick,
                self.t
            )?,
            Some(m) => write!(
                f,
                "'{}': MISMATCH {m} (after {} matching states, {} commands, {} steps)",
                self.scene, self.states_matched, self.commands, self.steps
            )?,
        }
        if let Some(why) = &self.stopped_early {
            write!(f, "; the recording ends early ({why})")?;
        }
        if self.lost_states > 0 {
            write!(f, "; {} states were lost in recording", self.lost_states)?;
        }
        Ok(())
    }
}

/// A quantity of the state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// The time.
    T,
    /// A position.
    X,
    /// A velocity.
    V,
}

/// The first place where the replay differs from the recording.
#[derive(Debug, Clone, PartialEq)]
pub enum Mismatch {
    /// A float of the state at `tick` (for [`Field::T`], `particle` and `axis` are 0).
    Value {
        tick: u64,
        field: Field,
        particle: usize,
        axis: usize,
        recorded: f64,
        replayed: f64,
    },
    /// The recorded state has another number of particles.
    Particles {
        tick: u64,
        recorded: usize,
        replayed: usize,
    },
    /// A recorded command does not apply to the replayed simulation.
    CommandFailed {
        tick: u64,
        command: String,
        reason: String,
    },
    /// A step the recording took fails in replay.
    StepFailed { tick: u64, reason: String },
    /// A step that failed in the recording succeeds in replay.
    StepSucceeded { tick: u64, recorded: String },
    /// A step fails in both, for other reasons.
    StepFailedDifferently {
        tick: u64,
        recorded: String,
        replayed: String,
    },
}

impl Mismatch {
    /// The tick where it happened.
    pub fn tick(&self) -> u64 {
        match self {
            Mismatch::Value { tick, .. }
            | Mismatch::Particles { tick, .. }
            | Mismatch::CommandFailed { tick, .. }
            | Mismatch::StepFailed { tick, .. }
            | Mismatch::StepSucceeded { tick, .. }
            | Mismatch::StepFailedDifferently { tick, .. } => *tick,
        }
    }
}

impl fmt::Display for Mismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Mismatch::Value {
                tick,
                field,
                particle,
                axis,
                recorded,
                replayed,
            } => {
                let what = match field {
                    Field::T => "t".to_string(),
                    Field::X => format!("x[{particle}].{}", ["x", "y", "z"][*axis]),
                    Field::V => format!("v[{particle}].{}", ["x", "y", "z"][*axis]),
                };
                write!(
                    f,
                    "at tick {tick}: {what} recorded {recorded:e} ({:#018x}), replayed \
                     {replayed:e} ({:#018x})",
                    recorded.to_bits(),
                    replayed.to_bits()
                )
            }
            Mismatch::Particles {
                tick,
                recorded,
                replayed,
            } => write!(
                f,
                "at tick {tick}: the recorded state has {recorded} particles, the scene {replayed}"
            ),
            Mismatch::CommandFailed {
                tick,
                command,
                reason,
            } => write!(
                f,
                "at tick {tick}: the recorded command {command} fails in replay: {reason}"
            ),
            Mismatch::StepFailed { tick, reason } => write!(
                f,
                "at tick {tick}: the step fails in replay but did not in the recording: {reason}"
            ),
            Mismatch::StepSucceeded { tick, recorded } => write!(
                f,
                "at tick {tick}: the step failed in the recording ({recorded}) but not in replay"
            ),
            Mismatch::StepFailedDifferently {
                tick,
                recorded,
                replayed,
            } => write!(
                f,
                "at tick {tick}: the step failed in the recording ({recorded}) and in replay, \
                 differently ({replayed})"
            ),
        }
    }
}

/// Why a recording cannot be replayed at all.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("the recorded scene does not parse: {0}")]
    Scene(#[from] SceneError),
    #[error(
        "the recording is lossy and cannot be replayed faithfully: the writer fell behind and \
         dropped {commands} commands, {step_failures} step failures and {states} states"
    )]
    Lossy {
        commands: u64,
        step_failures: u64,
        states: u64,
    },
    #[error(
        "a record at tick {tick} follows the simulation's tick {at}: the file is out of order"
    )]
    OutOfOrder { tick: u64, at: u64 },
}

/// Replays the recording at `path`, refusing a lossy one.
pub fn replay(path: impl AsRef<Path>) -> Result<ReplayReport, ReplayError> {
    replay_with(path, ReplayOptions::default())
}

/// [`replay`] with options.
pub fn replay_with(
    path: impl AsRef<Path>,
    options: ReplayOptions,
) -> Result<ReplayReport, ReplayError> {
    let path = path.as_ref();
    let lost_states = check_losses(Reader::open(path)?, options)?;
    run(Reader::open(path)?, lost_states)
}

/// [`replay_with`] on a recording in memory.
pub fn replay_bytes(bytes: &[u8], options: ReplayOptions) -> Result<ReplayReport, ReplayError> {
    let lost_states = check_losses(Reader::new(bytes)?, options)?;
    run(Reader::new(bytes)?, lost_states)
}

/// A first pass without decoding states: refuses the file before any stepping if it lost
/// what replay needs. Returns the states lost.
fn check_losses<R: Read>(reader: Reader<R>, options: ReplayOptions) -> Result<u64, ReplayError> {
    let mut reader = reader.skipping_states();
    while reader.next_entry()?.is_some() {}
    let lost = reader.lost();
    if lost.lost_critical() > 0 || (lost.lost_states > 0 && !options.allow_lost_states) {
        return Err(ReplayError::Lossy {
            commands: lost.lost_commands,
            step_failures: lost.lost_step_failures,
            states: lost.lost_states,
        });
    }
    Ok(lost.lost_states)
}

fn run<R: Read>(mut reader: Reader<R>, lost_states: u64) -> Result<ReplayReport, ReplayError> {
    let scene_record = reader.scene().clone();
    let scene = Scene::parse(&scene_record.text, &scene_record.name)?;
    let mut sim = scene.build();
    let mut report = ReplayReport {
        scene: scene_record.name,
        commands: 0,
        step_failures: 0,
        states_matched: 0,
        steps: 0,
        tick: 0,
        t: 0.0,
        complete: false,
        stopped_early: None,
        lost_states,
        mismatch: None,
    };
    while let Some(entry) = reader.next_entry()? {
        let tick = match &entry {
            Entry::Command(c) => c.tick,
            Entry::StepFailure(s) => s.tick,
            Entry::State(s) => s.tick,
        };
        let mut mismatch = advance(&mut sim, tick, &mut report.steps)?;
        if mismatch.is_none() {
            mismatch = match &entry {
                Entry::Command(c) => match apply_to_sim(&mut sim, &c.command) {
                    Ok(()) => {
                        report.commands += 1;
                        None
                    }
                    Err(e) => Some(Mismatch::CommandFailed {
                        tick,
                        command: serde_json::to_string(&c.command)
                            .unwrap_or_else(|_| format!("{:?}", c.command)),
                        reason: e.to_string(),
                    }),
                },
                Entry::StepFailure(s) => {
                    let m = fail_again(&mut sim, s);
                    if m.is_none() {
                        report.step_failures += 1;
                    }
                    m
                }
                Entry::State(s) => {
                    let m = compare(&sim, s);
                    if m.is_none() {
                        report.states_matched += 1;
                    }
                    m
                }
            };
        }
        if mismatch.is_some() {
            report.mismatch = mismatch;
            break;
        }
    }
    report.tick = sim.tick();
    report.t = sim.time();
    report.complete = reader.end().is_some();
    report.stopped_early = reader.stopped_early().map(str::to_string);
    Ok(report)
}

/// Steps until the simulation is at `tick`.
fn advance(
    sim: &mut Simulation,
    tick: u64,
    steps: &mut u64,
) -> Result<Option<Mismatch>, ReplayError> {
    if sim.tick() > tick {
        return Err(ReplayError::OutOfOrder {
            tick,
            at: sim.tick(),
        });
    }
    while sim.tick() < tick {
        if let Err(e) = sim.step() {
            return Ok(Some(Mismatch::StepFailed {
                tick: sim.tick(),
                reason: e.to_string(),
            }));
        }
        *steps += 1;
    }
    Ok(None)
}

/// Attempts the step that failed in the recording: it must fail the same way, or, for a step
/// the loop rolled back, go through and be rolled back the same way. (A failed step can leave
/// the integrator's controller changed, so the attempt is part of the history.)
fn fail_again(sim: &mut Simulation, recorded: &StepFailureRecord) -> Option<Mismatch> {
    if recorded.rolled_back {
        let (tick, t) = (sim.tick(), sim.time());
        let v3 = |p: &Vec3| [p.x, p.y, p.z];
        let x: Vec<[f64; 3]> = sim.x().iter().map(v3).collect();
        let v: Vec<[f64; 3]> = sim.v().iter().map(v3).collect();
        if let Err(e) = sim.step() {
            return Some(Mismatch::StepFailed {
                tick,
                reason: e.to_string(),
            });
        }
        sim.restore(tick, t, &x, &v);
        return None;
    }
    match sim.step() {
        Ok(_) => Some(Mismatch::StepSucceeded {
            tick: recorded.tick,
            recorded: recorded.reason.clone(),
        }),
        Err(e) => {
            let replayed = e.to_string();
            (replayed != recorded.reason).then(|| Mismatch::StepFailedDifferently {
                tick: recorded.tick,
                recorded: recorded.reason.clone(),
                replayed,
            })
        }
    }
}

/// The first float of the state that differs by its bits: `t`, then every position, then
/// every velocity.
fn compare(sim: &Simulation, recorded: &StateRecord) -> Option<Mismatch> {
    let tick = recorded.tick;
    let n = sim.x().len();
    if recorded.x.len() != n || recorded.v.len() != n {
        return Some(Mismatch::Particles {
            tick,
            recorded: recorded.x.len().max(recorded.v.len()),
            replayed: n,
        });
    }
    if recorded.t.to_bits() != sim.time().to_bits() {
        return Some(Mismatch::Value {
            tick,
            field: Field::T,
            particle: 0,
            axis: 0,
            recorded: recorded.t,
            replayed: sim.time(),
        });
    }
    let first = |field: Field, rec: &[[f64; 3]], now: &[Vec3]| {
        rec.iter()
            .zip(now)
            .enumerate()
            .find_map(|(particle, (r, p))| {
                (0..3)
                    .find(|&axis| r[axis].to_bits() != p[axis].to_bits())
                    .map(|axis| Mismatch::Value {
                        tick,
                        field,
                        particle,
                        axis,
                        recorded: r[axis],
                        replayed: p[axis],
                    })
            })
    };
    first(Field::X, &recorded.x, sim.x()).or_else(|| first(Field::V, &recorded.v, sim.v()))
}
