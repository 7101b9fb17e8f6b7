//! `particled bench --quick`: the report's files exist and hold what they say.

use particled::bench::{suite, CSV_HEADER};
use std::process::Command;

fn field<'a>(header: &[&str], row: &[&'a str], name: &str) -> &'a str {
    let k = header.iter().position(|h| *h == name).unwrap();
    row[k]
}

/// Splits a CSV line at commas outside double quotes.
fn split(line: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let (mut start, mut quoted) = (0, false);
    for (i, c) in line.char_indices() {
        match c {
            '"' => quoted = !quoted,
            ',' if !quoted => {
                out.push(&line[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    out.push(&line[start..]);
    out
}

#[test]
fn quick_report_writes_every_file_with_one_row_per_point() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let status = Command::new(env!("CARGO_BIN_EXE_particled"))
        .args(["bench", "--quick", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());

    let scenes = suite::suite(true);
    for s in &scenes {
        let svg = std::fs::read_to_string(out.join(format!("work_precision_{}.svg", s.name)))
            .unwrap_or_else(|e| panic!("{}: {e}", s.name));
        assert!(svg.trim_start().starts_with("<svg"), "{}", s.name);
        assert!(svg.trim_end().ends_with("</svg>"), "{}", s.name);
    }
    let index = std::fs::read_to_string(out.join("index.md")).unwrap();
    assert!(index.contains("particled bench --quick --out"));
    assert!(index.contains("cores"));
    // The scale section is part of every run.
    assert!(index.contains("## Scale"));
    let svg = std::fs::read_to_string(out.join("scale.svg")).unwrap();
    assert!(svg.trim_start().starts_with("<svg"));
    let scale_csv = std::fs::read_to_string(out.join("scale.csv")).unwrap();
    assert_eq!(
        scale_csv.lines().count() as u64,
        1 + particled::bench::scale::runs(&particled::bench::scale::Options::new(true))
    );

    let csv = std::fs::read_to_string(out.join("work_precision.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some(CSV_HEADER));
    let header: Vec<&str> = CSV_HEADER.split(',').collect();
    let rows: Vec<Vec<&str>> = lines.map(split).collect();
    assert!(rows.iter().all(|r| r.len() == header.len()));
    let configured: usize = scenes.iter().map(|s| s.points()).sum();
    assert_eq!(rows.len(), configured);
    for s in &scenes {
        let n = rows
            .iter()
            .filter(|r| field(&header, r, "scene") == s.name)
            .count();
        assert_eq!(n, s.points(), "{}", s.name);
    }

    // The oscillator against its closed form: rk4's final error falls with dt, by about
    // 2^4 per halving once h w is small (w = 10) and while it is far above rounding.
    let rk4: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| field(&header, r, "scene") == "oscillator")
        .filter(|r| field(&header, r, "solver") == "rk4")
        .filter(|r| field(&header, r, "status") == "ok")
        .map(|r| {
            (
                field(&header, r, "value").parse().unwrap(),
                field(&header, r, "final_error").parse().unwrap(),
            )
        })
        .collect();
    assert!(rk4.len() >= 4, "{rk4:?}");
    for pair in rk4.windows(2) {
        let ((dt0, e0), (dt1, e1)) = (pair[0], pair[1]);
        assert!(dt1 < dt0 && e1 < e0, "{rk4:?}");
        if dt0 * 10.0 <= 0.25 && e0 > 1e-10 {
            let ratio = e0 / e1;
            assert!(
                ratio > 8.0 && ratio < 32.0,
                "rk4 error ratio {ratio} in {rk4:?}"
            );
        }
    }
}

/// The penalty against the constraint, from the quick penalty run: the table's claim holds
/// (the penalty needs a step below 1/60 at eps = 1e-4, f_max = 100; the constraint holds
/// the line at 1/60 under the same pull); the bead keeps the pendulum's period; the rod
/// chain keeps its links better than the spring chain.
#[test]
fn quick_penalty_report_sets_the_constraint_beside_the_penalty() {
    use particled::bench::penalty::{self, Bound};
    use particled::sim::Method;
    let opts = penalty::Options { quick: true };
    let measured = penalty::measure(&opts, &indicatif::ProgressBar::hidden()).unwrap();
    let h = 1.0 / 60.0;
    match measured.largest_step(1e-4, 100.0, Method::Rk4) {
        Some(Bound::At(step)) => assert!(step < h, "rk4 holds at {step} s"),
        other => panic!("rk4 at eps 1e-4, f_max 100: {other:?}"),
    }
    for method in [Method::Rk4, Method::SymplecticEuler, Method::Xpbd] {
        let run = measured.line_run(method, h, 100.0).unwrap();
        println!("{method}: {run:?}");
        assert!(!run.failed, "{method}: {run:?}");
        assert!(run.max_drift < 1e-6, "{method}: {run:?}");
        assert_eq!(run.work.steps, 60.0, "{method}");
    }
    // The bead on its wire at 60 Hz: the pendulum's period, and rk4's energy held.
    for method in [Method::Rk4, Method::SymplecticEuler, Method::Xpbd] {
        let bead = measured
            .bead_runs
            .iter()
            .find(|r| r.method == method)
            .unwrap();
        println!("bead {method}: {bead:?}");
        assert!(bead.periods >= 10, "{method}: {bead:?}");
        assert!(bead.period_error.abs() < 0.005, "{method}: {bead:?}");
    }
    let rk4 = measured
        .bead_runs
        .iter()
        .find(|r| r.method == Method::Rk4)
        .unwrap();
    assert!(rk4.energy_drift < 1e-3, "{rk4:?}");
    // The rods (dopri5 as the scene ships) hold their length better than the ks = 1e6
    // springs do at any of their settings that hold.
    use penalty::chain::Links;
    let rods = measured
        .chain_runs
        .iter()
        .find(|r| r.links == Links::Rods && r.method == Method::Dopri5)
        .unwrap();
    assert!(!rods.failed, "{rods:?}");
    let springs: Vec<_> = measured
        .chain_runs
        .iter()
        .filter(|r| r.links == Links::Springs)
        .collect();
    assert!(springs.iter().any(|r| !r.failed), "{springs:?}");
    for spring in &springs {
        println!("rods {:.2e} m, {spring:?}", rods.link_error);
        assert!(
            spring.failed || rods.link_error < spring.link_error,
            "rods {rods:?} against {spring:?}"
        );
    }
    let dir = tempfile::tempdir().unwrap();
    penalty::write_measured(dir.path(), &measured).unwrap();
    let text = std::fs::read_to_string(dir.path().join("penalty.md")).unwrap();
    assert!(text.contains("## The constraint instead of the penalty"));
    assert!(text.contains("## A bead on a circular wire"));
    assert!(text.contains("## A chain of rods against a chain of stiff springs"));
    assert!(text.contains("At eps = 1e-4 m and f_max = 100 N the penalty needs k = 1e6 N/m"));
}

/// `--penalty-only` writes the penalty report and nothing else.
#[test]
fn penalty_only_writes_the_penalty_report_alone() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let status = Command::new(env!("CARGO_BIN_EXE_particled"))
        .args(["bench", "--quick", "--penalty-only", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["penalty.md", "penalty.svg"]);
    let text = std::fs::read_to_string(out.join("penalty.md")).unwrap();
    assert!(text.contains("| eps, f_max: k | penalty rk4: h, us |"));
}
