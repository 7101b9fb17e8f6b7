//! `P/cmd/control`: running, pausing, stepping and resetting the simulation.

use serde::{Deserialize, Serialize};

use super::Error;

/// `P/cmd/control`: run control.
///
/// The argument-less commands are empty struct variants rather than unit variants on purpose:
/// serde ignores extra fields next to the tag of an internally tagged unit variant, so
/// `{op: "pause", typo: 1}` would pass unnoticed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum ControlCmd {
    Pause {},
    Resume {},
    /// Back to the scene's `t = 0`.
    Reset {},
    /// Only while paused.
    Step {
        #[serde(default = "one_step")]
        n: u64,
    },
    /// Run, then pause at the first tick with time `>= t`.
    RunUntil {
        t: f64,
    },
}

fn one_step() -> u64 {
    1
}

impl ControlCmd {
    /// Checks what can be checked without the loop's state: `n >= 1`, a finite `t`.
    pub fn validate(&self) -> Result<(), Error> {
        match self {
            ControlCmd::Step { n: 0 } => Err(Error::out_of_range("n must be at least 1")),
            ControlCmd::RunUntil { t } if !t.is_finite() => {
                Err(Error::out_of_range(format!("t must be finite, got {t}")))
            }
            _ => Ok(()),
        }
    }
}
