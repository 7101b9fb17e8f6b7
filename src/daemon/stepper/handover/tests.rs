//! The hand-over's tests: what is copied when, which step answers a round, and the two
//! sides on two threads.

use super::*;
use crate::sim::Vec3 as V;

fn state(k: f64, n: usize) -> (Vec<V>, Vec<V>) {
    let x = (0..n).map(|i| V::new(k, i as f64, -k)).collect();
    let v = (0..n).map(|i| V::new(-k, k * i as f64, 0.5)).collect();
    (x, v)
}

#[test]
fn nothing_is_copied_until_a_state_is_due_and_the_newest_good_state_goes_over() {
    let handover = Handover::new(3);
    let (mut outbox, mut inbox) = (Outbox::new(3), Inbox::default());
    let now = Instant::now();
    for k in 1..=3 {
        let (x, v) = state(k as f64, 3);
        assert!(outbox.keep(k, k as f64 * 0.1, &x, &v));
        assert!(!outbox.offer(&handover, now), "nothing is due");
    }
    assert!(inbox.take(&handover).is_none());
    // Due later than the step was scheduled: still nothing.
    let later = handover.nanos(now + std::time::Duration::from_secs(3600));
    handover.due.store(later, Ordering::Release);
    assert!(!outbox.offer(&handover, now));

    // Due: the next step's state goes over, tagged with the due time it answers.
    handover.due.store(0, Ordering::Release);
    let (x, v) = state(4.0, 3);
    assert!(outbox.keep(4, 0.4, &x, &v));
    assert!(outbox.offer(&handover, now));
    assert!(
        !outbox.offer_unasked(&handover),
        "the same state is not handed twice"
    );
    {
        let frame = inbox.take(&handover).expect("a frame");
        assert_eq!((frame.tick, frame.version, frame.answers), (4, 4, 0));
        assert_eq!(frame.x[2], [4.0, 2.0, -4.0]);
        assert_eq!(frame.v[2], [-4.0, 8.0, 0.5]);
    }
    assert!(inbox.take(&handover).is_none(), "taken once");
    // Answered once: the round stays asked for, and the next step does not answer it.
    assert_eq!(handover.due.load(Ordering::Acquire), 0);
    let (x, v) = state(4.5, 3);
    assert!(outbox.keep(4, 0.45, &x, &v));
    assert!(!outbox.offer(&handover, now));
    assert!(outbox.offer_unasked(&handover), "it is new, unasked");
    assert_eq!(inbox.take(&handover).expect("a frame").x[0][0], 4.5);

    // A NaN is never kept: the good state (and what goes over) stays the last finite one.
    let (mut x, v) = state(5.0, 3);
    x[1].y = f64::NAN;
    assert!(!outbox.keep(5, 0.5, &x, &v));
    assert_eq!(outbox.good().tick, 4);
    assert!(!outbox.offer_unasked(&handover));

    // Unasked (a pausing loop): tagged as such.
    handover.due.store(NEVER, Ordering::Release);
    let (x, v) = state(6.0, 3);
    assert!(outbox.keep(6, 0.6, &x, &v));
    assert!(outbox.offer_unasked(&handover));
    let frame = inbox.take(&handover).expect("a frame");
    assert_eq!((frame.tick, frame.answers), (6, UNASKED));
}

/// Which step answers a round is decided by when the steps were scheduled, not by the
/// clock when one ends: a step scheduled a nanosecond before the due time never answers
/// it, however late it ends, and the one scheduled at it always does, however early.
#[test]
fn the_step_that_answers_a_round_is_the_first_scheduled_at_its_due_time() {
    use std::time::Duration;
    let handover = Handover::new(1);
    let (mut outbox, mut inbox) = (Outbox::new(1), Inbox::default());
    // A schedule an hour ahead of the clock: no step of it has "ended" yet by the clock.
    let period = Duration::from_millis(1);
    let grid = Instant::now() + Duration::from_secs(3600);
    let due = grid + 7 * period;
    handover.due.store(handover.nanos(due), Ordering::Release);
    let mut answered = Vec::new();
    for k in 0..12u64 {
        let (x, v) = state(k as f64, 1);
        assert!(outbox.keep(k + 1, 0.0, &x, &v));
        // Step 7 is scheduled a nanosecond early: its period's step is the next one.
        let mut at = grid + period * k as u32;
        if k == 7 {
            at -= Duration::from_nanos(1);
        }
        if outbox.offer(&handover, at) {
            answered.push(k);
            let frame = inbox.take(&handover).expect("a frame");
            assert_eq!(frame.answers, handover.nanos(due));
        }
    }
    // Once: the later steps do not answer it again, though the round is still asked for.
    assert_eq!(answered, [8]);
    assert_eq!(handover.due.load(Ordering::Acquire), handover.nanos(due));
}

