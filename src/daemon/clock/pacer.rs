//! Fixed-rate pacing of steps: when the next step may start, and which steps were missed.

use std::time::{Duration, Instant};

use super::{Clock, ClockError, MAX_PERIOD};

/// When a step started, measured against its schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepStart {
    /// The instant the step may start.
    pub at: Instant,
    /// How long after its deadline the step started (zero when on time, and always zero when
    /// running as fast as possible).
    pub late: Duration,
    /// Whether the step started a full period late or more.
    pub missed: bool,
    /// Whether it was too late to catch up, so the schedule was re-anchored at `at` (the
    /// simulated time fell behind the wall clock by the lateness).
    pub reanchored: bool,
}

/// Paces steps at a fixed period `dt / rtf` (docs/design.md, "Pacing").
///
/// [`Pacer::wait`] sleeps until `spin_margin` before the deadline, then spins to it. A step
/// that starts a full period late or more is counted as missed. A step that starts less than
/// the catch-up bound late ([`Pacer::with_catch_up`], at least one period) keeps the
/// schedule: the next deadline is one period after this one, so the steps after a short stall
/// run back to back until they are on time again, a burst of at most about bound / period
/// steps, and the long-run rate holds. A step later than that re-anchors the schedule at its
/// start and is counted as re-anchored: the loop does not burst to make up a long stall. With
/// no catch-up bound (the default) a step a period late re-anchors. With `rtf = 0` there is no
/// schedule and steps run back to back.
///
/// Re-anchoring (after a pause, a reset, a change of rate) starts the next step at once, but
/// never sooner than one period after the last step started: commands that re-anchor, however
/// many, cannot make the loop step faster than its rate.
#[derive(Debug, Clone)]
pub struct Pacer {
    period: Option<Duration>,
    spin_margin: Duration,
    /// The deadline of the next step; `None` until the first step (or after a restart), which
    /// starts at once and anchors the schedule.
    next: Option<Instant>,
    /// When the last paced step started.
    last: Option<Instant>,
    /// What `last` was before the last wait, for a boundary that takes no step
    /// ([`Pacer::took_no_step`]).
    before: Option<Instant>,
    /// Lateness below which the schedule is kept (never less than a period).
    catch_up: Duration,
    missed: u64,
    reanchored: u64,
}

impl Pacer {
    /// A pacer for simulated step `dt` (seconds) at real-time factor `rtf` (0 = as fast as
    /// possible).
    pub fn new(dt: f64, rtf: f64, spin_margin: Duration) -> Result<Self, ClockError> {
        Ok(Pacer {
            period: period(dt, rtf)?,
            spin_margin,
            next: None,
            last: None,
            before: None,
            catch_up: Duration::ZERO,
            missed: 0,
            reanchored: 0,
        })
    }

    /// Catches up stalls shorter than `bound` by stepping back to back (see [`Pacer`]).
    pub fn with_catch_up(mut self, bound: Duration) -> Self {
        self.catch_up = bound;
        self
    }

    /// Steps that re-anchored the schedule since the pacer was made.
    pub fn reanchored(&self) -> u64 {
        self.reanchored
    }

    /// The wall time between steps; `None` when running as fast as possible.
    pub fn period(&self) -> Option<Duration> {
        self.period
    }

    /// Steps counted as missed since the pacer was made.
    pub fn missed(&self) -> u64 {
        self.missed
    }

    /// The deadline of the next step, once the schedule is anchored.
    pub fn deadline(&self) -> Option<Instant> {
        self.next.filter(|_| self.period.is_some())
    }

    /// Changes `dt` or `rtf`; true if the period changed. A new period takes effect from the
    /// next step, which starts one new period after the last (or at once if that is past) and
    /// anchors a new schedule; the same period changes nothing. On an error nothing changes.
    pub fn set_rate(&mut self, dt: f64, rtf: f64) -> Result<bool, ClockError> {
        let period = period(dt, rtf)?;
        if period == self.period {
            return Ok(false);
        }
        self.period = period;
        self.next = None;
        Ok(true)
    }

    /// Forgets the schedule, e.g. after a pause, so that the time spent paused is not counted
    /// as lateness: the next step starts at once and anchors a new schedule.
    pub fn restart(&mut self) {
        self.next = None;
    }

    /// The boundary the last [`Pacer::wait`] returned for took no step (the loop paused or
    /// stopped there): the last step's start is the one before it, so a loop resumed within
    /// a period of that step waits for the rest of the period, not for a whole period more.
    /// A pause then costs the time paused, no more.
    pub fn took_no_step(&mut self) {
        self.last = self.before;
    }

    /// Blocks until the next step may start.
    pub fn wait<C: Clock + ?Sized>(&mut self, clock: &C) -> StepStart {
        let Some(period) = self.period else {
            return StepStart {
                at: clock.now(),
                late: Duration::ZERO,
                missed: false,
                reanchored: false,
            };
        };
        let Some(deadline) = self.next else {
            let mut at = clock.now();
            if let Some(earliest) = self.last.map(|last| last + period) {
                at = self.wait_until(clock, at, earliest);
            }
            self.next = Some(at + period);
            self.before = self.last;
            self.last = Some(at);
            return StepStart {
                at,
                late: Duration::ZERO,
                missed: false,
                reanchored: false,
            };
        };

        let now = self.wait_until(clock, clock.now(), deadline);
        self.before = self.last;
        self.last = Some(now);
        let late = now - deadline;
        let missed = late >= period;
        let reanchored = late >= period.max(self.catch_up);
        self.missed += u64::from(missed);
        if reanchored {
            self.reanchored += 1;
            self.next = Some(now + period);
        } else {
            self.next = Some(deadline + period);
        }
        StepStart {
            at: now,
            late,
            missed,
            reanchored,
        }
    }
}

impl Pacer {
    /// Sleeps until `spin_margin` before `deadline`, then spins to it; returns the time then.
    fn wait_until<C: Clock + ?Sized>(
        &self,
        clock: &C,
        mut now: Instant,
        deadline: Instant,
    ) -> Instant {
        if now < deadline {
            if let Some(wake) = deadline.checked_sub(self.spin_margin) {
                if now < wake {
                    clock.sleep(wake - now);
                    now = clock.now();
                }
            }
            while now < deadline {
                clock.spin();
                now = clock.now();
            }
        }
        now
    }
}

fn period(dt: f64, rtf: f64) -> Result<Option<Duration>, ClockError> {
    if !(dt.is_finite() && dt > 0.0) {
        return Err(ClockError::Dt(dt));
    }
    if !(rtf.is_finite() && rtf >= 0.0) {
        return Err(ClockError::Rtf(rtf));
    }
    if rtf == 0.0 {
        return Ok(None);
    }
    match Duration::try_from_secs_f64(dt / rtf) {
        Ok(p) if !p.is_zero() && p <= MAX_PERIOD => Ok(Some(p)),
        _ => Err(ClockError::Period { dt, rtf }),
    }
}

#[cfg(test)]
mod tests;
