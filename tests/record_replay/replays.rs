//! Replaying a whole session: it matches bit for bit and is a complete MCAP file, a different
//! history does not replay, and recording a state allocates nothing once the pool is full.

use std::path::Path;

use crate::session::{commands, record_session, recorded, session};
use crate::{allocations, scene, temp, SCENE, SCENE_NAME};
use particled::daemon::record::{read_all, Entry, RecordedCommand, Recorder, RecorderOptions};
use particled::protocol::ForceCmd;
use particled::replay::replay;

#[test]
fn an_interactive_session_replays_bit_for_bit() {
    let (path, stats) = recorded("session.mcap");
    assert_eq!(stats.counts.lost(), 0);
    // Every command, the resume after the first blow-up, and the dt the second one halved.
    assert_eq!(stats.counts.commands, commands().len() as u64 + 2);
    assert_eq!(
        stats.counts.step_failures, 2,
        "two blow-ups (a CG cap of one iteration degrades the implicit steps, never fails one)"
    );
    assert!(stats.counts.states > 20, "{stats:?}");

    let report = replay(&path).expect("replays");
    assert!(report.matched(), "{report}");
    assert!(report.complete);
    assert_eq!(report.stopped_early, None);
    assert_eq!(report.states_matched, stats.counts.states);
    assert_eq!(report.commands, stats.counts.commands);
    assert_eq!(report.step_failures, 2);

    // The ticks went back to 0 at the reset, and the file keeps the order of events.
    let recording = read_all(&path).expect("reads");
    let ticks: Vec<u64> = recording
        .entries
        .iter()
        .filter_map(|e| match e {
            Entry::State(s) => Some(s.tick),
            _ => None,
        })
        .collect();
    assert!(ticks.windows(2).any(|w| w[1] < w[0]), "{ticks:?}");
    assert_eq!(recording.end, Some(stats.counts));

    // A finished file is a complete MCAP for other readers: footer, summary, statistics,
    // and a log time that never goes back, resets and all.
    let bytes = std::fs::read(&path).expect("file");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary reads")
        .expect("a summary");
    let mcap_stats = summary.stats.expect("statistics");
    assert_eq!(mcap_stats.channel_count, 8);
    let mut topics: Vec<_> = summary.channels.values().map(|c| c.topic.clone()).collect();
    topics.sort();
    assert_eq!(
        topics,
        [
            "/scene",
            "/stats",
            "/tf",
            "command",
            "end",
            "scene",
            "state",
            "step_failure"
        ]
    );
    // The replay channels hold the entries, the scene and the end; the Foxglove ones a view
    // frame each (every state here comes from a simulation, so each has its stats).
    let frames = |topic: &str| {
        summary
            .channels
            .iter()
            .find(|(_, c)| c.topic == topic)
            .and_then(|(id, _)| mcap_stats.channel_message_counts.get(id).copied())
            .unwrap_or(0)
    };
    let view = frames("/scene");
    assert!(view > 0);
    assert_eq!((frames("/tf"), frames("/stats")), (view, view));
    assert_eq!(
        mcap_stats.message_count,
        recording.entries.len() as u64 + 2 + 3 * view
    );
    let log_times: Vec<u64> = mcap::MessageStream::new(&bytes)
        .expect("stream")
        .map(|m| m.expect("message"))
        .filter(|m| m.channel.topic != "scene")
        .map(|m| m.log_time)
        .collect();
    assert!(log_times.windows(2).all(|w| w[0] <= w[1]));
}

/// The entries of a recording written again to `path`, but for those `leave_out` picks;
/// returns the tick of the first one left out.
fn rewrite_without(
    entries: &[Entry],
    path: &Path,
    leave_out: impl Fn(&Entry) -> bool,
) -> Option<u64> {
    let mut rec = Recorder::start(path, SCENE, SCENE_NAME, 5).expect("recorder");
    let mut first = None;
    for entry in entries {
        if leave_out(entry) {
            first = first.or(Some(match entry {
                Entry::Command(c) => c.tick,
                Entry::StepFailure(s) => s.tick,
                Entry::State(s) => s.tick,
            }));
            continue;
        }
        match entry {
            Entry::Command(c) => rec.command(c.tick, c.t, c.command.clone()),
            Entry::StepFailure(s) if s.rolled_back => rec.rolled_back(s.tick, s.t, &s.reason),
            Entry::StepFailure(s) => rec.step_failed(s.tick, s.t, &s.reason),
            Entry::State(s) => rec.state(s.tick, s.t, &s.x, &s.v),
        }
    }
    rec.finish().expect("finish");
    first
}

#[test]
fn a_different_history_does_not_replay() {
    // The session with one event left out of the file (and no gap to show for it): the
    // replay must notice at the first state after it, which shows that the states carry the
    // effect of every command and of the rolled-back step.
    let path = temp("edited.mcap");
    let stats = record_session(&path, 5, &session());
    let full = read_all(&path).expect("reads");
    assert!(replay(&path).expect("replays").matched());
    type LeaveOut = fn(&Entry) -> bool;
    let cases: [(&str, LeaveOut); 2] = [
        (
            "the impulse",
            |e| matches!(e, Entry::Command(c) if matches!(c.command, RecordedCommand::Force(ForceCmd::Impulse { .. }))),
        ),
        (
            "the rolled-back step",
            |e| matches!(e, Entry::StepFailure(s) if s.rolled_back),
        ),
    ];
    for (what, leave_out) in cases {
        let edited = temp("edited-cut.mcap");
        let at = rewrite_without(&full.entries, &edited, leave_out).expect(what);
        let report = replay(&edited).expect("replays");
        let mismatch = report
            .mismatch
            .unwrap_or_else(|| panic!("without {what}: no mismatch"));
        assert!(
            mismatch.tick() > at && mismatch.tick() <= at + 5,
            "without {what} (at tick {at}): {mismatch}"
        );
        assert!(stats.counts.states > report.states_matched);
    }
}

#[test]
fn recording_a_state_allocates_nothing_once_the_pool_is_full() {
    let path = temp("no-alloc.mcap");
    let mut sim = scene().build();
    let n = sim.x().len();
    let options = RecorderOptions {
        every: 2,
        // Two buffers: after the first two states the pool never grows again.
        state_memory: 2 * 48 * n,
        ..RecorderOptions::default()
    };
    let mut rec = Recorder::start_with(&path, SCENE, SCENE_NAME, options).expect("recorder");
    rec.state_of(&sim);
    sim.step().expect("step");
    sim.step().expect("step");
    rec.state_of(&sim);
    let mut due = 2;
    // Warm up until a state has been dropped once: the first drop logs a warning, and the
    // logger's one-time registration may allocate.
    while rec.counts().lost_states == 0 && due < 100_000 {
        sim.step().expect("step");
        sim.step().expect("step");
        rec.state_of(&sim);
        due += 1;
    }
    let mut during = 0;
    for _ in 0..2000 {
        sim.step().expect("step");
        let before = allocations();
        rec.state_of(&sim);
        during += allocations() - before;
        if sim.tick() % 2 == 0 {
            due += 1;
        }
    }
    let stats = rec.finish().expect("finish");
    assert_eq!(during, 0, "{stats:?}");
    assert_eq!(stats.counts.states + stats.counts.lost_states, due);
}
