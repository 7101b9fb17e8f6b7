//! The client verbs of the `particled` binary (info, watch, force, param, ctl) against a daemon
//! started in-process, and the errors and log of `particled run` itself.

use std::path::Path;
use std::process::Output;
use std::time::{Duration, Instant};

use particled::client::Client;
use particled::daemon::bus::{free_loopback_port, loopback_config, loopback_endpoint, open};
use particled::daemon::config::Settings;
use particled::daemon::{Daemon, DaemonConfig, DaemonHandle};
use particled::headless::load_scene;
use particled::protocol::Snapshot;

/// How long any one wait in these tests may take before the test fails instead of hanging:
/// long, since a loaded machine can be slow, and costing nothing when all is well.
const DEADLINE: Duration = Duration::from_secs(60);

/// A daemon simulating the particle-on-line scene, listening on its own loopback port.
async fn daemon() -> (DaemonHandle, u16) {
    let port = free_loopback_port().expect("a free port");
    let scene_file =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/particle_on_line.toml");
    let scene = load_scene(&scene_file).expect("the shipped scene loads");
    let handle = tokio::time::timeout(
        DEADLINE,
        Daemon::spawn(DaemonConfig {
            settings: Settings::default(),
            scene,
            name: None,
            zenoh: loopback_config(port, &[]).expect("config"),
            paused: false,
        }),
    )
    .await
    .expect("the daemon starts in time")
    .expect("the daemon starts");
    (handle, port)
}

