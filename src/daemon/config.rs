//! The daemon's settings, read from `config/particled.toml`.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::protocol;

/// Where `particled run` looks for its settings when none is given.
pub const DEFAULT_PATH: &str = "config/particled.toml";

/// Everything the daemon layer can be told before it starts.
///
/// Every field has a default, so an empty file (or no file) is a valid configuration; an
/// unknown field is an error, so a typo does not silently fall back to a default. Errors name
/// the file and the field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Settings {
    /// First segment(s) of every key: keys are `<key_prefix>/<sim>/...`.
    pub key_prefix: String,
    /// The scene loaded when none is given on the command line, relative to the working
    /// directory.
    pub scene: PathBuf,
    pub publish: Publish,
    pub commands: Commands,
    pub pacing: Pacing,
    pub guard: GuardSettings,
}

/// What the stepping loop does about blow-ups.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuardSettings {
    /// A blow-up is energy above its reference plus the external work by more than this
    /// many times the scene's energy scale; 0 checks only for non-finite states.
    pub energy_factor: f64,
    /// What to do on a blow-up, after rolling back to the last good state.
    pub policy: BlowupPolicy,
    /// With `halve_dt`: how many halvings before giving up and pausing.
    pub max_halvings: u32,
}

/// The response to a blow-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BlowupPolicy {
    /// Pause at the last good state.
    Pause,
    /// Halve dt and go on from the last good state (pausing after `max_halvings`).
    HalveDt,
}

impl Default for GuardSettings {
    fn default() -> Self {
        GuardSettings {
            energy_factor: 100.0,
            policy: BlowupPolicy::Pause,
            max_halvings: 8,
        }
    }
}

/// What the daemon publishes, and how often.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Publish {
    /// Rate of `P/state`, in Hz of wall time.
    pub state_hz: f64,
    /// Whether `State` carries velocities (`v`).
    pub velocities: bool,
    /// Rate of `P/stats`, in Hz of wall time.
    pub stats_hz: f64,
    /// Whether the daemon's Zenoh session lets messages wait to be batched with later ones
    /// (Zenoh's `transport/link/tx/queue/batching/enabled`, set from this). Off, each state,
    /// event and reply is written as it comes: Zenoh's batching holds a message back for up
    /// to `batching/time_limit` on its millisecond timer, which at a 1 kHz step adds a
    /// period to a state now and then.
    pub batching: bool,
}

/// Limits on incoming commands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Commands {
    /// Commands waiting for the next step boundary; beyond it a command is rejected, not
    /// queued.
    pub queue_capacity: usize,
    /// Run-control commands (pause, resume, reset, step, run_until) waiting: a lane of its
    /// own, which a flood of force and parameter commands cannot fill.
    pub control_capacity: usize,
    /// Commands applied at one step boundary; the rest wait for the next one, so a flood of
    /// commands cannot stall stepping (a waiting control command is reached at once).
    pub max_per_step: usize,
    /// Client forces (by id) at once, and impulses queued for one step; a new one past it
    /// is refused with `incorrect_state`.
    pub max_forces: usize,
    /// Largest accepted payload; a larger one is rejected before decoding.
    pub max_payload_bytes: usize,
    /// Refusals of one key with one code published one by one within a window; the rest of
    /// the window's are counted and published as one summary event when it closes.
    pub rejection_burst: u32,
    /// That window, in milliseconds.
    pub rejection_window_ms: u64,
    /// Commands a second accepted on each of `cmd/force` and `cmd/param` (puts and gets;
    /// a drag's coalesced stream of targets is not limited), in bursts of up to
    /// `rate_burst`; past it a command is shed: refused at once, like a full queue, and
    /// counted in `stats.queue.shed`. 0: no limit.
    pub rate_hz: f64,
    /// The burst a client may send at once before the rate applies (at least 1).
    pub rate_burst: u32,
}

/// How the stepping loop keeps time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Pacing {
    /// How long before a step's deadline the loop stops sleeping and starts spinning, in
    /// microseconds: the OS wakes a sleeper late by up to about this much.
    pub spin_margin_us: u64,
    /// The stepping thread's scheduling class.
    pub priority: Priority,
    /// A stall shorter than this many milliseconds (a preempted or descheduled stepping
    /// thread) is caught up by stepping back to back, so the long-run rtf holds; a longer one
    /// re-anchors the schedule and is counted in `stats.reanchored`. 0: a step a full period
    /// late re-anchors.
    pub catch_up_ms: u64,
}

