//! Recordings replay bit for bit, tampering is found at its tick, a cut file reads up to the cut, a lossy one is refused.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use particled::daemon::apply::apply_to_sim;
use particled::daemon::protocol::{ControlCmd, ForceCmd, ParamCmd, WireValue};
use particled::daemon::record::{
    read_all, read_bytes, Entry, ReadError, RecordedCommand, Recorder, RecorderOptions, Stats,
};
use particled::replay::{
    replay, replay_bytes, replay_with, Field, Mismatch, ReplayError, ReplayOptions,
};
use particled::sim::{Scene, Simulation};

/// Counts this thread's allocations, to show that recording a state does not allocate.
struct Counting;

thread_local! {
    static ALLOCATIONS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

unsafe impl std::alloc::GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, size: usize) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { std::alloc::System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|a| a.get())
}

/// A hanging chain over a floor: springs, gravity, drag and contact, so forces, parameters
/// and integrator switches all show in the numbers.
const SCENE: &str = r#"
name = "replayed"
description = "a short chain over a floor"

[run]
integrator = "rk4"
dt = 0.002
rtf = 1.0

[[chains]]
id = "chain"
count = 5
start = [0.0, 0.3, 0.0]
end = [0.8, 0.3, 0.0]
mass = 0.1
pinned = [0]
ks = 200.0
kd = 0.05

[forces.gravity]
type = "gravity"
g = [0.0, -9.81, 0.0]

[forces.air]
type = "drag"
kd = 0.01

[colliders.floor]
type = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 1.0, 0.0]
restitution = 0.5
"#;

const SCENE_NAME: &str = "replayed.toml";

/// The dragging force of the session: a value that occurs nowhere else in the file.
const PUSH_Y: f64 = 1.234567;

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("particled-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn params(values: &[(&str, WireValue)]) -> RecordedCommand {
    let values: BTreeMap<String, WireValue> = values
        .iter()
        .map(|(n, v)| (n.to_string(), v.clone()))
        .collect();
    RecordedCommand::Param(ParamCmd::Set { values })
}

fn control(cmd: ControlCmd) -> RecordedCommand {
    RecordedCommand::Control(cmd)
}

/// What happens at a step boundary of the session.
#[derive(Clone, Debug)]
enum Act {
    /// A command arrives and is applied.
    Apply(RecordedCommand),
    /// The blow-up guard rejects the next step: it is taken and rolled back; then the loop
    /// pauses (and a client resumes it) or, with `halve_dt`, halves dt and goes on.
    BlowUp { halve_dt: bool },
}

/// An interactive session: (steps to run first, then what happens at that boundary).
fn session() -> Vec<(u64, Act)> {
    let mut acts: Vec<(u64, Act)> = commands()
        .into_iter()
        .map(|(n, c)| (n, Act::Apply(c)))
        .collect();
    // Under Dormand-Prince, whose step-size controller remembers the rejected step; the
    // loop pauses and is resumed.
    let resumed = acts
        .iter()
        .position(|(_, a)| {
            matches!(
                a,
                Act::Apply(RecordedCommand::Control(ControlCmd::Resume {}))
            )
        })
        .expect("a resume");
    acts.insert(resumed + 1, (3, Act::BlowUp { halve_dt: false }));
    acts.insert(resumed + 2, (0, Act::Apply(control(ControlCmd::Resume {}))));
    // After the reset, with dt halved.
    let reset = acts
        .iter()
        .position(|(_, a)| {
            matches!(
                a,
                Act::Apply(RecordedCommand::Control(ControlCmd::Reset {}))
            )
        })
        .expect("a reset");
    acts.insert(reset + 1, (7, Act::BlowUp { halve_dt: true }));
    acts
}

