//! Round trips through a real file: what the recorder writes is what the reader returns,
//! and a writer that falls behind shows its losses.

use std::path::PathBuf;
use std::sync::mpsc::sync_channel;

use super::*;
use crate::protocol::{ControlCmd, ForceCmd};
use crate::sim::{Scene, Simulation, Vec3};

const SCENE: &str = r#"
name = "record"
[run]
integrator = "symplectic_euler"
dt = 0.01
[[particles]]
x = [0.0, 1.0, 0.0]
mass = 1.0
[[particles]]
x = [1.0, 1.0, 0.0]
v = [0.0, 0.5, 0.0]
mass = 2.0
[forces.gravity]
type = "gravity"
g = [0.0, -9.81, 0.0]
"#;

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("particled-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn sim() -> Simulation {
    Scene::parse(SCENE, "record.toml").expect("scene").build()
}

#[test]
fn records_come_back_in_order_and_bit_for_bit() {
    let path = temp("order.mcap");
    let mut rec = Recorder::start(&path, SCENE, "record.toml", 2).expect("start");
    let mut s = sim();
    rec.state_of(&s);
    let pull = RecordedCommand::Force(ForceCmd::Set {
        id: "pull".into(),
        particles: vec![1],
        force: [0.1, 0.2, 0.3],
        client: None,
    });
    rec.command(s.tick(), s.time(), pull.clone());
    crate::daemon::stepper::apply::apply_to_sim(&mut s, &pull).expect("applies");
    let mut expected = vec![Entry::State(state_record(&sim()))];
    expected.push(Entry::Command(CommandRecord {
        tick: 0,
        t: 0.0,
        command: pull,
    }));
    for _ in 0..5 {
        s.step().expect("step");
        rec.state_of(&s);
        if s.tick() % 2 == 0 {
            expected.push(Entry::State(state_record(&s)));
        }
    }
    rec.step_failed(s.tick(), s.time(), "too many substeps");
    expected.push(Entry::StepFailure(StepFailureRecord {
        tick: 5,
        t: s.time(),
        reason: "too many substeps".into(),
        rolled_back: false,
    }));
    rec.rolled_back(s.tick(), s.time(), "energy growth");
    expected.push(Entry::StepFailure(StepFailureRecord {
        tick: 5,
        t: s.time(),
        reason: "energy growth".into(),
        rolled_back: true,
    }));
    rec.final_state_of(&s);
    expected.push(Entry::State(state_record(&s)));
    // Not doubled.
    rec.final_state_of(&s);
    let stats = rec.finish().expect("finish");
    assert_eq!(stats.counts.commands, 1);
    assert_eq!(stats.counts.states, 4);
    assert_eq!(stats.counts.step_failures, 2);
    assert_eq!(stats.counts.lost(), 0);

    let recording = read_all(&path).expect("reads");
    assert_eq!(recording.scene.text, SCENE);
    assert_eq!(recording.scene.name, "record.toml");
    assert_eq!(recording.scene.every, 2);
    assert_eq!(recording.entries, expected);
    assert_eq!(recording.end, Some(stats.counts));
    assert_eq!(recording.stopped_early, None);
    assert_eq!(recording.gaps, Gaps::default());
    // PartialEq on f64 would pass -0.0 == 0.0; the bits must match too.
    for (a, b) in recording.entries.iter().zip(&expected) {
        if let (Entry::State(a), Entry::State(b)) = (a, b) {
            let bits = |s: &StateRecord| {
                s.x.iter()
                    .chain(&s.v)
                    .flatten()
                    .map(|c| c.to_bits())
                    .collect::<Vec<_>>()
            };
            assert_eq!(bits(a), bits(b));
        }
    }
    let _ = std::fs::remove_file(&path);
}

fn state_record(s: &Simulation) -> StateRecord {
    let v3 = |p: &Vec3| [p.x, p.y, p.z];
    StateRecord {
        tick: s.tick(),
        t: s.time(),
        x: s.x().iter().map(v3).collect(),
        v: s.v().iter().map(v3).collect(),
    }
}

#[test]
fn a_zero_rate_and_a_bad_scene_are_refused() {
    let path = temp("refused.mcap");
    assert!(matches!(
        Recorder::start(&path, SCENE, "record.toml", 0),
        Err(RecordError::ZeroRate)
    ));
    assert!(matches!(
        Recorder::start(&path, "name = 3", "bad.toml", 1),
        Err(RecordError::Scene(_))
    ));
}