/// How the OS schedules the stepping thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Priority {
    /// An ordinary thread: it shares the cores with everything else on the machine.
    #[default]
    Normal,
    /// Real-time FIFO scheduling (Linux `SCHED_FIFO`, priority 10): the stepping thread runs
    /// as soon as it wakes, ahead of ordinary threads, so other processes' load (a flooding
    /// client on the same cores, a build) does not delay its steps. Needs CAP_SYS_NICE (or
    /// root); without it the daemon says so and runs at normal priority.
    Realtime,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            key_prefix: "particled".to_owned(),
            scene: PathBuf::from("config/scenes/particle_on_line.toml"),
            publish: Publish::default(),
            commands: Commands::default(),
            pacing: Pacing::default(),
            guard: GuardSettings::default(),
        }
    }
}

impl Default for Publish {
    fn default() -> Self {
        Publish {
            state_hz: 60.0,
            velocities: true,
            stats_hz: 10.0,
            batching: false,
        }
    }
}

impl Default for Commands {
    fn default() -> Self {
        Commands {
            queue_capacity: 1024,
            control_capacity: 64,
            max_per_step: 64,
            max_forces: crate::sim::force::DEFAULT_USER_FORCE_LIMIT,
            max_payload_bytes: 65536,
            rejection_burst: 64,
            rejection_window_ms: 100,
            rate_hz: 5000.0,
            rate_burst: 256,
        }
    }
}

impl Default for Pacing {
    fn default() -> Self {
        Pacing {
            spin_margin_us: 100,
            priority: Priority::Normal,
            catch_up_ms: 20,
        }
    }
}

/// The longest catch-up bound accepted: past it a stall would be made up by a burst of steps
/// that clients would see as the simulation racing.
const MAX_CATCH_UP_MS: u64 = 1_000;

/// The longest spin margin accepted: beyond it the loop would spin most of any sensible period.
const MAX_SPIN_MARGIN_US: u64 = 100_000;

/// Why settings could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The text is not TOML, a field has the wrong type, or a field is unknown; the message
    /// gives the line, the column and the field.
    #[error("{}: {message}", path.display())]
    Parse { path: PathBuf, message: String },

    #[error("{}: {field}: {reason}", path.display())]
    Invalid {
        path: PathBuf,
        field: &'static str,
        reason: String,
    },
}

