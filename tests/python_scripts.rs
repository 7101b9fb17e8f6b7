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

mod common;

use common::python;
use nalgebra::Complex;
use particled::client::{ClientError, ConnectArgs};
use particled::daemon::protocol::{Code, Error};
use serde_json::Value;
use std::net::TcpListener;
use std::os::unix::process::{CommandExt, ExitStatusExt};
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

/// Polls the daemon with the shared client until it answers (up to ~10 s).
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
    let output = script(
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
    let output = script(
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
    let output = script(
        "drag.py",
        &["--connect", &endpoint, "--clear", "--id", "test"],
        Duration::from_secs(30),
    );
    expect_success(&output, "drag.py --clear");
    let output = script(
        "drag.py",
        &["--connect", &endpoint, "--clear", "--id", "test"],
        Duration::from_secs(30),
    );
    // An error reply: the CLI's status 2.
    assert_eq!(output.status.code(), Some(2), "clearing a missing force");
    let err = text(&output.stderr);
    assert!(err.starts_with("error: not_found: "), "{err}");
    assert!(!err.contains("Traceback"), "{err}");

    // penalty_sweep.py: offsets and largest stable RK4 steps.
    let started = Instant::now();
    let output = script(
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
    let output = client_info(&["--connect", &endpoint, "--json"], Duration::from_secs(30));
    expect_success(&output, "python -m particled_client --json");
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

    // The client's keys are the ones `info` states.
    let output = client_info(&["--connect", &endpoint], Duration::from_secs(30));
    expect_success(&output, "python -m particled_client");
    let listed = info["keys"].as_object().expect("info.keys");
    assert!(listed.len() >= 7, "{listed:?}");
    let shown = text(&output.stdout);
    for (name, key) in listed {
        let key = key.as_str().expect("a key");
        assert!(
            shown
                .lines()
                .any(|l| l.split_whitespace().eq(["key", name, key])),
            "the client does not use info's {name} key {key}:\n{shown}"
        );
    }
    let output = script(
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

    assert!(
        daemon.child.try_wait().expect("poll").is_none(),
        "the daemon died:\n{}",
        daemon.log()
    );
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_package_s_unit_tests_pass() {
    let output = py(
        &[
            "-m",
            "unittest",
            "discover",
            "-s",
            "clients/python/tests",
            "-v",
        ],
        Duration::from_secs(120),
    );
    let err = text(&output.stderr);
    expect_success(
        &output,
        "python -m unittest discover -s clients/python/tests",
    );
    let ran: usize = err
        .lines()
        .find_map(|l| {
            l.strip_prefix("Ran ")?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no `Ran N tests` line:\n{err}"));
    assert!(ran >= 10, "only {ran} tests ran:\n{err}");
    assert!(err.trim_end().ends_with("OK"), "{err}");
}

/// The first line of a process's stderr.
fn first_error_line(output: &Output) -> String {
    text(&output.stderr)
        .lines()
        .next()
        .unwrap_or("")
        .to_string()
}

/// The `<code>` of an `error: <code>: <message>` line.
fn error_code(line: &str) -> &str {
    line.strip_prefix("error: ")
        .and_then(|rest| rest.split(':').next())
        .unwrap_or_else(|| panic!("not an `error: <code>: <message>` line: {line}"))
}

/// Asserts a one-line `error: <code>: ...` report without a traceback.
fn assert_one_error_line(output: &Output, code: &str, what: &str) {
    let err = text(&output.stderr);
    assert!(
        err.starts_with(&format!("error: {code}: ")) && err.trim_end().lines().count() == 1,
        "{what}: expected one line `error: {code}: ...`, got:\n{err}"
    );
}

#[test]
fn the_python_clients_share_the_cli_s_defaults_and_exit_statuses() {
    // The package's defaults and statuses against the CLI's own.
    let program = "import json, particled_client as pc\n\
                   conf = pc.zenoh_config()\n\
                   print(json.dumps({\n\
                   'mode': json.loads(conf.get_json('mode')),\n\
                   'connect': json.loads(conf.get_json('connect/endpoints')),\n\
                   'multicast': json.loads(conf.get_json('scouting/multicast/enabled')),\n\
                   'prefix': pc.DEFAULT_PREFIX, 'timeout': pc.DEFAULT_TIMEOUT,\n\
                   'rejected': pc.DaemonError('x', 'y').exit_code,\n\
                   'unreachable': pc.Unreachable('y').exit_code,\n\
                   'usage': pc.EXIT_USAGE}))";
    let output = py(&["-c", program], Duration::from_secs(60));
    expect_success(&output, "the package's defaults");
    let python_side: Value = serde_json::from_slice(&output.stdout).expect("JSON");
    let defaults = ConnectArgs::default();
    let options = defaults.bus_options();
    assert_eq!(
        python_side["mode"],
        options.mode.expect("the CLI sets a mode").as_str()
    );
    assert_eq!(python_side["connect"], serde_json::json!(options.connect));
    assert_eq!(
        python_side["multicast"],
        options.multicast_scouting.expect("the CLI sets scouting")
    );
    assert_eq!(python_side["prefix"], defaults.prefix);
    assert_eq!(
        num(&python_side["timeout"], "timeout"),
        defaults.timeout.as_secs_f64()
    );
    let rejected = ClientError::Rejected(Error {
        code: Code::NotFound,
        message: "no force 'x'".into(),
    });
    assert_eq!(python_side["rejected"], rejected.exit_code());
    let unreachable = ClientError::NoDaemon {
        place: "tcp/127.0.0.1:1".into(),
        key: "particled/*/info".into(),
    };
    assert_eq!(python_side["unreachable"], unreachable.exit_code());

    // Nothing at the endpoint: the CLI's status (1), and one `error: unreachable:` line.
    let dead = format!("tcp/127.0.0.1:{}", free_port());
    let rust = cli(
        &["info", "--connect", &dead, "--timeout", "1"],
        Duration::from_secs(30),
    );
    assert_eq!(rust.status.code(), Some(1), "{}", text(&rust.stderr));
    let connection = ["--connect", &dead, "--timeout", "1"];
    let runs = [
        ("watch.py", vec!["--seconds", "1"]),
        ("drag.py", vec!["--clear", "--id", "x"]),
        ("penalty_sweep.py", vec!["--k", "100"]),
        // A peer opens without anyone there; then nothing answers the discovery.
        ("drag.py", vec!["--mode", "peer", "--clear", "--id", "x"]),
    ];
    for (name, args) in &runs {
        let output = script(
            name,
            &[&connection[..], args].concat(),
            Duration::from_secs(30),
        );
        let what = format!("{name} {}", args.join(" "));
        assert_eq!(output.status.code(), rust.status.code(), "{what}");
        assert_one_error_line(&output, "unreachable", &what);
    }
    let output = client_info(&connection, Duration::from_secs(30));
    assert_eq!(output.status.code(), rust.status.code());
    assert_one_error_line(&output, "unreachable", "python -m particled_client");

    // Bad arguments: the CLI's status (2, clap's), before connecting.
    let rust = cli(
        &[
            "force",
            "set",
            "--id",
            "a",
            "--particles",
            "0",
            "--force",
            "1,2",
        ],
        Duration::from_secs(30),
    );
    assert_eq!(rust.status.code(), Some(2), "{}", text(&rust.stderr));
    for (name, args) in [
        ("drag.py", ["--force", "1,2"]),
        ("watch.py", ["--coord", "w"]),
        ("penalty_sweep.py", ["--k", "-1"]),
    ] {
        let output = script(name, &args, Duration::from_secs(30));
        let err = text(&output.stderr);
        assert_eq!(output.status.code(), rust.status.code(), "{name}: {err}");
        assert!(err.contains("usage: "), "{name}: {err}");
    }
}

/// A process whose output goes to a file; killed when dropped.
struct Background {
    child: Child,
    log: PathBuf,
}

impl Background {
    fn spawn(mut command: Command, log: PathBuf) -> Background {
        let out = std::fs::File::create(&log).expect("create the log");
        let err = out.try_clone().expect("share the log");
        // SAFETY: between fork and exec the child only calls signal(2), which is
        // async-signal-safe. A test run started in the background of a shell without job
        // control inherits SIGINT ignored; Ctrl-C must reach the child as it does from a
        // terminal.
        unsafe {
            command.pre_exec(|| {
                libc::signal(libc::SIGINT, libc::SIG_DFL);
                Ok(())
            });
        }
        let child = command
            .current_dir(root())
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .expect("spawn");
        Background { child, log }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits until the log contains `needle`.
    fn wait_for(&mut self, needle: &str, limit: Duration) {
        let start = Instant::now();
        while !self.log().contains(needle) {
            if let Some(status) = self.child.try_wait().expect("poll") {
                panic!("exited ({status}) before `{needle}`:\n{}", self.log());
            }
            assert!(
                start.elapsed() < limit,
                "no `{needle}` within {limit:?}:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Sends SIGINT (what Ctrl-C sends) and waits for the process to end.
    fn interrupt(&mut self, limit: Duration) -> std::process::ExitStatus {
        let status = Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status()
            .expect("run kill");
        assert!(status.success(), "kill -INT");
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().expect("poll") {
                return status;
            }
            assert!(
                start.elapsed() < limit,
                "still running {limit:?} after SIGINT:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn error_replies_and_ctrl_c_end_the_python_clients_as_they_end_the_cli() {
    require_python_packages();
    let dir = temp_dir();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut daemon = start_daemon(port, &dir);
    wait_until_ready(&mut daemon, &endpoint);
    let limit = Duration::from_secs(30);
    let connection = ["--connect", endpoint.as_str()];

    // Error replies: the CLI's status (2), and the daemon's code in one line.
    let cases: [(Vec<&str>, &str, Vec<&str>); 3] = [
        // A force that is not there.
        (
            vec!["force", "clear", "--id", "ghost"],
            "drag.py",
            vec!["--clear", "--id", "ghost"],
        ),
        // A force on a particle the scene does not have.
        (
            vec![
                "force",
                "set",
                "--id",
                "far",
                "--particles",
                "99",
                "--force",
                "0,1,0",
            ],
            "drag.py",
            vec!["--force", "0,1,0", "--particles", "99", "--id", "far"],
        ),
        // A step the daemon refuses (above dt's range), asked in the middle of a sweep.
        (
            vec!["param", "set", "dt=5"],
            "penalty_sweep.py",
            vec!["--k", "100", "--dt-hi", "5", "--quiet"],
        ),
    ];
    for (rust_args, name, python_args) in &cases {
        let rust = cli(&[&rust_args[..], &connection[..]].concat(), limit);
        let what = format!("particled {}", rust_args.join(" "));
        assert_eq!(
            rust.status.code(),
            Some(2),
            "{what}: {}",
            text(&rust.stderr)
        );
        let code = error_code(&first_error_line(&rust)).to_string();
        let output = script(name, &[&connection[..], &python_args[..]].concat(), limit);
        let what = format!("{name} {}", python_args.join(" "));
        assert_eq!(output.status.code(), rust.status.code(), "{what}");
        let line = first_error_line(&output);
        assert_eq!(error_code(&line), code, "{what}: {line}");
        assert!(!text(&output.stderr).contains("Traceback"), "{what}");
    }
    // The refused sweep put the daemon back as it was.
    let output = client_info(&["--connect", &endpoint, "--json"], limit);
    expect_success(&output, "python -m particled_client --json");
    let info: Value = serde_json::from_slice(&output.stdout).expect("info JSON");
    assert_eq!(num(&info["dt"], "dt"), 0.001);

    // Ctrl-C in the middle of a move: the spring is cleared, then the script ends by SIGINT,
    // as an interrupted CLI command does.
    let mut command = Command::new(python());
    command.arg("scripts/drag.py").args(connection).args([
        "--move",
        "--target",
        "0,0,0",
        "--id",
        "wave",
        "--seconds",
        "60",
    ]);
    let mut mover = Background::spawn(command, dir.join("move.log"));
    mover.wait_for("wave: moving the target", limit);
    std::thread::sleep(Duration::from_millis(300));
    let status = mover.interrupt(limit);
    let log = mover.log();
    assert_eq!(status.signal(), Some(2), "drag.py --move: {status}\n{log}");
    assert!(log.contains("wave: released"), "{log}");
    assert!(log.contains("interrupted"), "{log}");
    assert!(!log.contains("Traceback"), "{log}");
    let output = script(
        "drag.py",
        &[&connection[..], &["--clear", "--id", "wave"]].concat(),
        limit,
    );
    assert_eq!(output.status.code(), Some(2), "the spring was left behind");

    // The CLI interrupted while it waits for a reply.
    let mut command = Command::new(env!("CARGO_BIN_EXE_particled"));
    command
        .args(["ctl", "run-until", "1e6", "--timeout", "600"])
        .args(connection);
    let mut waiting = Background::spawn(command, dir.join("cli.log"));
    std::thread::sleep(Duration::from_millis(1500));
    let status = waiting.interrupt(limit);
    assert_eq!(
        status.signal(),
        Some(2),
        "particled ctl run-until: {status}\n{}",
        waiting.log()
    );

    assert!(
        daemon.child.try_wait().expect("poll").is_none(),
        "the daemon died:\n{}",
        daemon.log()
    );
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
}
