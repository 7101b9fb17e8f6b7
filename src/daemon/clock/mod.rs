//! Time for the stepping loop: where it reads the time, fixed-rate pacing (`pacer`), the
//! measured real-time factor and latency quantiles (`meter`).

mod meter;
mod pacer;

use std::time::{Duration, Instant};

pub use meter::{QuantileWindow, RtfMeter};
pub use pacer::{Pacer, StepStart};

/// Where the pacer reads the time and how it waits.
///
/// The pacer's decisions (when to sleep, when a step is missed, where the schedule goes next)
/// depend only on what this returns, so tests drive them with a fake clock and assert exact
/// outcomes.
pub trait Clock {
    fn now(&self) -> Instant;

    /// Blocks for about `d` (possibly longer: the OS wakes sleepers late).
    fn sleep(&self, d: Duration);

    /// One turn of a busy wait.
    fn spin(&self) {
        std::hint::spin_loop();
    }
}

/// The monotonic clock of the OS, with `std::thread::sleep`.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> Instant {
        Instant::now()
    }

    fn sleep(&self, d: Duration) {
        std::thread::sleep(d);
    }
}

/// Why a rate cannot be paced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClockError {
    #[error("dt must be positive and finite, got {0}")]
    Dt(f64),
    #[error("rtf must be zero (as fast as possible) or positive and finite, got {0}")]
    Rtf(f64),
    #[error(
        "dt / rtf = {dt} / {rtf} is not a usable period (below 1 ns, or above {} s: the loop \
         answers commands only between steps)",
        MAX_PERIOD.as_secs_f64()
    )]
    Period { dt: f64, rtf: f64 },
}

/// The longest step period accepted. The loop takes commands only between steps, so a longer
/// period would leave it deaf (to `pause` and to shutdown too) for that long: `rtf = 1e-9`
/// would mean days.
pub const MAX_PERIOD: Duration = Duration::from_secs(1);