impl Settings {
    /// Reads and validates the settings in `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// Parses and validates `text`; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Self, ConfigError> {
        let settings: Settings = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        settings.validate(origin)?;
        Ok(settings)
    }

    /// Checks the values that the types alone do not; `origin` names the file in errors.
    pub fn validate(&self, origin: &Path) -> Result<(), ConfigError> {
        let invalid = |field, reason: String| ConfigError::Invalid {
            path: origin.to_owned(),
            field,
            reason,
        };
        protocol::check_key_prefix(&self.key_prefix)
            .map_err(|e| invalid("key_prefix", e.to_string()))?;
        if self.scene.as_os_str().is_empty() {
            return Err(invalid("scene", "must not be empty".to_owned()));
        }
        positive_rate(self.publish.state_hz).map_err(|r| invalid("publish.state_hz", r))?;
        positive_rate(self.publish.stats_hz).map_err(|r| invalid("publish.stats_hz", r))?;
        at_least_one(self.commands.queue_capacity)
            .map_err(|r| invalid("commands.queue_capacity", r))?;
        at_least_one(self.commands.control_capacity)
            .map_err(|r| invalid("commands.control_capacity", r))?;
        at_least_one(self.commands.max_forces).map_err(|r| invalid("commands.max_forces", r))?;
        at_least_one(self.commands.max_per_step)
            .map_err(|r| invalid("commands.max_per_step", r))?;
        at_least_one(self.commands.max_payload_bytes)
            .map_err(|r| invalid("commands.max_payload_bytes", r))?;
        if !(1..=60_000).contains(&self.commands.rejection_window_ms) {
            return Err(invalid(
                "commands.rejection_window_ms",
                format!(
                    "must be 1 to 60000, got {}",
                    self.commands.rejection_window_ms
                ),
            ));
        }
        if !(self.guard.energy_factor.is_finite() && self.guard.energy_factor >= 0.0) {
            return Err(invalid(
                "guard.energy_factor",
                format!(
                    "must be a non-negative number (0 turns the energy check off), got {}",
                    self.guard.energy_factor
                ),
            ));
        }
        if self.pacing.spin_margin_us > MAX_SPIN_MARGIN_US {
            return Err(invalid(
                "pacing.spin_margin_us",
                format!(
                    "must be at most {MAX_SPIN_MARGIN_US}, got {}",
                    self.pacing.spin_margin_us
                ),
            ));
        }
        if !(self.commands.rate_hz.is_finite() && self.commands.rate_hz >= 0.0) {
            return Err(invalid(
                "commands.rate_hz",
                format!(
                    "must be a non-negative number (0: no limit), got {}",
                    self.commands.rate_hz
                ),
            ));
        }
        if self.commands.rate_burst == 0 {
            return Err(invalid(
                "commands.rate_burst",
                "must be at least 1, got 0".to_string(),
            ));
        }
        if self.pacing.catch_up_ms > MAX_CATCH_UP_MS {
            return Err(invalid(
                "pacing.catch_up_ms",
                format!(
                    "must be at most {MAX_CATCH_UP_MS}, got {}",
                    self.pacing.catch_up_ms
                ),
            ));
        }
        Ok(())
    }

    /// Time between two `P/state` publications.
    pub fn state_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.publish.state_hz)
    }

    /// Time between two `P/stats` publications.
    pub fn stats_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.publish.stats_hz)
    }

    /// [`Commands::rejection_window_ms`] as a duration.
    pub fn rejection_window(&self) -> Duration {
        Duration::from_millis(self.commands.rejection_window_ms)
    }

    /// [`Pacing::catch_up_ms`] as a duration.
    pub fn catch_up(&self) -> Duration {
        Duration::from_millis(self.pacing.catch_up_ms)
    }

    /// [`Pacing::spin_margin_us`] as a duration.
    pub fn spin_margin(&self) -> Duration {
        Duration::from_micros(self.pacing.spin_margin_us)
    }
}

fn positive_rate(hz: f64) -> Result<(), String> {
    if hz.is_finite() && hz > 0.0 {
        Ok(())
    } else {
        Err(format!("must be a positive number of Hz, got {}", Hz(hz)))
    }
}

fn at_least_one(n: usize) -> Result<(), String> {
    if n >= 1 {
        Ok(())
    } else {
        Err("must be at least 1, got 0".to_owned())
    }
}

/// Prints a rate as TOML would write it.
struct Hz(f64);

impl fmt::Display for Hz {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_nan() {
            f.write_str("nan")
        } else {
            write!(f, "{}", self.0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn origin() -> &'static Path {
        Path::new("test.toml")
    }

    fn parse(text: &str) -> Result<Settings, ConfigError> {
        Settings::from_toml(text, origin())
    }

    #[test]
    fn the_shipped_file_holds_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(DEFAULT_PATH);
        let settings = Settings::load(&path).expect("config/particled.toml loads");
        assert_eq!(settings, Settings::default());
    }

    #[test]
    fn an_empty_file_is_the_defaults() {
        assert_eq!(parse("").expect("empty is valid"), Settings::default());
    }

    #[test]
    fn defaults_match_the_design() {
        let s = Settings::default();
        assert_eq!(s.key_prefix, "particled");
        assert_eq!(s.scene, Path::new("config/scenes/particle_on_line.toml"));
        assert_eq!(s.publish.state_hz, 60.0);
        assert!(s.publish.velocities);
        assert_eq!(s.publish.stats_hz, 10.0);
        assert_eq!(s.commands.queue_capacity, 1024);
        assert_eq!(s.commands.max_per_step, 64);
        assert_eq!(s.commands.max_payload_bytes, 65536);
        assert_eq!(s.spin_margin(), Duration::from_micros(100));
        assert_eq!(s.stats_period(), Duration::from_millis(100));
        s.validate(origin()).expect("defaults are valid");
    }

    #[test]
    fn fields_override_defaults_one_by_one() {
        let s = parse(
            r#"
            key_prefix = "lab/particled"
            [publish]
            state_hz = 30        # an integer is fine for a rate
            velocities = false
            "#,
        )
        .expect("valid");
        assert_eq!(s.key_prefix, "lab/particled");
        assert_eq!(s.publish.state_hz, 30.0);
        assert!(!s.publish.velocities);
        assert_eq!(
            s.publish.stats_hz, 10.0,
            "untouched fields keep their default"
        );
        assert_eq!(s.commands, Commands::default());
    }

