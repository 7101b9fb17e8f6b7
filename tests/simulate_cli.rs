//! `particled simulate` writes the trajectory the library computes, as CSV or JSON lines.

use particled::headless::load_scene;
use particled::sim::Method;
use std::path::{Path, PathBuf};
use std::process::Command;

fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/scenes")
        .join(format!("{name}.toml"))
}

fn hard_scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/hard")
        .join(format!("{name}.toml"))
}

fn out_path(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("particled-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn run(args: &[&str]) -> std::process::Output {
    run_with(args, &[])
}

/// Runs `particled <args>` with `env` added to the environment, and without the
/// backtrace switches of the environment the tests run in, unless `env` sets them.
fn run_with(args: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_particled"));
    command
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .env_remove("PARTICLED_BACKTRACE");
    for (key, value) in env {
        command.env(key, value);
    }
    command.output().expect("particled runs")
}

/// The one line an error ends with: `error: ...`, alone on stderr, with nothing on stdout
/// (unless `stdout_too`, for a run that wrote a summary first).
fn error_line(o: &std::process::Output, stdout_too: bool) -> String {
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(1),
        "stdout {stdout:?}, stderr {stderr:?}"
    );
    assert_eq!(stderr.lines().count(), 1, "one line on stderr: {stderr:?}");
    assert!(stderr.starts_with("error: "), "{stderr:?}");
    assert!(
        stdout_too || stdout.is_empty(),
        "nothing on stdout: {stdout:?}"
    );
    assert!(!stdout.contains("error"), "no error on stdout: {stdout:?}");
    stderr
}