/// A one-particle hand-over whose reader asked for a round due now, and the writer's tick 1
/// that answers it, handed over and not yet taken.
fn a_round_due_now_answered_by_tick_1() -> (Handover, Outbox, Inbox, tokio::time::Instant) {
    let handover = Handover::new(1);
    let (mut outbox, inbox) = (Outbox::new(1), Inbox::default());
    let now = tokio::time::Instant::now();
    let (x, v) = state(1.0, 1);
    outbox.keep(1, 0.0, &x, &v);
    handover
        .due
        .store(handover.nanos(now.into_std()), Ordering::Release);
    assert!(outbox.offer(&handover, now.into_std()));
    (handover, outbox, inbox, now)
}

/// As the reader takes the state that answers a round, it asks for the next: a step
/// that ends while the reader is still busy with the last state answers that round.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_reader_asks_for_the_next_round_as_it_takes_a_state() {
    use std::time::Duration;
    let (handover, mut outbox, mut inbox, now) = a_round_due_now_answered_by_tick_1();
    let then = now + Duration::from_millis(1);
    {
        let frame = inbox.next(&handover, now, Some(then)).await;
        assert_eq!(frame.tick, 1);
        // Held by the reader (encoding, sending): the next round is already asked for.
        assert_eq!(
            handover.due.load(Ordering::Acquire),
            handover.nanos(then.into_std())
        );
        let (x, v) = state(2.0, 1);
        outbox.keep(2, 0.002, &x, &v);
        assert!(outbox.offer(&handover, then.into_std()));
    }
    let frame = inbox.next(&handover, then, None).await;
    assert_eq!((frame.tick, frame.x[0][0]), (2, 2.0));
    assert_eq!(handover.due.load(Ordering::Acquire), NEVER);
}

#[test]
fn the_three_slots_stay_distinct_through_any_interleaving() {
    let handover = Handover::new(1);
    let (mut outbox, mut inbox) = (Outbox::new(1), Inbox::default());
    let mut last_taken = 0;
    for k in 1..=50u64 {
        let (x, v) = state(k as f64, 1);
        assert!(outbox.keep(k, 0.0, &x, &v));
        handover
            .due
            .store(if k % 3 == 0 { NEVER } else { 0 }, Ordering::Release);
        if k % 5 == 0 {
            outbox.offer_unasked(&handover);
        } else {
            outbox.offer(&handover, Instant::now());
        }
        let (writer, middle, reader) = (
            outbox.back,
            handover.middle.load(Ordering::Acquire) & INDEX,
            inbox.front,
        );
        let mut seen = [writer, middle, reader];
        seen.sort();
        assert_eq!(seen, [0, 1, 2], "tick {k}");
        if k % 2 == 0 {
            if let Some(frame) = inbox.take(&handover) {
                assert!(frame.tick > last_taken);
                assert_eq!(frame.x[0][0], frame.tick as f64);
                last_taken = frame.tick;
            }
        }
    }
    assert!(last_taken > 0);
}

/// A state handed over unasked (a pausing loop's) is kept back until its due time, even
/// across a call given up on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unasked_state_waits_for_its_due_time() {
    use std::time::Duration;
    use tokio::time::{timeout, Instant as Tokio};

    let handover = Handover::new(1);
    let (mut outbox, mut inbox) = (Outbox::new(1), Inbox::default());
    let (x, v) = state(1.0, 1);
    outbox.keep(1, 0.1, &x, &v);
    assert!(outbox.offer_unasked(&handover));
    // With an hour to go it is not out 50 ms later (whatever the machine's load)...
    let hour = Tokio::now() + Duration::from_secs(3600);
    assert!(
        timeout(Duration::from_millis(50), inbox.next(&handover, hour, None))
            .await
            .is_err()
    );
    // ...and once due, it goes out.
    let frame = inbox.next(&handover, Tokio::now(), None).await;
    assert_eq!((frame.tick, frame.answers), (1, UNASKED));
}

