//! The Python clients end as the `particled` CLI ends: its connection defaults and exit
//! statuses (0 ok, 1 unreachable, 2 usage or an error reply), the daemon's error code in one
//! `error: <code>: ...` line, and death by SIGINT on Ctrl-C.

use crate::common::python;
use crate::{
    cli, client_info, expect_success, free_port, num, py, require_python_packages, root, script,
    start_daemon, temp_dir, text, wait_until_ready,
};
use particled::client::{Client, ClientError, ConnectArgs};
use particled::protocol::{Code, ControlCmd, Error, Event, ForceCmd, Snapshot};
use serde_json::Value;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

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

/// A client of the daemon of the test's own, on a runtime of its own, for looking at the
/// daemon directly.
struct Observer {
    runtime: tokio::runtime::Runtime,
    client: Client,
}

impl Observer {
    fn connect(endpoint: &str) -> Observer {
        let runtime = tokio::runtime::Runtime::new().expect("a runtime");
        let args = ConnectArgs {
            connect: vec![endpoint.to_string()],
            ..ConnectArgs::default()
        };
        let client = runtime
            .block_on(Client::connect(&args))
            .expect("the observer connects");
        Observer { runtime, client }
    }

    fn control(&self, cmd: ControlCmd) -> Event {
        self.runtime
            .block_on(self.client.control(&cmd))
            .unwrap_or_else(|e| panic!("{cmd:?}: {e}"))
    }

    /// Asks for snapshots until `done` answers something; fails after `limit`.
    fn until<T>(
        &self,
        what: &str,
        limit: Duration,
        mut done: impl FnMut(&Snapshot) -> Option<T>,
    ) -> T {
        let start = Instant::now();
        loop {
            let snapshot = self
                .runtime
                .block_on(self.client.snapshot())
                .expect("a snapshot");
            if let Some(out) = done(&snapshot) {
                return out;
            }
            assert!(start.elapsed() < limit, "not within {limit:?}: {what}");
            std::thread::sleep(Duration::from_millis(20));
        }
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
    // In the middle of the move: the daemon has had an update of the target, which the
    // script sends only from inside its loop.
    let observer = Observer::connect(&endpoint);
    let mut targets = Vec::new();
    observer.until("the target moved", limit, |snapshot| {
        let target = snapshot.forces.iter().find_map(|f| match f {
            ForceCmd::Drag { id, target, .. } if id == "wave" => Some(*target),
            _ => None,
        })?;
        if !targets.contains(&target) {
            targets.push(target);
        }
        (targets.len() >= 2).then_some(())
    });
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

    // The CLI interrupted while it waits for a reply: the daemon, paused, steps again only
    // once the CLI's run_until has reached it.
    let paused = observer.control(ControlCmd::Pause {});
    let mut command = Command::new(env!("CARGO_BIN_EXE_particled"));
    command
        .args(["ctl", "run-until", "1e6", "--timeout", "600"])
        .args(connection);
    let mut waiting = Background::spawn(command, dir.join("cli.log"));
    observer.until("the run_until reached the daemon", limit, |snapshot| {
        (snapshot.tick > paused.tick).then_some(())
    });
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
