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

fn out_path(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("particled-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_particled"))
        .args(args)
        .output()
        .expect("particled runs")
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