/// Runs `particled <args> --connect tcp/127.0.0.1:<port>`.
async fn cli(port: u16, args: &[&str]) -> Output {
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_particled"));
    command
        .args(args)
        .args(["--connect", &loopback_endpoint(port), "--timeout", "5"]);
    tokio::time::timeout(
        DEADLINE,
        tokio::task::spawn_blocking(move || command.output().expect("particled runs")),
    )
    .await
    .expect("particled finishes in time")
    .expect("the blocking task completes")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs the verb and requires it to succeed; returns its standard output.
async fn ok(port: u16, args: &[&str]) -> String {
    let o = cli(port, args).await;
    assert!(
        o.status.success(),
        "particled {args:?} failed with {:?}: {}",
        o.status.code(),
        stderr(&o)
    );
    stdout(&o)
}

/// Runs the verb and requires it to fail with `status`; returns its standard error.
async fn fails(port: u16, args: &[&str], status: i32) -> String {
    let o = cli(port, args).await;
    assert_eq!(
        o.status.code(),
        Some(status),
        "particled {args:?}: stdout {:?}, stderr {:?}",
        stdout(&o),
        stderr(&o)
    );
    stderr(&o)
}

/// The tick of `<kind> at tick <N> (t = <t> s)`.
fn tick(out: &str, kind: &str) -> u64 {
    let line = out.trim();
    let rest = line
        .strip_prefix(kind)
        .and_then(|r| r.strip_prefix(" at tick "))
        .unwrap_or_else(|| panic!("expected `{kind} at tick N (t = ...)`, got {line:?}"));
    let n = rest.split_whitespace().next().unwrap_or_default();
    n.parse().unwrap_or_else(|_| panic!("no tick in {line:?}"))
}

/// A client session of the test's own, for looking at the daemon directly.
async fn observer(port: u16, handle: &DaemonHandle) -> Client {
    let session =
        tokio::time::timeout(DEADLINE, open(loopback_config(0, &[port]).expect("config")))
            .await
            .expect("opens in time")
            .expect("opens");
    Client::with_session(session, "particled", handle.name(), Duration::from_secs(5))
        .expect("valid keys")
}

/// Polls snapshots until `done` holds.
async fn snapshot_until(client: &Client, what: &str, done: impl Fn(&Snapshot) -> bool) -> Snapshot {
    let start = Instant::now();
    loop {
        let snapshot = client.snapshot().await.expect("a snapshot");
        if done(&snapshot) {
            return snapshot;
        }
        assert!(
            start.elapsed() < DEADLINE,
            "never: {what}; last {snapshot:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn info_finds_the_only_daemon_and_prints_its_parameters() {
    let (handle, port) = daemon().await;

    // No --sim: found by `get particled/*/info`.
    let out = ok(port, &["info"]).await;
    for expected in [
        "name        particle_on_line",
        "protocol    1",
        "particles   1",
        "integrator  rk4 (of ",
        "dt          0.001 s",
        "rtf_target  1",
        "particled/particle_on_line/cmd/control",
        "parameters",
    ] {
        assert!(out.contains(expected), "{expected:?} missing from\n{out}");
    }
    let penalty = out
        .lines()
        .find(|l| l.trim_start().starts_with("penalty.k "))
        .unwrap_or_else(|| panic!("no penalty.k row in\n{out}"));
    let cells: Vec<&str> = penalty.split_whitespace().collect();
    assert_eq!(
        &cells[..5],
        ["penalty.k", "float", "1000", "[0,", "1000000000]"],
        "{penalty}"
    );
    assert!(
        penalty.contains("penalty stiffness"),
        "the doc is shown: {penalty}"
    );
    // dt must be above 0: its range is the half-open interval, and nothing else says so.
    let dt = out
        .lines()
        .find(|l| l.starts_with("  dt "))
        .unwrap_or_else(|| panic!("no dt row in\n{out}"));
    let cells: Vec<&str> = dt.split_whitespace().collect();
    assert_eq!(&cells[..5], ["dt", "float", "0.001", "(0,", "1]"], "{dt}");
    assert!(!dt.contains("must be"), "{dt}");

    // Naming the simulation skips discovery; a wrong name finds nobody.
    let named = ok(port, &["info", "--sim", "particle_on_line"]).await;
    assert_eq!(named, out);
    let err = fails(port, &["ctl", "pause", "--sim", "elsewhere"], 1).await;
    assert!(
        err.contains("nothing answered particled/elsewhere/cmd/control"),
        "{err}"
    );

    handle.shutdown().await.expect("clean shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_daemon_the_verbs_say_so_and_exit_1() {
    let port = free_loopback_port().expect("a free port");
    let err = fails(port, &["info"], 1).await;
    assert!(
        err.contains(&format!("error: no daemon found at tcp/127.0.0.1:{port}")),
        "{err}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn param_set_is_read_back_and_out_of_range_values_are_refused() {
    let (handle, port) = daemon().await;

    let out = ok(port, &["param", "set", "penalty.k=2000"]).await;
    tick(&out, "applied");
    let out = ok(port, &["param", "get", "penalty.k"]).await;
    assert_eq!(out.trim(), "penalty.k = 2000");

    let err = fails(port, &["param", "set", "penalty.k=-1"], 2).await;
    assert!(err.starts_with("error: out_of_range: "), "{err}");
    assert!(err.contains("penalty.k"), "{err}");

    // All or nothing: the good value next to the bad one did not change either.
    fails(port, &["param", "set", "penalty.kd=5", "penalty.k=-1"], 2).await;
    let out = ok(port, &["param", "get", "penalty.k", "penalty.kd"]).await;
    let lines: Vec<String> = out
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>().join(" "))
        .collect();
    assert_eq!(lines, ["penalty.k = 2000", "penalty.kd = 20"], "{out}");

    // A vector, and a name that does not exist.
    ok(port, &["param", "set", "pull.force=[0,0.5,0]"]).await;
    let out = ok(port, &["param", "get", "pull.force"]).await;
    assert_eq!(out.trim(), "pull.force = [0, 0.5, 0]");
    let err = fails(port, &["param", "get", "penalty.q"], 2).await;
    assert!(err.starts_with("error: not_found: "), "{err}");

    // Every parameter, one per line.
    let all = ok(port, &["param", "get"]).await;
    assert!(all.lines().any(|l| l.starts_with("dt ")), "{all}");
    assert!(all.lines().any(|l| l.starts_with("integrator ")), "{all}");

    handle.shutdown().await.expect("clean shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ctl_steps_exactly_n_ticks_and_only_while_paused() {
    let (handle, port) = daemon().await;

    let err = fails(port, &["ctl", "step", "1"], 2).await;
    assert!(err.starts_with("error: incorrect_state: "), "{err}");

    let paused = tick(&ok(port, &["ctl", "pause"]).await, "paused");
    let stepped = tick(&ok(port, &["ctl", "step", "10"]).await, "applied");
    assert_eq!(stepped, paused + 10);
    let once = tick(&ok(port, &["ctl", "step"]).await, "applied");
    assert_eq!(once, stepped + 1, "n defaults to 1");

    // run-until replies when the time is reached, paused there.
    let target = (once + 50) as f64 * 0.001;
    let out = ok(port, &["ctl", "run-until", &target.to_string()]).await;
    assert!(tick(&out, "paused") >= once + 49, "{out}");

    let resumed = tick(&ok(port, &["ctl", "resume"]).await, "resumed");
    assert!(resumed >= once);
    let reset = tick(&ok(port, &["ctl", "reset"]).await, "reset");
    assert!(
        reset < resumed,
        "reset goes back to t = 0: {reset} after {resumed}"
    );

    handle.shutdown().await.expect("clean shutdown");
}

/// A `ctl step` that the simulation stops at a blow-up is answered with the code `blowup`,
/// one line, status 2; the daemon is paused at its last good state and steps on from there.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ctl_step_into_a_blow_up_is_answered_with_the_blowup_code() {
    let (handle, port) = daemon().await;
    let look = observer(port, &handle).await;
    tick(&ok(port, &["ctl", "pause"]).await, "paused");
    // Explicit Euler at h w = 0.5 * 31.6 on the pulled penalty particle: the amplitude
    // grows about 16 times a step.
    ok(
        port,
        &[
            "force",
            "set",
            "--id",
            "pull",
            "--particles",
            "0",
            "--force",
            "0,10,0",
        ],
    )
    .await;
    ok(port, &["param", "set", "integrator=euler", "dt=0.5"]).await;
    let before = look.snapshot().await.expect("a snapshot");
    let err = fails(port, &["ctl", "step", "1000"], 2).await;
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("error: blowup: energy "), "{err}");
    let after = look.snapshot().await.expect("a snapshot");
    assert!(
        err.trim_end()
            .ends_with(&format!("; rolled back to tick {} and paused", after.tick)),
        "{err}"
    );
    assert!(
        after.tick >= before.tick && after.tick < before.tick + 10,
        "rolled back to a good state within a few steps: {} after {}",
        after.tick,
        before.tick
    );
    assert!(after
        .x
        .iter()
        .chain(&after.v)
        .flatten()
        .all(|c| c.is_finite()));
    ok(
        port,
        &["param", "set", "integrator=implicit_euler", "dt=0.001"],
    )
    .await;
    let stepped = tick(&ok(port, &["ctl", "step", "5"]).await, "applied");
    assert_eq!(stepped, after.tick + 5);
    handle.shutdown().await.expect("clean shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn force_set_pulls_the_particle_and_clear_releases_it() {
    let (handle, port) = daemon().await;
    let look = observer(port, &handle).await;

    // A pull of -5 N against the penalty k = 1000 N/m settles at y = -0.005.
    let out = ok(
        port,
        &[
            "force",
            "set",
            "--id",
            "push",
            "--particles",
            "0",
            "--force",
            "0,-5,0",
        ],
    )
    .await;
    tick(&out, "applied");
    let pulled = snapshot_until(&look, "the particle moves toward -y", |s| s.x[0][1] < -1e-3).await;
    assert_eq!(pulled.forces.len(), 1, "{:?}", pulled.forces);

    let out = ok(port, &["force", "clear", "--id", "push"]).await;
    tick(&out, "applied");
    let snapshot = look.snapshot().await.expect("a snapshot");
    assert!(snapshot.forces.is_empty(), "{:?}", snapshot.forces);
    snapshot_until(&look, "the particle returns to the line", |s| {
        s.x[0][1] > -1e-3
    })
    .await;

    // Unknown particles are refused.
    let err = fails(
        port,
        &[
            "force",
            "set",
            "--id",
            "far",
            "--particles",
            "7",
            "--force",
            "0,1,0",
        ],
        2,
    )
    .await;
    assert!(err.starts_with("error: not_found: "), "{err}");

    // A force tagged with the CLI's own client name goes when the command does.
    ok(
        port,
        &[
            "force",
            "set",
            "--id",
            "brief",
            "--particles",
            "0",
            "--force",
            "0,-5,0",
            "--client",
            "cli",
        ],
    )
    .await;
    snapshot_until(&look, "the tagged force is released", |s| {
        s.forces.is_empty()
    })
    .await;

    look.close().await.expect("close");
    handle.shutdown().await.expect("clean shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_prints_one_line_per_message() {
    let (handle, port) = daemon().await;

    let out = ok(port, &["watch", "state", "--count", "3"]).await;
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 3, "{out}");
    for line in &lines {
        assert!(line.starts_with("tick "), "{line}");
        assert!(line.contains(" x [0.000000, "), "{line}");
    }

    let out = ok(port, &["watch", "stats", "--count", "1", "--json"]).await;
    let stats: serde_json::Value = serde_json::from_str(out.trim()).expect("a JSON line");
    assert_eq!(stats["particles"], 1, "{out}");
    assert!(stats["rtf"].is_number(), "{out}");

    // --seconds stops a watch that sees nothing (it ends, successfully, with nothing
    // printed), and not before that long.
    let started = Instant::now();
    let out = ok(port, &["watch", "events", "--seconds", "0.3"]).await;
    assert_eq!(out, "");
    let took = started.elapsed();
    assert!(took >= Duration::from_millis(300), "ended after {took:?}");

    handle.shutdown().await.expect("clean shutdown");
}

/// `particled run --scene <particle_on_line> <args>`, its output piped, its environment
/// without RUST_LOG, NO_COLOR and the backtrace switches unless `env` sets them.
fn daemon_command(args: &[&str], env: &[(&str, &str)]) -> std::process::Command {
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/particle_on_line.toml");
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_particled"));
    command
        .args(["run", "--scene"])
        .arg(scene)
        .args(args)
        .env_remove("RUST_LOG")
        .env_remove("NO_COLOR")
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .env_remove("PARTICLED_BACKTRACE")
        .envs(env.iter().copied())
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    command
}

/// Runs `command` to its end, within the deadline.
fn finish(mut command: std::process::Command) -> Output {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(command.output().expect("particled runs"));
    });
    rx.recv_timeout(DEADLINE)
        .expect("particled finishes in time")
}

/// A child process that is killed and reaped if the test fails before it ends it.
struct Reaped(Option<std::process::Child>);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The line `particled run` fails with: the only `error: ` line on its stderr, which (with
/// the log lines before it) holds no location in Zenoh's (or any) source.
fn run_error(o: &Output) -> String {
    let err = stderr(o);
    assert_eq!(
        o.status.code(),
        Some(1),
        "stdout {:?}, stderr {err:?}",
        stdout(o)
    );
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error: ")).collect();
    assert_eq!(errors.len(), 1, "one error line: {err:?}");
    assert!(!err.contains(".rs:"), "{err}");
    assert!(!stdout(o).contains("error"), "{:?}", stdout(o));
    errors[0].to_string()
}

/// A second daemon on a port a first one listens on says whose the port probably is and
/// what to do, in one line without Zenoh's source locations, even with RUST_BACKTRACE=1;
/// and a daemon's log to a pipe has no colours (ANSI escapes) in it.
#[test]
fn a_second_daemon_on_a_taken_port_says_what_to_do_and_the_log_has_no_colours() {
    let port = free_loopback_port().expect("a free port");
    let endpoint = loopback_endpoint(port);
    let mut first = Reaped(Some(
        daemon_command(&["--listen", &endpoint], &[])
            .spawn()
            .expect("particled run starts"),
    ));
    let child = first.0.as_mut().expect("started");
    // Started once it says so on stdout (its session is open, its endpoint taken).
    let out = child.stdout.take().expect("piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(out).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let started = rx
        .recv_timeout(DEADLINE)
        .expect("the first daemon says it started");
    assert!(started.starts_with("particled: simulating"), "{started}");
    let pid = child.id();

    let second = finish(daemon_command(
        &["--listen", &endpoint, "--name", "second"],
        &[("RUST_BACKTRACE", "1")],
    ));
    let line = run_error(&second);
    assert!(
        line.starts_with(&format!(
            "error: cannot listen on {endpoint}: the address is in use"
        )),
        "{line}"
    );
    assert!(line.contains("another particled daemon"), "{line}");
    assert!(line.contains("--listen"), "{line}");
    assert!(!stderr(&second).contains('\x1b'), "{:?}", stderr(&second));

    // SIGTERM stops the first cleanly; what it logged on the way is plain text.
    // SAFETY: kill(2) on the pid of a child this test started and has not waited for.
    let sent = unsafe { libc::kill(pid as libc::pid_t, libc::SIGTERM) };
    assert_eq!(sent, 0, "SIGTERM sent");
    let first = first.0.take().expect("not reaped yet");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(first.wait_with_output());
    });
    let ended = rx
        .recv_timeout(DEADLINE)
        .expect("the first daemon stops in time")
        .expect("its output");
    assert!(
        ended.status.success(),
        "{:?}: {}",
        ended.status,
        stderr(&ended)
    );
    let log = stderr(&ended);
    assert!(
        log.contains("INFO") && log.contains("stopping"),
        "it logged: {log:?}"
    );
    assert!(
        !log.contains('\x1b'),
        "ANSI escapes in a piped log: {log:?}"
    );
}

/// An endpoint of a protocol Zenoh does not speak is refused in one line, naming it, without
/// the file and line in Zenoh's source its own error carries.
#[test]
fn an_unknown_endpoint_is_refused_without_zenohs_source_location() {
    let o = finish(daemon_command(
        &["--listen", "foo/bar"],
        &[("RUST_BACKTRACE", "1")],
    ));
    let line = run_error(&o);
    assert!(line.contains("foo"), "{line}");
}