/// The commands of the session: (steps to run first, then the command).
fn commands() -> Vec<(u64, RecordedCommand)> {
    use WireValue::{Float, Int, Str};
    vec![
        (
            10,
            RecordedCommand::Force(ForceCmd::Set {
                id: "push".into(),
                particles: vec![2, 3],
                force: [0.3, PUSH_Y, 0.0],
                client: Some("alice".into()),
            }),
        ),
        (
            7,
            RecordedCommand::Force(ForceCmd::Drag {
                id: "mouse".into(),
                particle: 4,
                target: [1.0, 0.5, 0.2],
                stiffness: 400.0,
                damping_ratio: 0.7,
                client: Some("bob".into()),
            }),
        ),
        (5, control(ControlCmd::Pause {})),
        (
            0,
            params(&[
                ("integrator", Str("dopri5".into())),
                // Tight enough for several substeps a tick, so that the controller's step size
                // carries over from one tick to the next.
                ("integrator.tol", Float(1e-11)),
            ]),
        ),
        (0, control(ControlCmd::Step { n: 3 })),
        (3, control(ControlCmd::Resume {})),
        (
            8,
            RecordedCommand::Force(ForceCmd::Impulse {
                particles: vec![1],
                force: [0.0, 5.0, 0.0],
            }),
        ),
        (
            6,
            params(&[("dt", Float(0.001)), ("chain.ks", Float(350.0))]),
        ),
        (9, params(&[("integrator", Str("implicit_euler".into()))])),
        // The loop's own parameter: nothing changes in the numbers.
        (12, params(&[("rtf", Float(4.0))])),
        // A CG that cannot converge: the steps go on, marked unconverged, ...
        (
            4,
            params(&[
                ("integrator.cg_max_iter", Int(1)),
                ("integrator.cg_tol", Float(1e-15)),
            ]),
        ),
        // ...until the cap is lifted (the resume is refused: the run never paused).
        (2, params(&[("integrator.cg_max_iter", Int(500))])),
        (0, control(ControlCmd::Resume {})),
        (
            4,
            RecordedCommand::Force(ForceCmd::Clear {
                id: Some("push".into()),
            }),
        ),
        (
            5,
            RecordedCommand::Release {
                client: "bob".into(),
            },
        ),
        (6, control(ControlCmd::Reset {})),
        (
            11,
            params(&[
                ("integrator", Str("symplectic_euler".into())),
                ("floor.restitution", Float(0.9)),
            ]),
        ),
        (0, control(ControlCmd::RunUntil { t: 0.05 })),
        (
            20,
            RecordedCommand::Force(ForceCmd::Drag {
                id: "mouse".into(),
                particle: 3,
                target: [0.5, 0.8, 0.0],
                stiffness: 900.0,
                damping_ratio: 1.0,
                client: None,
            }),
        ),
        (17, RecordedCommand::Force(ForceCmd::Clear { id: None })),
    ]
}

fn scene() -> Scene {
    Scene::parse(SCENE, SCENE_NAME).expect("scene")
}

/// What the stepping thread does, without the threads and the bus: commands at the step
/// boundary (recorded with the tick and time they were applied at), a state after every
/// change of it, a failed step recorded and the loop paused until the next command.
fn record_session(path: &Path, every: u64, script: &[(u64, Act)]) -> Stats {
    let mut rec = Recorder::start(path, SCENE, SCENE_NAME, every).expect("recorder");
    let mut sim = scene().build();
    rec.state_of(&sim);
    for (steps, act) in script {
        run(&mut sim, &mut rec, *steps);
        let (tick, t) = (sim.tick(), sim.time());
        match act {
            Act::Apply(cmd) => {
                apply_to_sim(&mut sim, cmd).expect("the session's commands apply");
                rec.command(tick, t, cmd.clone());
                if matches!(cmd, RecordedCommand::Control(ControlCmd::Reset {})) {
                    rec.state_of(&sim);
                }
            }
            Act::BlowUp { halve_dt } => {
                let v3 = |p: &particled::sim::Vec3| [p.x, p.y, p.z];
                let x: Vec<[f64; 3]> = sim.x().iter().map(v3).collect();
                let v: Vec<[f64; 3]> = sim.v().iter().map(v3).collect();
                sim.step().expect("the step the guard rejects");
                sim.restore(tick, t, &x, &v);
                rec.rolled_back(tick, t, "energy growth");
                if *halve_dt {
                    let halve = params(&[("dt", WireValue::Float(sim.dt() / 2.0))]);
                    apply_to_sim(&mut sim, &halve).expect("halves dt");
                    rec.command(tick, t, halve);
                }
            }
        }
    }
    run(&mut sim, &mut rec, 13);
    rec.final_state_of(&sim);
    rec.finish().expect("finish")
}

/// Steps up to `n` times; a failed step is recorded and ends the run (the loop pauses).
fn run(sim: &mut Simulation, rec: &mut Recorder, n: u64) {
    for _ in 0..n {
        match sim.step() {
            Ok(_) => rec.state_of(sim),
            Err(e) => {
                rec.step_failed(sim.tick(), sim.time(), &e.to_string());
                return;
            }
        }
    }
}

