//! The Python clients against the real daemon binary: the `particled_client` package
//! (clients/python) and the scripts in scripts/ built on it.
//!
//! The Python is tests/common's `python()`: $PARTICLED_PYTHON (scripts/test sets it to the
//! .venv it makes from clients/python/requirements.lock), else the checkout's .venv; without
//! either these tests fail, in one line naming scripts/test, they do not skip.
//!
//! Starts `particled run` on the particle-on-line scene on a free loopback port and runs
//! `penalty_sweep.py`, `watch.py`, `drag.py` and `python -m particled_client` against it; runs
//! the package's own unit tests (clients/python/tests); and checks that the Python clients
//! exit with the `particled` CLI's statuses (0 ok, 1 unreachable, 2 usage or an error reply,
//! death by SIGINT on Ctrl-C) and use its connection defaults (a Zenoh client of
//! tcp/127.0.0.1:7447).
//!
//! What the sweep must find, for the scene's y equation m y'' + c y' + k y = f with m = 1,
//! c = penalty.kd + air.kd = 20 + 1 = 21 N s/m and f = 10 N:
//! - the steady offset is f / k: every integrator's fixed point under a constant force is
//!   exactly y = f / k, so what is left after settling is the transient, which the script
//!   runs down below its --settle-tol (1e-9); asserted within 1e-7 relative.
//! - the largest stable RK4 step is the first h at which |R(h lambda)| > 1 for an
//!   eigenvalue lambda of [[0, 1], [-k/m, -c/m]], R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24,
//!   computed here independently. For k = 1000 (zeta = 0.33) that is h w = 2.7908, inside
//!   the classic 2.785..2.83 band; k = 100 is overdamped (zeta = 1.05, real eigenvalues
//!   -7.3 and -13.7), so the limit is 2.785 / 13.7 = 0.2033 s, h w = 2.03. The bisection
//!   stops at a bracket with hi / lo < 1 + 1e-3 and reports lo; a trial of at least 20000
//!   steps catches a spectral radius above 1 + ln(10) / 20000, about 1e-4 above the true
//!   limit for RK4 here. So the measured limit must be within 2e-3 (relative) of theory.
//!
//! Modules: `scripts` (the scripts and the package's unit tests against the daemon, and the
//! RK4 reference the sweep is held to), `exit_statuses` (the CLI's defaults and exit statuses,
//! error replies, Ctrl-C); the shared helpers are here.

#[path = "../common/mod.rs"]
mod common;
mod exit_statuses;
mod scripts;

use common::python;
use serde_json::Value;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Kills the daemon when the test ends, passes or fails.
struct Daemon {
    child: Child,
    log: PathBuf,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Daemon {
    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

fn free_port() -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind a free port");
    listener.local_addr().expect("local address").port()
}

fn temp_dir() -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let dir = std::env::temp_dir().join(format!("particled-python-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("create a temporary directory");
    dir
}

/// Runs a command to completion, killing it after `limit`.
fn run_with_timeout(mut command: Command, limit: Duration, what: &str) -> Output {
    let mut child = command
        .current_dir(root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run {what}: {e}"));
    // Drain the pipes on threads so a chatty child cannot block on a full pipe.
    let mut out = child.stdout.take().expect("piped stdout");
    let mut err = child.stderr.take().expect("piped stderr");
    let out_thread = std::thread::spawn(move || {
        let mut buf = Vec::new();
        std::io::Read::read_to_end(&mut out, &mut buf).ok();
        buf
    });
    let err_thread = std::thread::spawn(move || {
        let mut buf = Vec::new();
        std::io::Read::read_to_end(&mut err, &mut buf).ok();
        buf
    });
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait for the child") {
            break status;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Output {
        status,
        stdout: out_thread.join().expect("stdout reader"),
        stderr: err_thread.join().expect("stderr reader"),
    }
}

/// The project's Python with `args`, from the checkout's root.
fn py(args: &[&str], limit: Duration) -> Output {
    let mut command = Command::new(python());
    command.args(args);
    // This checkout's particled_client first, whatever the environment has installed (a
    // .venv shared between checkouts holds another one's).
    let package = root().join("clients/python");
    let path = match std::env::var_os("PYTHONPATH").filter(|p| !p.is_empty()) {
        Some(rest) => std::env::join_paths(
            std::iter::once(package.clone()).chain(std::env::split_paths(&rest)),
        )
        .unwrap_or_else(|_| package.clone().into_os_string()),
        None => package.into_os_string(),
    };
    command.env("PYTHONPATH", path);
    run_with_timeout(command, limit, &format!("python {}", args.join(" ")))
}

/// `python scripts/<script> args...`.
fn script(name: &str, args: &[&str], limit: Duration) -> Output {
    let path = Path::new("scripts").join(name);
    let path = path.to_str().expect("utf-8 path");
    py(&[&[path], args].concat(), limit)
}

/// `python -m particled_client args...`: what a daemon reports about itself.
fn client_info(args: &[&str], limit: Duration) -> Output {
    py(&[&["-m", "particled_client"], args].concat(), limit)
}

/// The `particled` binary with `args`.
fn cli(args: &[&str], limit: Duration) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_particled"));
    command.args(args);
    run_with_timeout(command, limit, &format!("particled {}", args.join(" ")))
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// Panics with both streams unless the script exited 0.
fn expect_success(output: &Output, what: &str) {
    assert!(
        output.status.success(),
        "{what} failed ({}):\n--- stdout\n{}\n--- stderr\n{}",
        output.status,
        text(&output.stdout),
        text(&output.stderr)
    );
}

fn require_python_packages() {
    let output = py(
        &["-c", "import particled_client, zenoh, msgpack, matplotlib"],
        Duration::from_secs(60),
    );
    assert!(
        output.status.success(),
        "{:?} cannot import the clients' packages (scripts/test makes .venv with them):\n{}",
        python(),
        text(&output.stderr)
    );
}

fn start_daemon(port: u16, dir: &Path) -> Daemon {
    let log = dir.join("daemon.log");
    let file = std::fs::File::create(&log).expect("create the daemon log");
    let child = Command::new(env!("CARGO_BIN_EXE_particled"))
        .current_dir(root())
        .args([
            "run",
            "--scene",
            "config/scenes/particle_on_line.toml",
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
        ])
        .stdin(Stdio::null())
        .stdout(file.try_clone().expect("clone the log handle"))
        .stderr(file)
        .spawn()
        .expect("start particled run");
    Daemon { child, log }
}

/// Polls the daemon with the shared client until it answers (up to a minute: a loaded machine
/// can be slow to start it, and the wait ends as soon as it answers).
fn wait_until_ready(daemon: &mut Daemon, endpoint: &str) {
    let start = Instant::now();
    loop {
        if let Some(status) = daemon.child.try_wait().expect("poll the daemon") {
            panic!("particled exited early ({status}):\n{}", daemon.log());
        }
        let output = client_info(
            &["--connect", endpoint, "--timeout", "1", "--json"],
            Duration::from_secs(20),
        );
        if output.status.success() {
            let info: Value = serde_json::from_slice(&output.stdout).expect("info JSON");
            assert_eq!(info["name"], "particle_on_line");
            assert_eq!(info["protocol"], 1);
            return;
        }
        if start.elapsed() > Duration::from_secs(60) {
            panic!(
                "particled did not answer on {endpoint} within 60 s:\n{}\n--- daemon log\n{}",
                text(&output.stderr),
                daemon.log()
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn num(v: &Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}
