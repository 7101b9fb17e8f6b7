//! What a recording is made of, as writer and reader both see it: the format version, the
//! topic names and the payload of each topic.

use serde::{Deserialize, Serialize};

use super::RecordedCommand;

/// The version of the file layout the [`record`](super) module describes, in
/// [`SceneRecord::format`].
pub const FORMAT_VERSION: u32 = 1;

/// The MCAP header's profile.
pub const PROFILE: &str = "particled";

/// The message encoding of every channel replay reads.
pub const MESSAGE_ENCODING: &str = "msgpack";

/// Topic names.
pub mod topic {
    pub const SCENE: &str = "scene";
    pub const COMMAND: &str = "command";
    pub const STEP_FAILURE: &str = "step_failure";
    pub const STATE: &str = "state";
    pub const END: &str = "end";
    /// The Foxglove channels (JSON), which replay skips: the 3D scene,
    pub const VIEW: &str = "/scene";
    /// the frame it is drawn in,
    pub const TRANSFORM: &str = "/tf";
    /// and the figures to plot.
    pub const STATS: &str = "/stats";
}

/// The index of each topic in the arrays kept per topic (sequence numbers, records read).
pub(super) const COMMAND: usize = 0;
pub(super) const STEP_FAILURE: usize = 1;
pub(super) const STATE: usize = 2;

/// `scene`: what to build the simulation from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    /// [`FORMAT_VERSION`] of the writer.
    pub format: u32,
    /// What the scene was parsed as (the file name in its errors); pass it to
    /// [`Scene::parse`] with `text`.
    pub name: String,
    /// The scene TOML as the daemon read it.
    pub text: String,
    /// States are recorded at ticks divisible by this.
    pub every: u64,
    /// The particled version that wrote the file.
    pub version: String,
}

/// `command`: a command applied at the boundary before the step from `tick`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandRecord {
    pub tick: u64,
    pub t: f64,
    pub command: RecordedCommand,
}

/// `step_failure`: the step from `tick` did not stand, and the simulation is at `tick` again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepFailureRecord {
    pub tick: u64,
    pub t: f64,
    pub reason: String,
    /// False: the step returned an error and left the state as it was. True: the step went
    /// through, the loop rejected the result (a blow-up) and put the state before it back
    /// with [`Simulation::restore`]. Either way the attempt counts: it can leave the
    /// integrator's controller changed.
    #[serde(default)]
    pub rolled_back: bool,
}

/// `state`: positions and velocities of every particle at `tick`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateRecord {
    pub tick: u64,
    pub t: f64,
    pub x: Vec<[f64; 3]>,
    pub v: Vec<[f64; 3]>,
}

/// How many records of each kind were recorded and how many were dropped; also the `end`
/// record's payload.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    pub commands: u64,
    pub step_failures: u64,
    pub states: u64,
    pub lost_commands: u64,
    pub lost_step_failures: u64,
    pub lost_states: u64,
}

impl Counts {
    /// Every dropped record.
    pub fn lost(&self) -> u64 {
        self.lost_commands + self.lost_step_failures + self.lost_states
    }

    /// Dropped records that replay cannot do without.
    pub fn lost_critical(&self) -> u64 {
        self.lost_commands + self.lost_step_failures
    }
}