fn recorded(name: &str) -> (PathBuf, Stats) {
    let path = temp(name);
    let stats = record_session(&path, 5, &session());
    (path, stats)
}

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
    assert_eq!(mcap_stats.message_count, recording.entries.len() as u64 + 2);
    assert_eq!(mcap_stats.channel_count, 5);
    let mut topics: Vec<_> = summary.channels.values().map(|c| c.topic.clone()).collect();
    topics.sort();
    assert_eq!(topics, ["command", "end", "scene", "state", "step_failure"]);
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

/// The bytes of a MessagePack float64.
fn msgpack_f64(x: f64) -> [u8; 9] {
    let mut b = [0xcb; 9];
    b[1..].copy_from_slice(&x.to_be_bytes());
    b
}

fn find_all(haystack: &[u8], needle: &[u8]) -> Vec<usize> {
    haystack
        .windows(needle.len())
        .enumerate()
        .filter(|(_, w)| *w == needle)
        .map(|(i, _)| i)
        .collect()
}

#[test]
fn a_tampered_state_is_reported_at_its_tick_particle_and_field() {
    let (path, _) = recorded("tamper-state.mcap");
    let bytes = std::fs::read(&path).expect("file");
    let recording = read_bytes(&bytes).expect("reads");
    let states: Vec<_> = recording
        .entries
        .iter()
        .filter_map(|e| match e {
            Entry::State(s) => Some(s),
            _ => None,
        })
        .collect();
    // A velocity component of the 8th state whose encoding occurs once in the file.
    let index = 7;
    let state = states[index];
    let (particle, axis, bytes_at) = (1..state.v.len())
        .flat_map(|p| (0..3).map(move |a| (p, a)))
        .find_map(|(p, a)| {
            let at = find_all(&bytes, &msgpack_f64(state.v[p][a]));
            (at.len() == 1).then(|| (p, a, at[0]))
        })
        .expect("a unique velocity component");
    let mut tampered = bytes.clone();
    tampered[bytes_at + 8] ^= 1;

    let report = replay_bytes(&tampered, ReplayOptions::default()).expect("replays");
    let expected = state.v[particle][axis];
    match report.mismatch {
        Some(Mismatch::Value {
            tick,
            field: Field::V,
            particle: p,
            axis: a,
            recorded,
            replayed,
        }) => {
            assert_eq!((tick, p, a), (state.tick, particle, axis));
            assert_eq!(replayed.to_bits(), expected.to_bits());
            assert_eq!(recorded.to_bits(), expected.to_bits() ^ 1);
        }
        other => panic!("expected a velocity mismatch, got {other:?}"),
    }
    assert_eq!(report.states_matched, index as u64);
}

#[test]
fn a_changed_command_is_reported_at_the_first_state_after_it() {
    let (path, _) = recorded("tamper-command.mcap");
    let bytes = std::fs::read(&path).expect("file");
    let at = find_all(&bytes, &msgpack_f64(PUSH_Y));
    assert_eq!(at.len(), 1, "the pushing force is in the file once");
    let mut tampered = bytes.clone();
    tampered[at[0] + 1..at[0] + 9].copy_from_slice(&(PUSH_Y * 1.001).to_be_bytes());

    let recording = read_bytes(&bytes).expect("reads");
    let command_index = recording
        .entries
        .iter()
        .position(|e| matches!(e, Entry::Command(c) if matches!(c.command, RecordedCommand::Force(ForceCmd::Set { .. }))))
        .expect("the push");
    let Entry::Command(push) = &recording.entries[command_index] else {
        unreachable!()
    };
    let states_before = recording.entries[..command_index]
        .iter()
        .filter(|e| matches!(e, Entry::State(_)))
        .count() as u64;
    let first_after = recording.entries[command_index..]
        .iter()
        .find_map(|e| match e {
            Entry::State(s) => Some(s.tick),
            _ => None,
        })
        .expect("a state after the push");
    assert!(first_after > push.tick);

    let report = replay_bytes(&tampered, ReplayOptions::default()).expect("replays");
    let mismatch = report.mismatch.clone().expect("a mismatch");
    assert_eq!(mismatch.tick(), first_after, "{mismatch}");
    assert_eq!(report.states_matched, states_before, "{report}");
    assert!(report.to_string().contains("MISMATCH"), "{report}");
}