#[test]
fn csv_trajectory_matches_the_library_bit_for_bit() {
    let out = out_path("bouncing.csv");
    let scene = scene_path("bouncing");
    let o = run(&[
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--integrator",
        "rk4",
        "--dt",
        "0.002",
        "--steps",
        "250",
        "--every",
        "50",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary = String::from_utf8(o.stdout).unwrap();
    assert!(summary.contains("250 steps"), "{summary}");
    assert!(summary.contains("derivative evaluations 1000"), "{summary}");

    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("tick,t,particle,x,y,z,vx,vy,vz"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|c| c.parse().unwrap()).collect())
        .collect();
    // Ticks 0, 50, ..., 250 for each of 3 particles.
    assert_eq!(rows.len(), 6 * 3);

    let mut sim = load_scene(&scene)
        .unwrap()
        .build_with(Some(Method::Rk4), Some(0.002));
    for _ in 0..250 {
        sim.step().unwrap();
    }
    let last = &rows[rows.len() - 3..];
    for (i, row) in last.iter().enumerate() {
        assert_eq!(row[0], 250.0);
        assert_eq!(row[2], i as f64);
        let (x, v) = (sim.x()[i], sim.v()[i]);
        assert_eq!(&row[3..], &[x.x, x.y, x.z, v.x, v.y, v.z], "particle {i}");
    }
}

#[test]
fn jsonl_trajectory_has_one_state_per_sample() {
    let out = out_path("chain.jsonl");
    let scene = scene_path("chain");
    let o = run(&[
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--duration",
        "0.5",
        "--every",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    let states: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // dt = 0.005: 100 steps, samples at 0, 10, ..., 100.
    assert_eq!(states.len(), 11);
    assert_eq!(states[10]["tick"], 100);
    assert_eq!(states[10]["x"].as_array().unwrap().len(), 20);
    // The pinned top of the chain never moves.
    assert_eq!(states[10]["x"][0], serde_json::json!([0.0, 0.0, 0.0]));
}

#[test]
fn bad_arguments_are_refused_with_a_reason() {
    let out = out_path("never.csv");
    let scene = scene_path("oscillator");
    let o = run(&[
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--dt=-1",
        "--steps",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--dt must be in"));
    // A negative value after a space reaches dt's range too, not clap's "unexpected
    // argument '-1'"; so do the other numeric flags'.
    for (flag, value, reason) in [
        ("--dt", "-1", "--dt must be in (0, 1] s, got -1"),
        ("--dt", "-1e-3", "--dt must be in (0, 1] s, got -0.001"),
        (
            "--duration",
            "-2",
            "--duration must be a non-negative number of seconds, got -2",
        ),
        (
            "--guard-factor",
            "-1",
            "--guard-factor must be a non-negative number, got -1",
        ),
    ] {
        let mut args = vec!["simulate", "--scene", scene.to_str().unwrap(), flag, value];
        if flag != "--duration" {
            args.extend(["--steps", "3"]);
        }
        args.extend(["--out", out.to_str().unwrap()]);
        let o = run(&args);
        let line = error_line(&o, false);
        assert_eq!(
            line.trim_end(),
            format!("error: {reason}"),
            "{flag} {value}"
        );
    }
    let o = run(&[
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--steps",
        "-3",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("invalid value '-3' for '--steps"), "{err}");
    assert!(!std::path::Path::new(&out).exists(), "nothing was written");
    let o = run(&[
        "simulate",
        "--scene",
        "/nonexistent/scene.toml",
        "--steps",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/scene.toml: cannot read"));
    let o = run(&[
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--integrator",
        "leapfrog",
        "--steps",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown integrator 'leapfrog'"));
}

/// Every value of a CSV trajectory (header skipped), parsed; "NaN" and "inf" parse too.
fn csv_values(text: &str) -> Vec<f64> {
    text.lines()
        .skip(1)
        .flat_map(|l| l.split(','))
        .map(|c| c.parse::<f64>().unwrap_or_else(|e| panic!("{c:?}: {e}")))
        .collect()
}

/// The exploding run: midpoint on the stiff chain (ks = 1e6, m = 0.01, fastest mode near
/// 2e4 rad/s) at its dt of 0.1 s, h w ~ 2000 past midpoint's limit. Unguarded, this wrote
/// values growing past 1e160 and then NaN, and exited 0.
fn exploding_run(out: &Path, extra: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let scene = hard_scene_path("stiff_chain");
    let mut args = vec![
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--integrator",
        "midpoint",
        "--steps",
        "200",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    run_with(&args, env)
}

#[test]
fn exploding_run_stops_at_the_blowup_with_exit_1_and_only_finite_numbers_written() {
    let out = out_path("exploding.csv");
    // RUST_BACKTRACE=1 in the user's shell changes nothing: the reason is one line.
    let o = exploding_run(&out, &[], &[("RUST_BACKTRACE", "1")]);
    let summary = String::from_utf8_lossy(&o.stdout);
    println!("{summary}");
    // The guard's reason, as its Display gives it, on stderr with exit 1, and that nothing
    // was written after it; the summary of what was kept on stdout.
    let reason = error_line(&o, true);
    assert!(
        reason.starts_with("error: step 1 blew up: energy"),
        "{reason}"
    );
    assert!(
        reason.trim_end().ends_with("; stopped before writing it"),
        "{reason}"
    );
    assert!(!summary.contains("blew up"), "{summary}");
    let text = std::fs::read_to_string(&out).unwrap();
    let values = csv_values(&text);
    assert!(!values.is_empty());
    assert!(
        values.iter().all(|v| v.is_finite()),
        "a non-finite value was written"
    );
    // Midpoint's first step from rest already puts 200 J into a chain whose energy scale is
    // about 2 J: the guard stops it at step 1, and only the start (tick 0) is written.
    let rows = text.lines().count() - 1;
    assert_eq!(rows % 20, 0);
    let samples = rows / 20;
    assert!((1..20).contains(&samples), "{samples} samples");
    assert!(
        summary.contains(&format!("{} steps", samples - 1)),
        "{summary}"
    );
    // The summary's energies are those of the kept states: finite.
    let end = summary
        .lines()
        .find(|l| l.starts_with("energy "))
        .expect("an energy line");
    assert!(!end.contains("NaN") && !end.contains("inf"), "{end}");
}

#[test]
fn exploding_run_with_the_energy_check_off_stops_at_the_first_non_finite_state() {
    let out = out_path("exploding.jsonl");
    let o = exploding_run(&out, &["--guard-factor", "0"], &[]);
    let reason = error_line(&o, true);
    assert!(
        reason.contains("blew up: non-finite state at tick"),
        "{reason}"
    );
    let text = std::fs::read_to_string(&out).unwrap();
    let mut samples = 0;
    let mut largest: f64 = 0.0;
    for line in text.lines() {
        let state: serde_json::Value = serde_json::from_str(line).unwrap();
        for key in ["x", "v"] {
            for p in state[key].as_array().unwrap() {
                for c in p.as_array().unwrap() {
                    // serde_json writes a non-finite f64 as null.
                    let c = c.as_f64().unwrap_or_else(|| panic!("{key}: {c}"));
                    assert!(c.is_finite(), "{key}: {c}");
                    largest = largest.max(c.abs());
                }
            }
        }
        samples += 1;
    }
    println!("{samples} samples, largest |value| {largest:.3e}");
    // With only the non-finite check, the run goes on through huge (finite) states.
    assert!(largest > 1e30, "largest |value| {largest:e}");
}

#[test]
fn stable_run_is_guarded_and_exits_0() {
    // The chain (ks = 1e4, fastest mode near 894 rad/s) with midpoint at 5e-4 s (h w = 0.45,
    // damped enough by the springs' kd) under the default guard: 2 s, no alarm.
    let out = out_path("chain_stable.csv");
    let scene = scene_path("chain");
    let o = run(&[
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--integrator",
        "midpoint",
        "--dt",
        "0.0005",
        "--steps",
        "4000",
        "--every",
        "100",
        "--out",
        out.to_str().unwrap(),
    ]);
    let summary = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{summary}");
    assert!(
        summary.contains("4000 steps to t = 2.000000 s"),
        "{summary}"
    );
    assert!(!summary.contains("blew up"), "{summary}");
    let values = csv_values(&std::fs::read_to_string(&out).unwrap());
    assert_eq!(values.len(), 41 * 20 * 9);
    assert!(values.iter().all(|v| v.is_finite()));
}

/// A failed command ends with one line on stderr and nothing on stdout, even when the
/// user's shell has RUST_BACKTRACE=1 (anyhow would print its backtrace); the backtrace comes
/// only when asked for with --backtrace or PARTICLED_BACKTRACE=1, after the same line.
#[test]
fn errors_are_one_line_and_backtraces_come_only_when_asked_for() {
    let out = out_path("never3.csv");
    let args = [
        "simulate",
        "--scene",
        "/nonexistent/scene.toml",
        "--steps",
        "3",
        "--out",
        out.to_str().unwrap(),
    ];
    let plain = error_line(&run_with(&args, &[]), false);
    assert!(
        plain.contains("/nonexistent/scene.toml: cannot read"),
        "{plain}"
    );
    for env in [
        &[("RUST_BACKTRACE", "1")][..],
        &[("RUST_BACKTRACE", "full"), ("RUST_LIB_BACKTRACE", "1")],
    ] {
        assert_eq!(error_line(&run_with(&args, env), false), plain, "{env:?}");
    }
    let with_flag: Vec<&str> = args.iter().copied().chain(["--backtrace"]).collect();
    for (args, env) in [
        (&with_flag[..], &[][..]),
        (&args[..], &[("PARTICLED_BACKTRACE", "1")][..]),
    ] {
        let o = run_with(args, env);
        assert_eq!(o.status.code(), Some(1));
        let stderr = String::from_utf8_lossy(&o.stderr);
        let mut lines = stderr.lines();
        assert_eq!(lines.next(), Some(plain.trim_end()), "{stderr}");
        assert!(lines.count() > 1, "a backtrace follows: {stderr}");
    }
}

#[test]
fn bad_guard_factor_is_refused() {
    let out = out_path("never2.csv");
    let scene = scene_path("oscillator");
    let o = run(&[
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--steps",
        "3",
        "--guard-factor=-1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--guard-factor must be"));
}

/// The run that used to stop at its first step ("Newton's method did not converge"): the
/// stiff chain at h = 0.1 for 2 s, with both implicit integrators at their defaults. Every
/// step is taken (exit 0, 20 steps), the summary counts Newton's work and the steps it
/// marked, and every number written is finite.
#[test]
fn implicit_runs_of_the_stiff_chain_at_h_0_1_take_every_step_and_count_marked_ones() {
    for method in ["implicit_euler", "bdf2"] {
        let out = out_path(&format!("stiff_chain_{method}.csv"));
        let scene = hard_scene_path("stiff_chain");
        let o = run(&[
            "simulate",
            "--scene",
            scene.to_str().unwrap(),
            "--integrator",
            method,
            "--dt",
            "0.1",
            "--duration",
            "2",
            "--out",
            out.to_str().unwrap(),
        ]);
        let summary = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{method}: {summary}");
        assert!(summary.contains("20 steps to t = 2.000000 s"), "{summary}");
        assert!(summary.contains("steps marked unconverged"), "{summary}");
        let values = csv_values(&std::fs::read_to_string(&out).unwrap());
        assert_eq!(values.len(), 21 * 20 * 9);
        assert!(values.iter().all(|v| v.is_finite()));
        println!("{method}:\n{summary}");
    }
}

/// The rod chain at its 60 Hz: rk4, which its `run.cannot_hold` names, is run after a
/// warning on stderr, and blows up near t = 2.3 s (exit 1); symplectic Euler, which the
/// projection after the step holds there, runs its 5 s without a warning (exit 0), its
/// summary giving the links' largest error after the steps, within 1e-9 m. (Before the
/// guard stopped counting the constraint forces' work, symplectic Euler went to 2e6 J
/// and exited 0.)
#[test]
fn the_rod_chain_warns_of_an_integrator_that_cannot_hold_it() {
    let scene = scene_path("rod_chain");
    let simulate = |method: &str| {
        let out = out_path(&format!("rod_chain_{method}.csv"));
        let o = run(&[
            "simulate",
            "--scene",
            scene.to_str().unwrap(),
            "--integrator",
            method,
            "--duration",
            "5",
            "--every",
            "100",
            "--out",
            out.to_str().unwrap(),
        ]);
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
        println!("{method}:\n{stderr}{stdout}");
        (o.status.code(), stdout, stderr)
    };
    let (code, summary, warning) = simulate("rk4");
    assert_eq!(code, Some(1), "{summary}");
    assert!(
        warning.starts_with("warning: rod_chain: rk4 cannot hold this scene at dt = 0.01666"),
        "{warning}"
    );
    assert!(warning.contains("whips round"), "{warning}");
    // The blow-up is an error: its line follows the warning on stderr, not the summary.
    assert!(warning.contains("\nerror: step 138 blew up"), "{warning}");
    assert!(!summary.contains("blew up"), "{summary}");
    let (code, summary, warning) = simulate("symplectic_euler");
    assert_eq!(code, Some(0), "{summary}");
    assert!(warning.is_empty(), "{warning}");
    let largest: f64 = summary
        .lines()
        .find_map(|l| l.strip_prefix("constraints: largest |C| "))
        .and_then(|l| l.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("a constraints line in {summary}"));
    assert!(largest < 1e-9, "{largest:e}");
}
