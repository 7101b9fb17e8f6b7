//! What the stepping loop measures of itself: the real-time factor achieved and quantiles of
//! recent step times, both in fixed memory.

use std::time::{Duration, Instant};

use crate::protocol::Quantiles;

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

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn us(n: u64) -> Duration {
        Duration::from_micros(n)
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