/// The writer races through its states while the reader asks for one after another; the
/// reader gets newer and newer whole frames and, in the end, the last one (handed over
/// unasked, or kept back and sent at its due time), as the daemon's last state before a
/// pause must go out.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_waiting_reader_gets_every_state_it_asks_for_across_threads() {
    let handover = std::sync::Arc::new(Handover::new(2));
    let writer = {
        let handover = handover.clone();
        std::thread::spawn(move || {
            let mut outbox = Outbox::new(2);
            let mut offered = 0;
            // Start once the reader has asked, so that the two meet at least once.
            while handover.due.load(Ordering::Acquire) == NEVER {
                std::thread::yield_now();
            }
            for k in 1..=20_000u64 {
                let (x, v) = state(k as f64, 2);
                outbox.keep(k, k as f64, &x, &v);
                offered += u64::from(outbox.offer(&handover, Instant::now()));
            }
            // As a pausing loop does: the last state goes over unasked.
            outbox.offer_unasked(&handover);
            offered
        })
    };
    let mut inbox = Inbox::default();
    let mut last = 0;
    while last < 20_000 {
        let frame = inbox
            .next(&handover, tokio::time::Instant::now(), None)
            .await;
        assert!(frame.tick > last, "{} after {last}", frame.tick);
        // The frame is whole: every value is of the same tick.
        let k = frame.tick as f64;
        assert_eq!(frame.x, vec![[k, 0.0, -k], [k, 1.0, -k]]);
        assert_eq!(frame.v[1], [-k, k, 0.5]);
        last = frame.tick;
    }
    let offered = writer.join().expect("the writer finishes");
    assert!(offered >= 1);
}

/// A state that answers a round the reader asked for ahead (as it took the last state)
/// and then no longer asks for, because it withdrew or started its schedule again, is
/// dropped, not sent: the next state out is of a step after the new request.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_state_for_a_round_no_longer_asked_for_is_dropped() {
    use std::time::Duration;
    use tokio::time::Instant as Tokio;
    let (handover, mut outbox, mut inbox, now) = a_round_due_now_answered_by_tick_1();
    let ahead = now + Duration::from_millis(1);
    drop(inbox.next(&handover, now, Some(ahead)).await);
    // The round asked ahead is answered, then the reader withdraws (nobody listens).
    let (x, v) = state(2.0, 1);
    outbox.keep(2, 0.0, &x, &v);
    assert!(outbox.offer(&handover, ahead.into_std()));
    inbox.withdraw(&handover);
    let (x, v) = state(3.0, 1);
    outbox.keep(3, 0.0, &x, &v);
    assert!(
        !outbox.offer(&handover, ahead.into_std()),
        "nothing is asked for"
    );
    // Later, a new request, due at once: tick 2's state, waiting in the middle, is not
    // the answer (kept back like an unasked one, it would go out at once).
    let later = Tokio::now();
    let asked = inbox.next(&handover, later, None);
    tokio::pin!(asked);
    assert!(
        tokio::time::timeout(Duration::from_millis(50), asked.as_mut())
            .await
            .is_err(),
        "the stale state went out"
    );
    let (x, v) = state(4.0, 1);
    outbox.keep(4, 0.0, &x, &v);
    assert!(outbox.offer(&handover, Instant::now()));
    let frame = asked.await;
    assert_eq!((frame.tick, frame.x[0][0]), (4, 4.0));
}

/// The reader on a schedule of its own, asking for each round ahead as it takes the last
/// one's state, while the writer races through its steps on another thread: every round
/// is answered by one state, newer than the last, whole.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reader_asking_ahead_gets_one_newer_state_a_round_across_threads() {
    use std::time::Duration;
    let handover = std::sync::Arc::new(Handover::new(2));
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let writer = {
        let (handover, stop) = (handover.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut outbox = Outbox::new(2);
            let mut k = 0u64;
            while !stop.load(Ordering::Acquire) {
                k += 1;
                let (x, v) = state(k as f64, 2);
                outbox.keep(k, k as f64, &x, &v);
                outbox.offer(&handover, Instant::now());
            }
        })
    };
    let mut inbox = Inbox::default();
    // Rounds a microsecond apart, from now: behind the writer's clock by the time it
    // looks, so each is answered by the writer's next step.
    let start = tokio::time::Instant::now();
    let round = |r: u32| start + Duration::from_micros(u64::from(r));
    let mut last = 0;
    for r in 0..2_000 {
        let frame = inbox.next(&handover, round(r), Some(round(r + 1))).await;
        assert_eq!(
            frame.answers,
            handover.nanos(round(r).into_std()),
            "round {r}"
        );
        assert!(frame.tick > last, "{} after {last}", frame.tick);
        let k = frame.tick as f64;
        assert_eq!(frame.x, vec![[k, 0.0, -k], [k, 1.0, -k]]);
        last = frame.tick;
    }
    stop.store(true, Ordering::Release);
    writer.join().expect("the writer stops");
}