/// Where each MCAP message record ends, walking the records as the specification lays them
/// out (8 magic bytes, then opcode u8, length u64 LE, body).
fn message_ends(bytes: &[u8]) -> Vec<usize> {
    let mut ends = Vec::new();
    let mut i = 8;
    while i + 9 <= bytes.len() {
        let op = bytes[i];
        let len = u64::from_le_bytes(bytes[i + 1..i + 9].try_into().unwrap()) as usize;
        let end = i + 9 + len;
        if op == 0x05 {
            ends.push(end);
        }
        if op == 0x02 {
            break; // the footer
        }
        i = end;
    }
    ends
}

#[test]
fn a_file_cut_anywhere_reads_every_complete_record_before_the_cut() {
    let (path, stats) = recorded("cut.mcap");
    let bytes = std::fs::read(&path).expect("file");
    let full = read_bytes(&bytes).expect("reads");
    let ends = message_ends(&bytes);
    // scene, the entries, end.
    assert_eq!(ends.len(), full.entries.len() + 2);
    let mut replayed = 0;
    for cut in 0..=bytes.len() {
        let part = &bytes[..cut];
        let complete = ends.iter().filter(|&&e| e <= cut).count();
        if complete == 0 {
            assert!(
                matches!(read_bytes(part), Err(ReadError::NoScene(_))),
                "cut at {cut}"
            );
            continue;
        }
        let recording = read_bytes(part).unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
        let n = (complete - 1).min(full.entries.len());
        assert_eq!(recording.entries.len(), n, "cut at {cut}");
        assert!(recording.entries[..] == full.entries[..n], "cut at {cut}");
        let has_end = complete == ends.len();
        assert_eq!(recording.end.is_some(), has_end, "cut at {cut}");
        assert_eq!(recording.stopped_early.is_some(), !has_end, "cut at {cut}");
        if cut % 97 == 0 || cut == bytes.len() {
            let report = replay_bytes(part, ReplayOptions::default())
                .unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
            assert!(report.matched(), "cut at {cut}: {report}");
            let states = recording
                .entries
                .iter()
                .filter(|e| matches!(e, Entry::State(_)))
                .count() as u64;
            assert_eq!(report.states_matched, states, "cut at {cut}");
            assert_eq!(report.complete, has_end);
            replayed += 1;
        }
    }
    assert!(replayed > 10);
    // The same on disk, through the path API.
    let cut_path = temp("cut-on-disk.mcap");
    std::fs::write(&cut_path, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let report = replay(&cut_path).expect("replays");
    assert!(report.matched() && !report.complete && report.stopped_early.is_some());
    assert!(report.states_matched > 0 && report.states_matched < stats.counts.states);
    assert!(report.to_string().contains("ends early"), "{report}");
}

/// Removes the `n`-th message record on `topic` (counted from 0) from the file.
fn without_message(bytes: &[u8], topic_channel: u16, n: usize) -> Vec<u8> {
    let mut i = 8;
    let mut seen = 0;
    while i + 9 <= bytes.len() {
        let op = bytes[i];
        let len = u64::from_le_bytes(bytes[i + 1..i + 9].try_into().unwrap()) as usize;
        let end = i + 9 + len;
        if op == 0x05 {
            let channel = u16::from_le_bytes([bytes[i + 9], bytes[i + 10]]);
            if channel == topic_channel {
                if seen == n {
                    let mut out = bytes[..i].to_vec();
                    out.extend_from_slice(&bytes[end..]);
                    return out;
                }
                seen += 1;
            }
        }
        i = end;
    }
    panic!("no such message");
}

/// The channel id of `topic`, from the channel records.
fn channel_id(bytes: &[u8], topic: &str) -> u16 {
    let mut i = 8;
    while i + 9 <= bytes.len() {
        let op = bytes[i];
        let len = u64::from_le_bytes(bytes[i + 1..i + 9].try_into().unwrap()) as usize;
        if op == 0x04 {
            // id u16, schema id u16, topic: u32 length + bytes
            let body = &bytes[i + 9..];
            let id = u16::from_le_bytes([body[0], body[1]]);
            let tlen = u32::from_le_bytes(body[4..8].try_into().unwrap()) as usize;
            if &body[8..8 + tlen] == topic.as_bytes() {
                return id;
            }
        }
        i += 9 + len;
    }
    panic!("no channel {topic}");
}

#[test]
fn a_recording_that_lost_records_is_refused() {
    let (path, stats) = recorded("lossy.mcap");
    let bytes = std::fs::read(&path).expect("file");

    let no_command = without_message(&bytes, channel_id(&bytes, "command"), 3);
    let err = replay_bytes(&no_command, ReplayOptions::default()).unwrap_err();
    assert!(
        matches!(
            err,
            ReplayError::Lossy {
                commands: 1,
                step_failures: 0,
                states: 0
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("dropped 1 commands"), "{err}");
    // Not even with lost states allowed.
    let lenient = ReplayOptions {
        allow_lost_states: true,
    };
    assert!(matches!(
        replay_bytes(&no_command, lenient),
        Err(ReplayError::Lossy { commands: 1, .. })
    ));

    let no_failure = without_message(&bytes, channel_id(&bytes, "step_failure"), 0);
    assert!(matches!(
        replay_bytes(&no_failure, lenient),
        Err(ReplayError::Lossy {
            step_failures: 1,
            ..
        })
    ));

    let no_state = without_message(&bytes, channel_id(&bytes, "state"), 4);
    assert!(matches!(
        replay_bytes(&no_state, ReplayOptions::default()),
        Err(ReplayError::Lossy {
            commands: 0,
            step_failures: 0,
            states: 1
        })
    ));
    let report = replay_bytes(&no_state, lenient).expect("replays with lost states allowed");
    assert!(report.matched(), "{report}");
    assert_eq!(report.lost_states, 1);
    assert_eq!(report.states_matched, stats.counts.states - 1);

    // The untouched file is fine, through every entry point.
    assert!(replay_with(&path, lenient).expect("replays").matched());
}

// ---------------------------------------------------------------------------------------------
// kill -9 while recording
// ---------------------------------------------------------------------------------------------

const CHILD_ENV: &str = "PARTICLED_RECORD_CHILD";

/// Not a test on its own: run by `a_recorder_killed_mid_write_leaves_a_readable_file` in a
/// child process, which records until it is killed.
#[test]
fn recording_child() {
    let Some(path) = std::env::var_os(CHILD_ENV) else {
        return;
    };
    let mut rec = Recorder::start(&path, SCENE, SCENE_NAME, 1).expect("recorder");
    let mut sim = scene().build();
    rec.state_of(&sim);
    for i in 0u64..10_000_000 {
        if i % 50 == 0 {
            let cmd = RecordedCommand::Force(ForceCmd::Set {
                id: "push".into(),
                particles: vec![4],
                force: [0.0, (i % 7) as f64 * 0.01, 0.0],
                client: None,
            });
            apply_to_sim(&mut sim, &cmd).expect("applies");
            rec.command(sim.tick(), sim.time(), cmd);
        }
        sim.step().expect("step");
        rec.state_of(&sim);
        // About the pace of a fast daemon.
        if i % 5 == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
        // Keep the file small whatever happens to the parent.
        if i % 1000 == 0 && std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) > 64 << 20 {
            break;
        }
    }
    std::process::abort();
}

struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_recorder_killed_mid_write_leaves_a_readable_file() {
    let path = temp("killed.mcap");
    let _ = std::fs::remove_file(&path);
    let child = std::process::Command::new(std::env::current_exe().expect("test binary"))
        .args(["--exact", "recording_child", "--nocapture"])
        .env(CHILD_ENV, &path)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("child");
    let mut child = KillOnDrop(child);
    let deadline = Instant::now() + Duration::from_secs(60);
    while std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) < 1 << 20 {
        assert!(Instant::now() < deadline, "the child did not record");
        std::thread::sleep(Duration::from_millis(5));
    }
    // SIGKILL: no destructor, no footer, the writer wherever it was.
    child.0.kill().expect("kill");
    child.0.wait().expect("wait");

    let recording = read_all(&path).expect("a killed recording still reads");
    assert!(recording.end.is_none());
    assert!(recording.stopped_early.is_some());
    assert!(
        recording.entries.len() > 1000,
        "{}",
        recording.entries.len()
    );
    // What this checks is the cut, not whether a busy machine let the writer keep up.
    let lenient = ReplayOptions {
        allow_lost_states: true,
    };
    let report = replay_with(&path, lenient).expect("replays");
    assert!(report.matched(), "{report}");
    assert!(!report.complete);
    assert!(report.states_matched > 1000);
}
