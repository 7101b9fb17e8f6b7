//! The Python clients in scripts/ against the real daemon binary.
//!
//! Starts `particled run` on the particle-on-line scene on a free loopback port and runs
//! `penalty_sweep.py`, `watch.py` and `drag.py` against it. The scripts need python3 with
//! scripts/requirements.txt installed (CI does `pip install -r scripts/requirements.txt`);
//! without them this test fails, it does not skip.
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

use nalgebra::Complex;
use serde_json::Value;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const FORCE: f64 = 10.0;
const MASS: f64 = 1.0;
/// penalty.kd + air.kd in config/scenes/particle_on_line.toml.
const DAMPING: f64 = 21.0;
/// Relative tolerance on the steady offset against f / k.
const OFFSET_RTOL: f64 = 1e-7;
/// Relative tolerance on the largest stable step against the exact RK4 limit.
const HMAX_RTOL: f64 = 2e-3;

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
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {what}: {e}. These tests need python3 with the packages of \
                 scripts/requirements.txt (pip install -r scripts/requirements.txt)"
            )
        });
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

fn python(script: &str, args: &[&str], limit: Duration) -> Output {
    let mut command = Command::new("python3");
    command.arg(Path::new("scripts").join(script)).args(args);
    run_with_timeout(command, limit, &format!("python3 scripts/{script}"))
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
    let mut command = Command::new("python3");
    command.args(["-c", "import zenoh, msgpack, matplotlib"]);
    let output = run_with_timeout(command, Duration::from_secs(60), "python3");
    assert!(
        output.status.success(),
        "python3 cannot import the scripts' packages; install them with \
         `pip install -r scripts/requirements.txt`:\n{}",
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

/// Polls the daemon with the shared client until it answers (up to ~10 s).
fn wait_until_ready(daemon: &mut Daemon, endpoint: &str) {
    let start = Instant::now();
    loop {
        if let Some(status) = daemon.child.try_wait().expect("poll the daemon") {
            panic!("particled exited early ({status}):\n{}", daemon.log());
        }
        let output = python(
            "particled_client.py",
            &["--connect", endpoint, "--timeout", "1", "--json"],
            Duration::from_secs(20),
        );
        if output.status.success() {
            let info: Value = serde_json::from_slice(&output.stdout).expect("info JSON");
            assert_eq!(info["name"], "particle_on_line");
            assert_eq!(info["protocol"], 1);
            return;
        }
        if start.elapsed() > Duration::from_secs(10) {
            panic!(
                "particled did not answer on {endpoint} within 10 s:\n{}\n--- daemon log\n{}",
                text(&output.stderr),
                daemon.log()
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// max |R(h lambda)| over the eigenvalues of the damped oscillator, R the RK4 polynomial.
fn rk4_radius(h: f64, k: f64, c: f64, m: f64) -> f64 {
    let g = c / m;
    let d = Complex::new(g * g / 4.0 - k / m, 0.0).sqrt();
    let half = Complex::new(-g / 2.0, 0.0);
    [half + d, half - d]
        .iter()
        .map(|lambda| {
            let z = lambda * h;
            let r =
                Complex::new(1.0, 0.0) + z + z * z / 2.0 + z * z * z / 6.0 + z * z * z * z / 24.0;
            r.norm()
        })
        .fold(0.0, f64::max)
}

/// The largest h from 0 up to which RK4 is stable for m y'' + c y' + k y = 0.
fn rk4_limit(k: f64, c: f64, m: f64) -> f64 {
    let w = (k / m).sqrt();
    let unstable = |h: f64| rk4_radius(h, k, c, m) > 1.0 + 1e-12;
    let n = 10_000;
    let mut prev = 0.0;
    for i in 0..=n {
        let h = 1e-3 / w * 1e4_f64.powf(i as f64 / n as f64);
        if unstable(h) {
            let (mut lo, mut hi) = (prev, h);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if unstable(mid) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            return lo;
        }
        prev = h;
    }
    panic!("RK4 never unstable for k = {k}, c = {c}");
}

#[test]
fn rk4_reference_limits() {
    // The classic points of RK4's stability region: 2 sqrt(2) on the imaginary axis,
    // 2.7853 on the negative real axis (a heavily overdamped slow-fast pair).
    let imaginary = rk4_limit(1.0, 0.0, 1.0);
    assert!((imaginary - 8f64.sqrt()).abs() < 1e-9, "{imaginary}");
    // c = 101, k = 100: eigenvalues -1 and -100; the fast one sets the limit.
    let real = rk4_limit(100.0, 101.0, 1.0) * 100.0;
    assert!((real - 2.785_293_563).abs() < 1e-6, "{real}");
}

fn num(v: &Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}

#[test]
fn python_scripts_drive_the_daemon() {
    require_python_packages();
    let dir = temp_dir();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut daemon = start_daemon(port, &dir);
    wait_until_ready(&mut daemon, &endpoint);

    // watch.py: one second of state, plotted headless.
    let png = dir.join("w.png");
    let output = python(
        "watch.py",
        &[
            "--connect",
            &endpoint,
            "--seconds",
            "1",
            "--png",
            png.to_str().expect("utf-8 path"),
        ],
        Duration::from_secs(30),
    );
    expect_success(&output, "watch.py --seconds 1 --png");
    let size = std::fs::metadata(&png).map(|m| m.len()).unwrap_or(0);
    assert!(size > 1000, "watch.py wrote no plot ({size} bytes)");
    assert!(
        std::fs::read(&png)
            .expect("read the PNG")
            .starts_with(b"\x89PNG"),
        "not a PNG"
    );
    assert!(
        text(&output.stdout).lines().any(|l| l.starts_with("tick ")),
        "watch.py printed no state lines:\n{}",
        text(&output.stdout)
    );

    // drag.py: a constant force, then clear it; a missing id is a clean error.
    let output = python(
        "drag.py",
        &[
            "--connect",
            &endpoint,
            "--force",
            "0,5,0",
            "--particles",
            "0",
            "--id",
            "test",
        ],
        Duration::from_secs(30),
    );
    expect_success(&output, "drag.py --force");
    assert!(
        text(&output.stdout).contains("applied"),
        "{}",
        text(&output.stdout)
    );
    let output = python(
        "drag.py",
        &["--connect", &endpoint, "--clear", "--id", "test"],
        Duration::from_secs(30),
    );
    expect_success(&output, "drag.py --clear");
    let output = python(
        "drag.py",
        &["--connect", &endpoint, "--clear", "--id", "test"],
        Duration::from_secs(30),
    );
    assert_eq!(output.status.code(), Some(1), "clearing a missing force");
    let err = text(&output.stderr);
    assert!(err.starts_with("error: not_found: "), "{err}");
    assert!(!err.contains("Traceback"), "{err}");

    // penalty_sweep.py: offsets and largest stable RK4 steps.
    let started = Instant::now();
    let output = python(
        "penalty_sweep.py",
        &[
            "--connect",
            &endpoint,
            "--k",
            "100,1000",
            "--force",
            "10",
            "--integrator",
            "rk4",
            "--json",
        ],
        Duration::from_secs(60),
    );
    expect_success(&output, "penalty_sweep.py");
    assert!(
        started.elapsed() < Duration::from_secs(20),
        "the sweep took {:?}",
        started.elapsed()
    );
    let doc: Value = serde_json::from_slice(&output.stdout).unwrap_or_else(|e| {
        panic!(
            "penalty_sweep.py --json printed no JSON ({e}):\n{}",
            text(&output.stdout)
        )
    });
    assert_eq!(doc["integrator"], "rk4");
    assert_eq!(num(&doc["extra_damping"], "extra_damping"), 1.0);
    let rtol = num(&doc["rtol"], "rtol");
    let results = doc["results"].as_array().expect("results");
    assert_eq!(results.len(), 2);
    for (r, k) in results.iter().zip([100.0, 1000.0]) {
        assert_eq!(num(&r["k"], "k"), k);
        let w = (k / MASS).sqrt();
        assert_eq!(r["settled"], true, "k = {k} did not settle: {r}");
        assert_eq!(num(&r["c"], "c"), DAMPING);
        let fk = FORCE / k;
        let offset = num(&r["offset"], "offset");
        assert!(
            ((offset - fk) / fk).abs() <= OFFSET_RTOL,
            "k = {k}: offset {offset} vs f/k = {fk}"
        );
        let theory = rk4_limit(k, DAMPING, MASS);
        assert_eq!(r["hmax_status"], "bracketed", "k = {k}: {r}");
        let hmax = num(&r["hmax"], "hmax");
        let bracket = r["hmax_bracket"].as_array().expect("bracket");
        let (lo, hi) = (num(&bracket[0], "lo"), num(&bracket[1], "hi"));
        assert_eq!(lo, hmax);
        assert!(
            hi / lo <= 1.0 + rtol * (1.0 + 1e-9),
            "k = {k}: bracket {lo}..{hi}"
        );
        assert!(
            ((hmax - theory) / theory).abs() <= HMAX_RTOL,
            "k = {k}: largest stable dt {hmax} (h w = {}) vs exact {theory} (h w = {})",
            hmax * w,
            theory * w
        );
        // The script's own theory column agrees with this one.
        let script_theory = num(&r["theory_hmax"], "theory_hmax");
        assert!(((script_theory - theory) / theory).abs() < 1e-6);
    }
    // The underdamped k = 1000 is inside RK4's classic band; overdamped k = 100 is not.
    let hw_1000 = num(&results[1]["hmax_w"], "hmax_w");
    assert!((2.5..=3.0).contains(&hw_1000), "h w = {hw_1000}");

    // The sweep put everything back: parameters, and the loop running (watch sees states).
    let output = python(
        "particled_client.py",
        &["--connect", &endpoint, "--json"],
        Duration::from_secs(30),
    );
    expect_success(&output, "particled_client.py --json");
    let info: Value = serde_json::from_slice(&output.stdout).expect("info JSON");
    assert_eq!(info["integrator"], "rk4");
    assert_eq!(num(&info["dt"], "dt"), 0.001);
    let param = |name: &str| {
        info["params"]
            .as_array()
            .expect("params")
            .iter()
            .find(|p| p["name"] == name)
            .map(|p| p["value"].clone())
            .unwrap_or_else(|| panic!("no parameter {name}"))
    };
    assert_eq!(num(&param("penalty.k"), "penalty.k"), 1000.0);
    assert_eq!(num(&param("penalty.kd"), "penalty.kd"), 20.0);
    let output = python(
        "watch.py",
        &["--connect", &endpoint, "--seconds", "0.5"],
        Duration::from_secs(30),
    );
    expect_success(&output, "watch.py after the sweep");
    assert!(
        text(&output.stdout).lines().any(|l| l.starts_with("tick ")),
        "no state after the sweep: is the daemon still paused?\n{}",
        text(&output.stdout)
    );

    // An unreachable daemon is a clean error with its own exit status.
    let dead = format!("tcp/127.0.0.1:{}", free_port());
    let output = python(
        "penalty_sweep.py",
        &["--connect", &dead, "--timeout", "1", "--k", "100"],
        Duration::from_secs(30),
    );
    assert_eq!(output.status.code(), Some(3), "{}", text(&output.stderr));
    let err = text(&output.stderr);
    assert!(err.starts_with("error: unreachable: "), "{err}");
    assert!(!err.contains("Traceback"), "{err}");

    assert!(
        daemon.child.try_wait().expect("poll").is_none(),
        "the daemon died:\n{}",
        daemon.log()
    );
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
}