/// A writer that falls behind: the stepping side never waits, counts every drop, and the
/// file shows the loss both in its end record and as sequence gaps.
#[test]
fn a_full_queue_drops_and_counts_without_blocking() {
    let path = temp("lossy.mcap");
    let (go, gate) = sync_channel(1);
    let options = RecorderOptions {
        every: 1,
        queue: 4,
        // Two states of two particles.
        state_memory: 2 * 48 * 2,
        ..RecorderOptions::default()
    };
    let mut rec =
        Recorder::start_gated(&path, SCENE, "record.toml", options, Some(gate)).expect("start");
    let mut s = sim();
    let started = std::time::Instant::now();
    for i in 0..20u64 {
        rec.state_of(&s);
        rec.command(
            s.tick(),
            s.time(),
            RecordedCommand::Control(ControlCmd::Pause {}),
        );
        if i == 10 {
            rec.step_failed(s.tick(), s.time(), "x");
        }
        s.step().expect("step");
    }
    assert!(started.elapsed() < std::time::Duration::from_secs(1));
    let counts = rec.counts();
    // Queue room: 4 commands + 4 state slots; states in flight: 2, so commands take 6.
    assert_eq!(counts.states, 2);
    assert_eq!(counts.lost_states, 18);
    assert_eq!(counts.commands, 6);
    assert_eq!(counts.lost_commands, 14);
    assert_eq!(counts.lost_step_failures, 1);
    assert_eq!(rec.lost(), 33);
    go.send(()).expect("writer waits");
    let stats = rec.finish().expect("finish");
    assert_eq!(stats.counts, counts);

    let recording = read_all(&path).expect("reads");
    assert_eq!(recording.end, Some(counts));
    assert_eq!(recording.entries.len(), 8);
    // The last records were the dropped ones: gaps show only what came before a record
    // that made it, the end record shows all.
    let mut reader = Reader::open(&path).expect("opens");
    while reader.next_entry().expect("entry").is_some() {}
    assert_eq!(reader.lost().lost_commands, 14);
    assert_eq!(reader.lost().lost_step_failures, 1);
    // Replay refuses it, saying why.
    let err = crate::replay::replay(&path).unwrap_err();
    assert!(
        matches!(
            err,
            crate::replay::ReplayError::Lossy {
                commands: 14,
                step_failures: 1,
                states: 18
            }
        ),
        "{err}"
    );
    let _ = std::fs::remove_file(&path);
}

/// The last state always gets a view frame: recorded with one, or, when it was recorded
/// before its frame was due, with a frame of its own and no second state record.
#[test]
fn the_last_state_gets_a_view_frame_and_is_not_doubled() {
    let path = temp("last-frame.mcap");
    let mut rec = Recorder::start(&path, SCENE, "record.toml", 1).expect("start");
    let mut s = sim();
    rec.state_of(&s);
    for _ in 0..6 {
        s.step().expect("step");
        rec.state_of(&s);
    }
    rec.final_state_of(&s);
    rec.final_state_of(&s);
    let stats = rec.finish().expect("finish");
    assert_eq!(stats.counts.states, 7);
    let recording = read_all(&path).expect("reads");
    assert_eq!(recording.entries.len(), 7);
    let bytes = std::fs::read(&path).expect("file");
    let times = |topic: &str| -> Vec<u64> {
        mcap::MessageStream::new(&bytes)
            .expect("stream")
            .map(|m| m.expect("message"))
            .filter(|m| m.channel.topic == topic)
            .map(|m| m.log_time)
            .collect()
    };
    // dt = 10 ms against the default 1/30 s: the first state at or past each multiple (0,
    // 40 ms), then the last (60 ms), which was not due.
    assert_eq!(DEFAULT_VIEW_RATE, 30);
    let ms = |t: &[u64]| t.iter().map(|t| t / 1_000_000).collect::<Vec<_>>();
    assert_eq!(ms(&times(topic::STATE)), [0, 10, 20, 30, 40, 50, 60]);
    assert_eq!(ms(&times(topic::VIEW)), [0, 40, 60]);
    assert_eq!(times(topic::STATS), times(topic::VIEW));
    assert_eq!(times(topic::TRANSFORM), times(topic::VIEW));
    let _ = std::fs::remove_file(&path);
}
