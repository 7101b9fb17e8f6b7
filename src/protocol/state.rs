//! What the daemon publishes at a steady rate: `P/state` (where every particle is) and
//! `P/stats` (how the stepping loop is doing).

use serde::{Deserialize, Serialize};

use super::Vec3;

/// `P/state`: positions (and velocities) of every particle at one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct State {
    pub tick: u64,
    pub t: f64,
    pub x: Vec<Vec3>,
    /// Present unless `publish.velocities = false`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v: Option<Vec<Vec3>>,
}

/// `P/stats`: how the stepping loop is doing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub tick: u64,
    pub t: f64,
    pub paused: bool,
    pub integrator: String,
    pub dt: f64,
    pub rtf_target: f64,
    /// Real-time factor measured over the last second of wall time.
    pub rtf: f64,
    /// Compute time of one step, microseconds.
    pub step_us: Quantiles,
    /// How late steps started against the schedule, microseconds.
    pub late_us: Quantiles,
    /// Steps that started a full period late.
    pub missed: u64,
    /// Steps that started too late to catch up, so the schedule was re-anchored and the
    /// simulated time fell behind the wall clock (a protocol addition, `stats.reanchored`).
    #[serde(default)]
    pub reanchored: u64,
    /// Derivative evaluations in the last step.
    pub deriv_evals: u64,
    /// Implicit integrators only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cg: Option<CgStats>,
    /// Implicit integrators only (a protocol addition, announced in `info.additions`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub newton: Option<NewtonStats>,
    pub energy: Energy,
    pub particles: u32,
    /// Scenes with constraints only (a protocol addition, `stats.constraints`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub constraints: Option<ConstraintStats>,
    /// The state publisher's counts (a protocol addition, `stats.states`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub states: Option<StateCounts>,
    /// The command queue (a protocol addition, `stats.queue`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub queue: Option<QueueStats>,
}

/// What waits in the command queue's two lanes now, and what each has refused since the
/// start because it was full: nothing shed goes uncounted.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct QueueStats {
    /// Force, drag and parameter commands waiting.
    pub commands: u64,
    /// Run-control commands waiting.
    pub control: u64,
    /// Force, drag and parameter commands refused for a full lane.
    pub refused_commands: u64,
    /// Run-control commands refused for a full lane.
    pub refused_control: u64,
    /// Force and parameter commands shed for being over `commands.rate_hz`.
    #[serde(default)]
    pub shed: u64,
}

/// Median, 99th percentile and maximum over a recent window.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Quantiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// Conjugate-gradient work in the last implicit step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CgStats {
    pub iters: u32,
    pub residual: f64,
}

/// Newton's work in the last implicit step, and how many steps so far ended unconverged.
/// An unconverged step is the best iterate Newton found when it reached its iterate cap or
/// its line search could make no more progress: the simulation goes on from it, and the
/// blow-up guard, not Newton, decides whether the state is a blow-up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NewtonStats {
    /// Newton iterates (linear solves) in the last step.
    pub iters: u32,
    /// Line-search trial points rejected in the last step.
    pub backtracks: u32,
    /// Whether the last step met `integrator.newton_tol`.
    pub converged: bool,
    /// The last step's residual relative to its impulse scale.
    pub residual: f64,
    /// Unconverged steps since the daemon started.
    pub unconverged: u64,
}

/// The constraint force of a scene with constraints (Witkin's method, or compliant ones):
/// what the last step's solve gave, and the degraded solves since the start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConstraintStats {
    /// |Q_hat|, the constraint force over all particles, from the last solve (N).
    pub force: f64,
    /// Conjugate-gradient iterations of the last step's constraint solves.
    pub iters: u32,
    /// The largest relative residual of the last step's constraint solves.
    pub residual: f64,
    /// Steps whose constraint solve fell short (CG broke down on a redundant or
    /// conflicting set, or hit `constraints.max_iter`) since the daemon started: marked,
    /// never a reason to stop.
    pub degraded: u64,
    /// The largest |C| of a hard constraint after the last step (m), the projection onto
    /// the constraints included: what the published state holds (a protocol addition,
    /// `stats.constraints.drift`, as are the next two).
    #[serde(default)]
    pub drift: f64,
    /// The same as the integrator left it, before the projection (m); `drift` itself when
    /// `constraints.project` is off.
    #[serde(default)]
    pub drift_unprojected: f64,
    /// The projection's Newton passes on the positions in the last step.
    #[serde(default)]
    pub projection_passes: u32,
}

/// What became of the states that were due: sent, or skipped because the publisher was a
/// period or more behind. A subscriber that counts what it receives sees from the
/// difference what the bus dropped (states are the one message that may be dropped).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StateCounts {
    /// States published since the start (one per state, in either encoding or both).
    pub published: u64,
    /// Due states never published, the publisher having fallen behind.
    pub skipped: u64,
}

/// Energy of the system.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Energy {
    pub kinetic: f64,
    pub potential: f64,
    pub total: f64,
}