    #[test]
    fn unknown_fields_are_named_with_file_and_line() {
        let err = parse("[publish]\nstate_hx = 30\n").expect_err("typo");
        let message = err.to_string();
        assert!(matches!(err, ConfigError::Parse { .. }));
        assert!(message.starts_with("test.toml: "), "{message}");
        assert!(message.contains("unknown field `state_hx`"), "{message}");
        assert!(message.contains("line 2"), "{message}");

        let err = parse("[pacing]\nspin_margin_ms = 1\n").expect_err("wrong unit");
        assert!(err.to_string().contains("spin_margin_ms"), "{err}");

        let err = parse("[zenoh]\nmode = \"peer\"\n").expect_err("unknown table");
        assert!(err.to_string().contains("unknown field `zenoh`"), "{err}");
    }

    #[test]
    fn wrong_types_are_named() {
        let err = parse("[commands]\nqueue_capacity = \"big\"\n").expect_err("string");
        let message = err.to_string();
        assert!(message.contains("queue_capacity"), "{message}");
        assert!(message.contains("invalid type"), "{message}");

        let err = parse("[commands]\nmax_per_step = -1\n").expect_err("negative");
        assert!(err.to_string().contains("max_per_step"), "{err}");
    }

    #[test]
    fn invalid_values_name_the_field() {
        let cases = [
            (
                "[publish]\nstate_hz = 0\n",
                "test.toml: publish.state_hz: must be a positive number of Hz, got 0",
            ),
            (
                "[publish]\nstats_hz = nan\n",
                "test.toml: publish.stats_hz: must be a positive number of Hz, got nan",
            ),
            (
                "[publish]\nstats_hz = -inf\n",
                "test.toml: publish.stats_hz: must be a positive number of Hz, got -inf",
            ),
            (
                "[commands]\nqueue_capacity = 0\n",
                "test.toml: commands.queue_capacity: must be at least 1, got 0",
            ),
            (
                "[commands]\nmax_per_step = 0\n",
                "test.toml: commands.max_per_step: must be at least 1, got 0",
            ),
            (
                "[commands]\nmax_payload_bytes = 0\n",
                "test.toml: commands.max_payload_bytes: must be at least 1, got 0",
            ),
            (
                "[pacing]\nspin_margin_us = 100001\n",
                "test.toml: pacing.spin_margin_us: must be at most 100000, got 100001",
            ),
            (
                "[pacing]\ncatch_up_ms = 1001\n",
                "test.toml: pacing.catch_up_ms: must be at most 1000, got 1001",
            ),
            (
                "[commands]\nrate_hz = -1.0\n",
                "test.toml: commands.rate_hz: must be a non-negative number (0: no limit), got -1",
            ),
            (
                "[commands]\nrate_hz = nan\n",
                "test.toml: commands.rate_hz: must be a non-negative number (0: no limit), got NaN",
            ),
            (
                "[commands]\nrate_burst = 0\n",
                "test.toml: commands.rate_burst: must be at least 1, got 0",
            ),
            ("scene = \"\"\n", "test.toml: scene: must not be empty"),
        ];
        for (text, expected) in cases {
            let err = parse(text).expect_err(text);
            assert!(matches!(err, ConfigError::Invalid { .. }), "{err}");
            assert_eq!(err.to_string(), expected);
        }
        for prefix in ["", "a/*", "a//b", "a/", "@x", "a?b"] {
            let err = parse(&format!("key_prefix = {prefix:?}\n")).expect_err(prefix);
            assert!(
                matches!(
                    err,
                    ConfigError::Invalid {
                        field: "key_prefix",
                        ..
                    }
                ),
                "{prefix:?}: {err}"
            );
        }
    }

    #[test]
    fn a_missing_file_is_named() {
        let err = Settings::load(Path::new("/nonexistent/particled.toml")).expect_err("missing");
        assert!(matches!(err, ConfigError::Read { .. }));
        assert!(
            err.to_string()
                .starts_with("/nonexistent/particled.toml: cannot read"),
            "{err}"
        );
    }
}
