//! Early shedding: a token bucket per command key, so that a client flooding commands that do
//! not coalesce (parameter sets, impulses, forces other than a drag's stream of targets) is
//! refused at the door, before its commands take places in the queue, time at the step
//! boundary and an event each. What is shed is refused like any other put (a `rejected`
//! event, or a count in the next summary; an error reply to a get) and counted in
//! `stats.queue.shed`.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Instant;

use crate::daemon::stepper::sync::lock;

/// A bucket of `burst` tokens refilled at `rate` a second.
#[derive(Debug)]
struct Bucket {
    tokens: f64,
    last: Instant,
}

/// The rate limits of the command keys.
#[derive(Debug)]
pub struct RateLimits {
    rate: f64,
    burst: f64,
    buckets: HashMap<String, Mutex<Bucket>>,
}

impl RateLimits {
    /// `rate` commands a second on each of `keys`, in bursts of up to `burst`; a rate of 0
    /// limits nothing.
    pub fn new<'a>(rate: f64, burst: u32, keys: impl IntoIterator<Item = &'a str>) -> Self {
        let now = Instant::now();
        let buckets = if rate > 0.0 {
            keys.into_iter()
                .map(|k| {
                    let bucket = Bucket {
                        tokens: f64::from(burst),
                        last: now,
                    };
                    (k.to_string(), Mutex::new(bucket))
                })
                .collect()
        } else {
            HashMap::new()
        };
        RateLimits {
            rate,
            burst: f64::from(burst),
            buckets,
        }
    }

    /// Whether a command on `key` at `now` is within the limit (and takes a token); keys
    /// without a limit always are.
    pub fn admit(&self, key: &str, now: Instant) -> bool {
        let Some(bucket) = self.buckets.get(key) else {
            return true;
        };
        let mut b = lock(bucket);
        let elapsed = now.saturating_duration_since(b.last).as_secs_f64();
        b.last = b.last.max(now);
        b.tokens = (b.tokens + elapsed * self.rate).min(self.burst);
        if b.tokens >= 1.0 {
            b.tokens -= 1.0;
            true
        } else {
            false
        }
    }

    /// The limit, for messages: commands a second.
    pub fn rate(&self) -> f64 {
        self.rate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_burst_passes_then_the_rate_refills_it() {
        let limits = RateLimits::new(100.0, 3, ["a"]);
        let t0 = Instant::now();
        assert!((0..3).all(|_| limits.admit("a", t0)));
        assert!(!limits.admit("a", t0), "the burst is spent");
        assert!(limits.admit("other", t0), "a key without a limit");
        // 10 ms at 100 a second is one token, and only one.
        let t1 = t0 + Duration::from_millis(10);
        assert!(limits.admit("a", t1));
        assert!(!limits.admit("a", t1));
        // A long quiet time refills the burst, no more.
        let t2 = t1 + Duration::from_secs(60);
        assert_eq!((0..10).filter(|_| limits.admit("a", t2)).count(), 3);
    }

    #[test]
    fn a_rate_of_zero_limits_nothing() {
        let limits = RateLimits::new(0.0, 1, ["a"]);
        let t = Instant::now();
        assert!((0..1000).all(|_| limits.admit("a", t)));
    }

    #[test]
    fn an_instant_before_the_last_takes_no_tokens_back() {
        let limits = RateLimits::new(1.0, 1, ["a"]);
        let t = Instant::now() + Duration::from_secs(1);
        assert!(limits.admit("a", t));
        assert!(!limits.admit("a", t - Duration::from_millis(500)));
    }
}
