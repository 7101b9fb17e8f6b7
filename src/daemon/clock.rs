//! Time for the stepping loop: fixed-rate pacing, measured real-time factor, latency quantiles.

use std::time::{Duration, Instant};

use super::protocol::Quantiles;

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

/// When a step started, measured against its schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepStart {
    /// The instant the step may start.
    pub at: Instant,
    /// How long after its deadline the step started (zero when on time, and always zero when
    /// running as fast as possible).
    pub late: Duration,
    /// Whether the step started a full period late, so the schedule was re-anchored at `at`.
    pub missed: bool,
}

/// Paces steps at a fixed period `dt / rtf` (DESIGN.md, "Pacing").
///
/// [`Pacer::wait`] sleeps until `spin_margin` before the deadline, then spins to it. A step
/// that starts within a period of its deadline keeps the schedule (the next deadline is one
/// period after this one), so occasional lateness is absorbed. A step that starts a full
/// period late or more is counted as missed and the schedule is re-anchored at its start: the
/// loop never bursts to catch up. With `rtf = 0` there is no schedule and steps run back to
/// back.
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
    missed: u64,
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
            missed: 0,
        })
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

    /// Blocks until the next step may start.
    pub fn wait<C: Clock + ?Sized>(&mut self, clock: &C) -> StepStart {
        let Some(period) = self.period else {
            return StepStart {
                at: clock.now(),
                late: Duration::ZERO,
                missed: false,
            };
        };
        let Some(deadline) = self.next else {
            let mut at = clock.now();
            if let Some(earliest) = self.last.map(|last| last + period) {
                at = self.wait_until(clock, at, earliest);
            }
            self.next = Some(at + period);
            self.last = Some(at);
            return StepStart {
                at,
                late: Duration::ZERO,
                missed: false,
            };
        };

        let now = self.wait_until(clock, clock.now(), deadline);
        self.last = Some(now);
        let late = now - deadline;
        let missed = late >= period;
        if missed {
            self.missed += 1;
            self.next = Some(now + period);
        } else {
            self.next = Some(deadline + period);
        }
        StepStart {
            at: now,
            late,
            missed,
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

/// A fixed-capacity ring of the most recent values; pushing never allocates.
#[derive(Debug, Clone)]
struct Ring<T> {
    items: Vec<T>,
    capacity: usize,
    /// Index of the oldest item once the ring is full.
    head: usize,
}

impl<T: Copy> Ring<T> {
    fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Ring {
            items: Vec::with_capacity(capacity),
            capacity,
            head: 0,
        }
    }

    fn push(&mut self, item: T) {
        if self.items.len() < self.capacity {
            self.items.push(item);
        } else {
            self.items[self.head] = item;
            self.head = (self.head + 1) % self.capacity;
        }
    }

    fn len(&self) -> usize {
        self.items.len()
    }

    /// Oldest first.
    fn iter(&self) -> impl Iterator<Item = &T> {
        let (newer, older) = self.items.split_at(self.head);
        older.iter().chain(newer)
    }

    fn newest(&self) -> Option<&T> {
        if self.items.len() < self.capacity {
            self.items.last()
        } else {
            self.items
                .get((self.head + self.capacity - 1) % self.capacity)
        }
    }

    fn as_slice(&self) -> &[T] {
        &self.items
    }

    fn clear(&mut self) {
        self.items.clear();
        self.head = 0;
    }
}

/// The real-time factor actually achieved: simulated time over wall time, across the last
/// `window` of wall time.
///
/// It keeps a fixed number of samples spaced `window / 64` apart, so its cost and memory do
/// not depend on the step rate, and the measured span is within one spacing of `window`.
/// Clear it when simulated time jumps or stops on purpose (reset, pause).
#[derive(Debug, Clone)]
pub struct RtfMeter {
    window: Duration,
    spacing: Duration,
    samples: Ring<(Instant, f64)>,
    latest: Option<(Instant, f64)>,
}

impl RtfMeter {
    /// Samples kept per window; the ring holds two windows so one is always covered.
    const SAMPLES_PER_WINDOW: u32 = 64;

    pub fn new(window: Duration) -> Self {
        RtfMeter {
            window,
            spacing: window / Self::SAMPLES_PER_WINDOW,
            samples: Ring::new(2 * Self::SAMPLES_PER_WINDOW as usize),
            latest: None,
        }
    }

    /// Notes that simulated time was `t` at wall instant `wall` (call after every step).
    pub fn record(&mut self, wall: Instant, t: f64) {
        self.latest = Some((wall, t));
        let due = match self.samples.newest() {
            None => true,
            Some(&(last, _)) => wall.saturating_duration_since(last) >= self.spacing,
        };
        if due {
            self.samples.push((wall, t));
        }
    }

    /// Simulated seconds per wall second over the window ending at the latest record; `None`
    /// until two records span some wall time.
    pub fn rtf(&self) -> Option<f64> {
        let (now, t) = self.latest?;
        let since = now.checked_sub(self.window);
        let &(start, t0) = self
            .samples
            .iter()
            .find(|(wall, _)| since.is_none_or(|s| *wall >= s))?;
        let span = now.saturating_duration_since(start);
        if span.is_zero() {
            return None;
        }
        Some((t - t0) / span.as_secs_f64())
    }

    pub fn clear(&mut self) {
        self.samples.clear();
        self.latest = None;
    }
}

/// Median, 99th percentile and maximum of the most recent `capacity` samples (nearest-rank
/// quantiles). Recording is O(1) and never allocates; [`QuantileWindow::summary`] sorts a
/// scratch copy held by the window.
#[derive(Debug, Clone)]
pub struct QuantileWindow {
    samples: Ring<f64>,
    scratch: Vec<f64>,
}

impl QuantileWindow {
    /// A window of the last `capacity` samples (at least 1).
    pub fn new(capacity: usize) -> Self {
        let samples = Ring::new(capacity);
        let scratch = Vec::with_capacity(samples.capacity);
        QuantileWindow { samples, scratch }
    }

    /// Adds a sample; a NaN is ignored.
    pub fn record(&mut self, x: f64) {
        if !x.is_nan() {
            self.samples.push(x);
        }
    }

    /// Adds a duration as microseconds (the unit of `Stats`).
    pub fn record_micros(&mut self, d: Duration) {
        self.record(d.as_secs_f64() * 1e6);
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.len() == 0
    }

    /// The quantiles of the samples in the window; all zero when it is empty.
    pub fn summary(&mut self) -> Quantiles {
        self.scratch.clear();
        self.scratch.extend_from_slice(self.samples.as_slice());
        self.scratch.sort_unstable_by(f64::total_cmp);
        let Some(&max) = self.scratch.last() else {
            return Quantiles::default();
        };
        Quantiles {
            p50: nearest_rank(&self.scratch, 0.50),
            p99: nearest_rank(&self.scratch, 0.99),
            max,
        }
    }

    pub fn clear(&mut self) {
        self.samples.clear();
    }
}

/// The smallest sample with at least a fraction `q` of the samples at or below it.
fn nearest_rank(sorted: &[f64], q: f64) -> f64 {
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::{Cell, RefCell};

    /// A clock that only moves when told to: `sleep` advances it by the requested time plus a
    /// configurable oversleep, `spin` by one microsecond.
    struct FakeClock {
        origin: Instant,
        elapsed: Cell<Duration>,
        oversleep: Cell<Duration>,
        sleeps: RefCell<Vec<Duration>>,
        spins: Cell<u32>,
    }

    const SPIN: Duration = Duration::from_micros(1);

    impl FakeClock {
        fn new() -> Self {
            FakeClock {
                origin: Instant::now(),
                elapsed: Cell::new(Duration::ZERO),
                oversleep: Cell::new(Duration::ZERO),
                sleeps: RefCell::new(Vec::new()),
                spins: Cell::new(0),
            }
        }

        /// Simulates work (a step's computation) taking `d`.
        fn advance(&self, d: Duration) {
            self.elapsed.set(self.elapsed.get() + d);
        }

        /// Time since the clock was made.
        fn at(&self, instant: Instant) -> Duration {
            instant - self.origin
        }

        fn take_sleeps(&self) -> Vec<Duration> {
            self.sleeps.take()
        }

        fn take_spins(&self) -> u32 {
            self.spins.replace(0)
        }
    }

    impl Clock for FakeClock {
        fn now(&self) -> Instant {
            self.origin + self.elapsed.get()
        }

        fn sleep(&self, d: Duration) {
            self.sleeps.borrow_mut().push(d);
            self.advance(d + self.oversleep.get());
        }

        fn spin(&self) {
            self.spins.set(self.spins.get() + 1);
            self.advance(SPIN);
        }
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn us(n: u64) -> Duration {
        Duration::from_micros(n)
    }

    /// A 10 ms period (dt = 5 ms at half speed) with a 500 us spin margin.
    fn pacer() -> Pacer {
        Pacer::new(0.005, 0.5, us(500)).expect("valid rate")
    }

    #[test]
    fn the_period_is_dt_over_rtf() {
        assert_eq!(pacer().period(), Some(ms(10)));
        let fast = Pacer::new(0.001, 0.0, us(500)).expect("valid");
        assert_eq!(fast.period(), None);
        assert_eq!(
            Pacer::new(0.01, 2.0, us(0)).expect("valid").period(),
            Some(ms(5))
        );
    }

    #[test]
    fn unusable_rates_are_rejected() {
        assert_eq!(Pacer::new(0.0, 1.0, us(0)).err(), Some(ClockError::Dt(0.0)));
        assert_eq!(
            Pacer::new(-1.0, 1.0, us(0)).err(),
            Some(ClockError::Dt(-1.0))
        );
        assert!(matches!(
            Pacer::new(f64::NAN, 1.0, us(0)),
            Err(ClockError::Dt(_))
        ));
        assert_eq!(
            Pacer::new(0.01, -1.0, us(0)).err(),
            Some(ClockError::Rtf(-1.0))
        );
        assert!(matches!(
            Pacer::new(0.01, f64::INFINITY, us(0)),
            Err(ClockError::Rtf(_))
        ));
        assert!(matches!(
            Pacer::new(1e-12, 1e6, us(0)),
            Err(ClockError::Period { .. })
        ));
        assert!(matches!(
            Pacer::new(1.0, 1e-300, us(0)),
            Err(ClockError::Period { .. })
        ));
        assert_eq!(
            Pacer::new(0.01, 0.01, us(0)).unwrap().period(),
            Some(MAX_PERIOD)
        );
    }

    /// A `param set rtf = 1e-4` at dt = 1 ms was accepted, and the loop then slept 10 s
    /// between steps without looking at its queue: `pause`, `info` and shutdown all waited.
    #[test]
    fn regression_a_period_longer_than_a_second_is_refused() {
        for (dt, rtf) in [(0.001, 1e-4), (0.001, 1e-9), (1.0, 0.5), (0.001, 1e-16)] {
            assert_eq!(
                Pacer::new(dt, rtf, us(0)).err(),
                Some(ClockError::Period { dt, rtf }),
                "{dt} / {rtf}"
            );
        }
        let mut p = pacer();
        assert!(p.set_rate(0.001, 1e-4).is_err());
        assert_eq!(p.period(), Some(ms(10)), "a refused rate changes nothing");

        let mut p = pacer();
        assert!(p.set_rate(0.01, -2.0).is_err());
        assert_eq!(p.period(), Some(ms(10)), "a rejected rate changes nothing");
    }

    #[test]
    fn the_first_step_starts_at_once_and_anchors_the_schedule() {
        let clock = FakeClock::new();
        clock.advance(ms(3));
        let mut p = pacer();
        let start = p.wait(&clock);
        assert_eq!(clock.at(start.at), ms(3));
        assert_eq!(start.late, Duration::ZERO);
        assert!(!start.missed);
        assert!(clock.take_sleeps().is_empty());
        assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(13)));
    }

    #[test]
    fn an_on_time_step_sleeps_to_the_margin_then_spins_to_the_deadline() {
        let clock = FakeClock::new();
        let mut p = pacer();
        p.wait(&clock);
        clock.advance(ms(2)); // the step's computation

        let start = p.wait(&clock);
        assert_eq!(clock.take_sleeps(), vec![ms(10) - ms(2) - us(500)]);
        assert_eq!(clock.take_spins(), 500, "500 us of 1 us spins");
        assert_eq!(clock.at(start.at), ms(10));
        assert_eq!(start.late, Duration::ZERO);
        assert!(!start.missed);
        assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(20)));
    }

    #[test]
    fn inside_the_margin_the_pacer_only_spins() {
        let clock = FakeClock::new();
        let mut p = pacer();
        p.wait(&clock);
        clock.advance(us(9_800));
        let start = p.wait(&clock);
        assert!(clock.take_sleeps().is_empty());
        assert_eq!(clock.take_spins(), 200);
        assert_eq!(clock.at(start.at), ms(10));
    }

    #[test]
    fn without_a_margin_the_pacer_only_sleeps() {
        let clock = FakeClock::new();
        let mut p = Pacer::new(0.01, 1.0, Duration::ZERO).expect("valid");
        p.wait(&clock);
        clock.advance(ms(4));
        let start = p.wait(&clock);
        assert_eq!(clock.take_sleeps(), vec![ms(6)]);
        assert_eq!(clock.take_spins(), 0);
        assert_eq!(clock.at(start.at), ms(10));
    }

    #[test]
    fn oversleeping_makes_a_step_late_but_keeps_the_schedule() {
        let clock = FakeClock::new();
        let mut p = pacer();
        p.wait(&clock);
        clock.oversleep.set(ms(3));
        clock.advance(ms(1));

        let start = p.wait(&clock);
        // Slept 8.5 ms + 3 ms from 1 ms: woke at 12.5 ms, 2.5 ms after the deadline.
        assert_eq!(clock.at(start.at), us(12_500));
        assert_eq!(start.late, us(2_500));
        assert!(!start.missed);
        assert_eq!(clock.take_spins(), 0);
        assert_eq!(
            p.deadline().map(|d| clock.at(d)),
            Some(ms(20)),
            "a late step does not move the schedule"
        );
        assert_eq!(p.missed(), 0);
    }

    #[test]
    fn a_step_a_full_period_late_is_missed_and_reanchors_without_bursting() {
        let clock = FakeClock::new();
        let mut p = pacer();
        p.wait(&clock); // t = 0, next deadline 10 ms
        clock.advance(ms(25)); // an overrun: 15 ms past the deadline

        let start = p.wait(&clock);
        assert_eq!(clock.at(start.at), ms(25));
        assert_eq!(start.late, ms(15));
        assert!(start.missed);
        assert_eq!(p.missed(), 1);
        assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(35)));

        // The next step waits a whole period instead of running at once for the deadlines at
        // 20 and 30 ms it skipped.
        clock.advance(ms(1));
        let start = p.wait(&clock);
        assert_eq!(clock.at(start.at), ms(35));
        assert_eq!(start.late, Duration::ZERO);
        assert!(!start.missed);
        assert_eq!(p.missed(), 1);
    }

    #[test]
    fn exactly_one_period_late_counts_as_missed() {
        let clock = FakeClock::new();
        let mut p = pacer();
        p.wait(&clock);
        clock.advance(ms(20));
        let start = p.wait(&clock);
        assert_eq!(start.late, ms(10));
        assert!(start.missed);
        assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(30)));
    }

    #[test]
    fn just_under_a_period_late_is_not_missed_and_the_next_step_follows_at_once() {
        let clock = FakeClock::new();
        let mut p = pacer();
        p.wait(&clock);
        clock.advance(us(19_999));
        let start = p.wait(&clock);
        assert_eq!(start.late, us(9_999));
        assert!(!start.missed);
        assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(20)));

        // That deadline is 1 us away: a short spin, not a burst of several steps.
        let start = p.wait(&clock);
        assert_eq!(clock.at(start.at), ms(20));
        assert_eq!(clock.take_spins(), 1);
        assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(30)));
    }

    #[test]
    fn a_steady_overrun_misses_every_other_step() {
        // 15 ms of work per 10 ms period: late by 5 ms, then by 10 ms (missed, re-anchored).
        let clock = FakeClock::new();
        let mut p = pacer();
        p.wait(&clock);
        let mut outcomes = Vec::new();
        for _ in 0..6 {
            clock.advance(ms(15));
            let s = p.wait(&clock);
            outcomes.push((s.late, s.missed));
        }
        assert_eq!(
            outcomes,
            vec![
                (ms(5), false),
                (ms(10), true),
                (ms(5), false),
                (ms(10), true),
                (ms(5), false),
                (ms(10), true),
            ]
        );
        assert_eq!(p.missed(), 3);
    }

    #[test]
    fn as_fast_as_possible_never_waits_and_is_never_late() {
        let clock = FakeClock::new();
        let mut p = Pacer::new(0.001, 0.0, us(500)).expect("valid");
        for i in 0..5 {
            clock.advance(ms(i));
            let s = p.wait(&clock);
            assert_eq!(s.late, Duration::ZERO);
            assert!(!s.missed);
        }
        assert!(clock.take_sleeps().is_empty());
        assert_eq!(clock.take_spins(), 0);
        assert_eq!(p.missed(), 0);
        assert_eq!(p.deadline(), None);
    }

    #[test]
    fn restart_after_a_pause_counts_no_lateness() {
        let clock = FakeClock::new();
        let mut p = pacer();
        p.wait(&clock);
        clock.advance(ms(5_000)); // paused for five seconds
        p.restart();
        let s = p.wait(&clock);
        assert_eq!(s.late, Duration::ZERO);
        assert!(!s.missed);
        assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(5_010)));
    }

    /// A client flooding `param set` used to re-anchor the schedule at every step boundary,
    /// and each re-anchored step started at once: at 1 kHz the loop ran at 1.9 kHz.
    #[test]
    fn regression_re_anchoring_never_steps_faster_than_the_rate() {
        let clock = FakeClock::new();
        let mut p = pacer(); // 10 ms
        let first = p.wait(&clock);
        let mut previous = first.at;
        for i in 0..20 {
            clock.advance(ms(1)); // the step's work
            match i % 3 {
                0 => p.restart(),
                1 => assert!(!p.set_rate(0.005, 0.5).expect("valid"), "same period"),
                _ => {
                    let rtf = if i % 2 == 0 { 0.5 } else { 0.5 + 1e-9 };
                    p.set_rate(0.005, rtf).expect("valid");
                }
            }
            let s = p.wait(&clock);
            assert!(
                s.at - previous >= ms(10) - us(1),
                "step {i} after {:?}",
                s.at - previous
            );
            assert_eq!(s.late, Duration::ZERO);
            previous = s.at;
        }
        assert_eq!(p.missed(), 0);
    }

    #[test]
    fn the_same_rate_keeps_the_schedule() {
        let clock = FakeClock::new();
        let mut p = pacer();
        p.wait(&clock);
        clock.advance(ms(3));
        assert!(!p.set_rate(0.005, 0.5).expect("valid"));
        assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(10)));
    }

    #[test]
    fn a_new_rate_takes_effect_from_the_next_step() {
        let clock = FakeClock::new();
        let mut p = pacer();
        p.wait(&clock);
        clock.advance(ms(1));
        assert!(p.set_rate(0.005, 0.25).expect("valid")); // 20 ms
        let s = p.wait(&clock);
        assert_eq!(clock.at(s.at), ms(20), "one new period after the last step");
        assert_eq!(s.late, Duration::ZERO);
        clock.advance(ms(1));
        let s = p.wait(&clock);
        assert_eq!(clock.at(s.at), ms(40));

        // Long after the last step, the new rate starts at once.
        clock.advance(ms(100));
        assert!(p.set_rate(0.005, 0.5).expect("valid")); // 10 ms
        let s = p.wait(&clock);
        assert_eq!(clock.at(s.at), ms(140), "re-anchored at once");
        assert_eq!(s.late, Duration::ZERO);
        assert!(!s.missed);

        p.set_rate(0.005, 0.0).expect("valid");
        assert_eq!(p.period(), None);
        assert_eq!(p.deadline(), None);
    }

    #[test]
    fn the_system_clock_paces_without_panicking() {
        // No timing assertions: only that real sleeping and spinning terminate and that
        // starts move forward.
        let mut p = Pacer::new(0.0005, 1.0, us(200)).expect("valid");
        let mut previous = p.wait(&SystemClock).at;
        for _ in 0..5 {
            let s = p.wait(&SystemClock);
            assert!(s.at >= previous);
            previous = s.at;
        }
    }

    #[test]
    fn rtf_is_sim_time_over_wall_time() {
        let origin = Instant::now();
        let mut meter = RtfMeter::new(Duration::from_secs(1));
        assert_eq!(meter.rtf(), None);
        meter.record(origin, 0.0);
        assert_eq!(meter.rtf(), None, "one record spans no time");

        // 1 ms steps of 0.5 ms simulated time: rtf 0.5.
        for i in 1..=500u32 {
            meter.record(origin + ms(1) * i, 0.0005 * f64::from(i));
        }
        let rtf = meter.rtf().expect("measured");
        assert!((rtf - 0.5).abs() < 1e-9, "{rtf}");
    }

    #[test]
    fn rtf_forgets_what_is_older_than_the_window() {
        let origin = Instant::now();
        let mut meter = RtfMeter::new(Duration::from_secs(1));
        // Two seconds at rtf 1, then one second at rtf 2 (1 ms wall per step).
        let mut t = 0.0;
        for i in 1..=3000u32 {
            t += if i <= 2000 { 0.001 } else { 0.002 };
            meter.record(origin + ms(1) * i, t);
        }
        let rtf = meter.rtf().expect("measured");
        assert!(
            (rtf - 2.0).abs() < 1e-9,
            "only the last second counts: {rtf}"
        );

        meter.clear();
        assert_eq!(meter.rtf(), None);
    }

    #[test]
    fn rtf_of_a_slow_loop_uses_the_samples_it_has() {
        let origin = Instant::now();
        let mut meter = RtfMeter::new(Duration::from_secs(1));
        // One step every 300 ms, 0.03 s simulated each: rtf 0.1.
        for i in 0..10u32 {
            meter.record(origin + ms(300) * i, 0.03 * f64::from(i));
        }
        let rtf = meter.rtf().expect("measured");
        assert!((rtf - 0.1).abs() < 1e-9, "{rtf}");
    }

    #[test]
    fn rtf_keeps_a_bounded_number_of_samples() {
        let origin = Instant::now();
        let mut meter = RtfMeter::new(Duration::from_secs(1));
        for i in 0..100_000u32 {
            meter.record(origin + us(100) * i, 1e-4 * f64::from(i));
        }
        assert_eq!(meter.samples.len(), 128);
        assert_eq!(meter.samples.items.capacity(), 128);
        let rtf = meter.rtf().expect("measured");
        assert!((rtf - 1.0).abs() < 1e-9, "{rtf}");
    }

    #[test]
    fn quantiles_are_nearest_rank() {
        let mut w = QuantileWindow::new(1000);
        assert!(w.is_empty());
        assert_eq!(w.summary(), Quantiles::default());
        // 1..=100 shuffled deterministically (37 is coprime with 100).
        for i in 0..100u32 {
            w.record(f64::from((i * 37) % 100 + 1));
        }
        assert_eq!(
            w.summary(),
            Quantiles {
                p50: 50.0,
                p99: 99.0,
                max: 100.0
            }
        );
    }

    #[test]
    fn quantiles_cover_only_the_recent_window() {
        let mut w = QuantileWindow::new(4);
        for x in [100.0, 200.0, 1.0, 2.0, 3.0, 4.0] {
            w.record(x);
        }
        assert_eq!(w.len(), 4);
        assert_eq!(
            w.summary(),
            Quantiles {
                p50: 2.0,
                p99: 4.0,
                max: 4.0
            }
        );
        w.clear();
        assert_eq!(w.summary(), Quantiles::default());
    }

    #[test]
    fn quantiles_of_one_sample_and_of_durations() {
        let mut w = QuantileWindow::new(8);
        w.record_micros(Duration::from_nanos(1500));
        w.record(f64::NAN);
        assert_eq!(w.len(), 1);
        assert_eq!(
            w.summary(),
            Quantiles {
                p50: 1.5,
                p99: 1.5,
                max: 1.5
            }
        );
    }

    #[test]
    fn quantile_recording_does_not_grow_memory() {
        let mut w = QuantileWindow::new(16);
        for i in 0..10_000 {
            w.record(f64::from(i));
        }
        w.summary();
        assert_eq!(w.samples.items.capacity(), 16);
        assert_eq!(w.scratch.capacity(), 16);
        assert_eq!(w.summary().max, 9999.0);
        assert_eq!(w.summary().p50, 9991.0);
    }

    #[test]
    fn the_ring_iterates_oldest_first() {
        let mut r = Ring::new(3);
        for i in 1..=5 {
            r.push(i);
        }
        assert_eq!(r.iter().copied().collect::<Vec<_>>(), vec![3, 4, 5]);
        assert_eq!(r.newest(), Some(&5));
        r.clear();
        assert_eq!(r.newest(), None);
        r.push(9);
        assert_eq!(r.newest(), Some(&9));
    }
}
