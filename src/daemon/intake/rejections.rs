//! A bound on the `rejected` events a flood of refused puts can cause: past a burst per key and
//! code within a window, refusals are counted and reported in one summary event.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crate::daemon::stepper::sync::lock;
use crate::protocol::{Code, Event, EventKind};

/// How many refusals of one key and code go out one by one within [`Rejections::window`];
/// the rest of that window's are summed into one event when it closes.
#[derive(Debug)]
pub struct Rejections {
    burst: u32,
    window: Duration,
    open: Mutex<HashMap<Code, HashMap<String, Window>>>,
}

#[derive(Debug)]
struct Window {
    opened: Instant,
    published: u32,
    suppressed: u64,
    last_reason: String,
}

/// What a summary reports: `count` refusals of `code` on `key` that were not published one by
/// one, the last of them for `reason`.
#[derive(Debug, Clone, PartialEq)]
pub struct Suppressed {
    pub key: String,
    pub code: Code,
    pub count: u64,
    pub reason: String,
}

impl Suppressed {
    /// The summary as a `rejected` event at `tick`, `t`.
    pub fn event(&self, tick: u64, t: f64) -> Event {
        Event::new(tick, t, EventKind::Rejected)
            .with_key(self.key.clone())
            .with_reason(format!(
                "{} more refused like this one: {}",
                self.count, self.reason
            ))
            .with_detail("code", self.code.as_str())
            .with_detail("suppressed", self.count)
    }
}

impl Rejections {
    pub fn new(burst: u32, window: Duration) -> Self {
        Rejections {
            burst,
            window,
            open: Mutex::new(HashMap::new()),
        }
    }

    /// The window after which counted refusals are summarized.
    pub fn window(&self) -> Duration {
        self.window
    }

    /// Whether a refusal of `code` on `key` at `now` is published on its own (`true`) or only
    /// counted (`false`).
    pub fn admit(&self, key: &str, code: Code, reason: &str, now: Instant) -> bool {
        let mut open = lock(&self.open);
        let by_key = open.entry(code).or_default();
        let w = match by_key.get_mut(key) {
            Some(w) => w,
            None => by_key.entry(key.to_string()).or_insert(Window {
                opened: now,
                published: 0,
                suppressed: 0,
                last_reason: String::new(),
            }),
        };
        // A closed window that counted nothing starts again; one that counted refusals waits
        // for `flush`, and takes these too, so that none goes out ahead of its summary.
        if now.duration_since(w.opened) >= self.window && w.suppressed == 0 {
            w.opened = now;
            w.published = 0;
        }
        if w.suppressed == 0 && w.published < self.burst {
            w.published += 1;
            return true;
        }
        w.suppressed += 1;
        w.last_reason.clear();
        w.last_reason.push_str(reason);
        false
    }

    /// The summaries of every window that has closed by `now` with refusals counted; those
    /// windows are forgotten, and so are closed windows that counted nothing.
    pub fn flush(&self, now: Instant) -> Vec<Suppressed> {
        let mut open = lock(&self.open);
        let mut out = Vec::new();
        for (code, by_key) in open.iter_mut() {
            by_key.retain(|key, w| {
                if now.duration_since(w.opened) < self.window {
                    return true;
                }
                if w.suppressed > 0 {
                    out.push(Suppressed {
                        key: key.clone(),
                        code: *code,
                        count: w.suppressed,
                        reason: std::mem::take(&mut w.last_reason),
                    });
                }
                false
            });
        }
        open.retain(|_, by_key| !by_key.is_empty());
        out.sort_by(|a, b| a.key.cmp(&b.key).then(a.code.as_str().cmp(b.code.as_str())));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_burst_goes_out_one_by_one_and_the_rest_is_one_summary() {
        let r = Rejections::new(3, 100 * MS);
        let t0 = Instant::now();
        let admitted: Vec<bool> = (0..10)
            .map(|i| {
                r.admit(
                    "p/cmd/param",
                    Code::IncorrectState,
                    &format!("full {i}"),
                    t0 + i * MS,
                )
            })
            .collect();
        assert_eq!(
            admitted,
            [true, true, true, false, false, false, false, false, false, false]
        );
        assert!(r.flush(t0 + 50 * MS).is_empty(), "the window is still open");
        let s = r.flush(t0 + 100 * MS);
        assert_eq!(
            s,
            vec![Suppressed {
                key: "p/cmd/param".into(),
                code: Code::IncorrectState,
                count: 7,
                reason: "full 9".into(),
            }]
        );
        assert!(r.flush(t0 + 300 * MS).is_empty(), "reported once");
        // A new window after the flush starts with a fresh burst.
        assert!(r.admit("p/cmd/param", Code::IncorrectState, "again", t0 + 301 * MS));
    }

    #[test]
    fn keys_and_codes_have_their_own_windows() {
        let r = Rejections::new(1, 100 * MS);
        let t0 = Instant::now();
        assert!(r.admit("a", Code::BadRequest, "x", t0));
        assert!(!r.admit("a", Code::BadRequest, "x", t0));
        assert!(r.admit("a", Code::OutOfRange, "y", t0));
        assert!(r.admit("b", Code::BadRequest, "z", t0));
        let s = r.flush(t0 + 100 * MS);
        assert_eq!(s.len(), 1);
        assert_eq!(
            (s[0].key.as_str(), s[0].code, s[0].count),
            ("a", Code::BadRequest, 1)
        );
    }

    #[test]
    fn refusals_after_a_closed_window_that_is_not_yet_flushed_are_counted_into_it() {
        let r = Rejections::new(1, 100 * MS);
        let t0 = Instant::now();
        assert!(r.admit("a", Code::BadRequest, "1", t0));
        assert!(!r.admit("a", Code::BadRequest, "2", t0 + MS));
        // The window closed at 100 ms but nothing flushed it yet: the summary takes this one
        // too rather than letting it out ahead of the refusals counted before it.
        assert!(!r.admit("a", Code::BadRequest, "3", t0 + 150 * MS));
        let s = r.flush(t0 + 150 * MS);
        assert_eq!((s[0].count, s[0].reason.as_str()), (2, "3"));
        // A closed window with nothing counted just restarts.
        assert!(r.admit("a", Code::BadRequest, "4", t0 + 200 * MS));
        assert!(r.admit("b", Code::BadRequest, "5", t0 + 200 * MS));
        assert!(r.admit("b", Code::BadRequest, "6", t0 + 400 * MS));
    }

    #[test]
    fn a_zero_burst_counts_every_refusal() {
        let r = Rejections::new(0, 100 * MS);
        let t0 = Instant::now();
        assert!(!r.admit("a", Code::BadRequest, "1", t0));
        assert!(!r.admit("a", Code::BadRequest, "2", t0 + MS));
        assert_eq!(r.flush(t0 + 100 * MS)[0].count, 2);
    }

    #[test]
    fn the_summary_event_carries_the_count_and_code() {
        let e = Suppressed {
            key: "k".into(),
            code: Code::IncorrectState,
            count: 41,
            reason: "the command queue is full; try again".into(),
        }
        .event(7, 0.007);
        assert_eq!(e.kind, EventKind::Rejected);
        assert_eq!(e.key.as_deref(), Some("k"));
        let detail = e.detail.expect("detail");
        assert_eq!(detail["code"], "incorrect_state");
        assert_eq!(detail["suppressed"], 41);
        assert_eq!(
            e.reason.as_deref(),
            Some("41 more refused like this one: the command queue is full; try again")
        );
    }
}
