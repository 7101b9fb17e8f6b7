//! Recordings replay bit for bit, tampering is found at its tick, a cut file reads up to the cut, a lossy one is refused, and Foxglove reads what they show.
//!
//! This file holds what the modules share (the allocation counter, the scene, temporary
//! paths) and the kill -9 test, whose child process runs `recording_child` by its exact name.

mod damaged;
mod foxglove;
mod replays;
mod session;
mod tampering;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use particled::daemon::record::{read_all, RecordedCommand, Recorder};
use particled::daemon::stepper::apply::apply_to_sim;
use particled::protocol::ForceCmd;
use particled::replay::{replay_with, ReplayOptions};
use particled::sim::Scene;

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

fn scene() -> Scene {
    Scene::parse(SCENE, SCENE_NAME).expect("scene")
}

// ---------------------------------------------------------------------------------------------
// kill -9 while recording
// ---------------------------------------------------------------------------------------------

const CHILD_ENV: &str = "PARTICLED_RECORD_CHILD";

/// Not a test on its own (hence ignored, so that no run counts it as a pass): the child
/// process of `a_recorder_killed_mid_write_leaves_a_readable_file`, run by its exact name
/// with `--ignored`, which records until it is killed.
#[test]
#[ignore = "the child process of a_recorder_killed_mid_write_leaves_a_readable_file"]
fn recording_child() {
    let path = std::env::var_os(CHILD_ENV).expect("run by its parent test, which sets the path");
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
        .args(["--exact", "recording_child", "--ignored", "--nocapture"])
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
