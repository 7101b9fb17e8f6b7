//! The scripts against the real daemon: `watch.py`, `drag.py`, `penalty_sweep.py` and
//! `python -m particled_client` on the particle-on-line scene; the package's own unit tests
//! (clients/python/tests); and the exact RK4 stability limit the sweep is checked against.

use crate::{
    client_info, expect_success, free_port, num, py, require_python_packages, script, start_daemon,
    temp_dir, text, wait_until_ready,
};
use nalgebra::Complex;
use serde_json::Value;
use std::time::{Duration, Instant};

const FORCE: f64 = 10.0;
const MASS: f64 = 1.0;
/// penalty.kd + air.kd in config/scenes/particle_on_line.toml.
const DAMPING: f64 = 21.0;
/// Relative tolerance on the steady offset against f / k.
const OFFSET_RTOL: f64 = 1e-7;
/// Relative tolerance on the largest stable step against the exact RK4 limit.
const HMAX_RTOL: f64 = 2e-3;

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
    eprintln!("penalty_sweep.py took {:?}", started.elapsed());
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

    // watch.py --packed: the same lines, from P/state/packed through numpy.
    let output = script(
        "watch.py",
        &["--connect", &endpoint, "--seconds", "0.5", "--packed"],
        Duration::from_secs(30),
    );
    expect_success(&output, "watch.py --packed");
    let shown = text(&output.stdout);
    let line = shown
        .lines()
        .find(|l| l.starts_with("tick "))
        .unwrap_or_else(|| panic!("watch.py --packed printed no state lines:\n{shown}"));
    assert!(line.contains(" p0 x=(") && line.contains(") v=("), "{line}");
    assert!(
        !text(&output.stderr).contains("undecodable"),
        "{}",
        text(&output.stderr)
    );

    // watch.py --packed f32: the same, from P/state/packed/f32.
    let output = script(
        "watch.py",
        &[
            "--connect",
            &endpoint,
            "--seconds",
            "0.5",
            "--packed",
            "f32",
        ],
        Duration::from_secs(30),
    );
    expect_success(&output, "watch.py --packed f32");
    let shown = text(&output.stdout);
    let line = shown
        .lines()
        .find(|l| l.starts_with("tick "))
        .unwrap_or_else(|| panic!("watch.py --packed f32 printed no state lines:\n{shown}"));
    assert!(line.contains(" p0 x=(") && line.contains(") v=("), "{line}");
    assert!(
        !text(&output.stderr).contains("undecodable"),
        "{}",
        text(&output.stderr)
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
