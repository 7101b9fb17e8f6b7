//! The pacer against a fake clock: exact sleeps, spins, late and missed steps, catch-up.

use super::*;
use crate::daemon::clock::SystemClock;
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
fn a_stall_under_the_catch_up_bound_is_made_up_by_a_burst() {
    // 10 ms period, 35 ms bound: a 30 ms stall is caught up, the steps after it start at
    // once until they are on time, and the schedule is where it would have been.
    let clock = FakeClock::new();
    let mut p = pacer().with_catch_up(ms(35));
    p.wait(&clock); // t = 0
    clock.advance(ms(40)); // the next deadline was 10 ms: 30 ms late
    let mut starts = Vec::new();
    for _ in 0..5 {
        let s = p.wait(&clock);
        starts.push((clock.at(s.at), s.late, s.missed, s.reanchored));
        clock.advance(ms(1));
    }
    assert_eq!(
        starts,
        vec![
            (ms(40), ms(30), true, false),
            (ms(41), ms(21), true, false),
            (ms(42), ms(12), true, false),
            (ms(43), ms(3), false, false),
            (ms(50), Duration::ZERO, false, false),
        ]
    );
    assert_eq!((p.missed(), p.reanchored()), (3, 0));
    assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(60)));
}

#[test]
fn a_stall_past_the_catch_up_bound_reanchors_and_is_counted() {
    let clock = FakeClock::new();
    let mut p = pacer().with_catch_up(ms(35));
    p.wait(&clock);
    clock.advance(ms(50)); // 40 ms late
    let s = p.wait(&clock);
    assert_eq!((s.late, s.missed, s.reanchored), (ms(40), true, true));
    assert_eq!((p.missed(), p.reanchored()), (1, 1));
    assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(60)));
    // No burst: the next step waits its period.
    clock.advance(ms(1));
    assert_eq!(clock.at(p.wait(&clock).at), ms(60));
}

#[test]
fn a_catch_up_bound_under_a_period_changes_nothing() {
    let clock = FakeClock::new();
    let mut p = pacer().with_catch_up(ms(3));
    p.wait(&clock);
    clock.advance(ms(25));
    let s = p.wait(&clock);
    assert!(s.missed && s.reanchored);
    assert_eq!(p.deadline().map(|d| clock.at(d)), Some(ms(35)));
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

/// A boundary that pauses takes no step: a resume soon after steps at once when a period
/// has passed since the last step, instead of a period after the paused boundary.
#[test]
fn a_pause_at_a_boundary_costs_the_time_paused_and_no_more() {
    let clock = FakeClock::new();
    let mut p = pacer();
    p.wait(&clock); // a step at 0
    let s = p.wait(&clock); // the boundary at 10 pauses: no step
    assert_eq!(clock.at(s.at), ms(10));
    p.took_no_step();
    clock.advance(ms(3));
    p.restart();
    let s = p.wait(&clock);
    assert_eq!(clock.at(s.at), ms(13), "at once, 10 ms after the step at 0");
    // The same boundary taken for a step: the next starts a period after it.
    clock.advance(ms(1)); // the step at 13
    p.restart();
    let s = p.wait(&clock);
    assert_eq!(
        clock.at(s.at),
        ms(23),
        "never two steps closer than a period"
    );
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
