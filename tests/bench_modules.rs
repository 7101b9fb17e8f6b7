//! The stability-map, penalty and scale runners in quick mode: they write their files, make
//! exactly the progress increments they announce, and their index sections name every method
//! that applies.

use indicatif::ProgressBar;
use particled::bench::{penalty, scale, stability};
use particled::sim::Method;
use std::path::PathBuf;

/// A fresh directory under the target directory's temp space.
fn out_dir(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn check_files(files: &[PathBuf], expected: &[&str]) {
    for name in expected {
        let file = files
            .iter()
            .find(|f| f.file_name().and_then(|n| n.to_str()) == Some(name))
            .unwrap_or_else(|| panic!("{name} not among {files:?}"));
        let len = std::fs::metadata(file)
            .unwrap_or_else(|e| panic!("{}: {e}", file.display()))
            .len();
        assert!(len > 1000, "{} has only {len} bytes", file.display());
        if name.ends_with(".svg") {
            let text = std::fs::read_to_string(file).unwrap();
            assert!(text.starts_with("<svg") && text.trim_end().ends_with("</svg>"));
        }
    }
}

#[test]
fn stability_maps_in_quick_mode() {
    let out = out_dir("stability");
    let opts = stability::Options { quick: true };
    let progress = ProgressBar::hidden();
    let summary = stability::write(&out, &opts, &progress).unwrap();
    assert_eq!(progress.position(), stability::runs(&opts));
    check_files(
        &summary.files,
        &["stability_oscillator.svg", "stability_decay.svg"],
    );
    for method in Method::ALL.into_iter().filter(|m| !m.is_adaptive()) {
        assert!(
            summary.markdown.contains(&format!("| {method} |")),
            "{method} missing from\n{}",
            summary.markdown
        );
    }
    // The measured real-axis limits sit on theory: RK4 at 2.7853, Euler at 2.
    for (method, c) in [(Method::Rk4, 2.7853), (Method::Euler, 2.0)] {
        let row = summary
            .markdown
            .lines()
            .find(|l| l.starts_with(&format!("| {method} | decay")))
            .unwrap_or_else(|| panic!("no decay row for {method}"));
        let measured: f64 = row.split('|').nth(3).unwrap().trim().parse().unwrap();
        assert!((measured - c).abs() < 1e-2 * c, "{row}");
    }
}

#[test]
fn penalty_report_in_quick_mode() {
    let out = out_dir("penalty");
    let opts = penalty::Options { quick: true };
    let progress = ProgressBar::hidden();
    let summary = penalty::write(&out, &opts, &progress).unwrap();
    assert_eq!(progress.position(), penalty::runs(&opts));
    check_files(&summary.files, &["penalty.md", "penalty.svg"]);
    let report = std::fs::read_to_string(out.join("penalty.md")).unwrap();
    for method in Method::ALL {
        assert!(
            summary.markdown.contains(&format!(" {method} |")),
            "{method}"
        );
        assert!(report.contains(&format!(" {method} |")), "{method}");
    }
    assert!(summary.markdown.contains("penalty.md"));
    // Every case's k is f_max / eps and shows in both.
    for case in penalty::cases(&opts) {
        let k = format!("{:.0e}", case.k());
        assert!(report.contains(&k), "k = {k} missing");
    }
}

#[test]
fn scale_cloths_have_the_sizes_asked() {
    for side in [3, 10, 32, 100, 316] {
        let scene = scale::cloth(side);
        let system = scene.system();
        assert_eq!(system.len(), side * side, "side {side}");
        // Structural: 2 side (side - 1); shear: 2 (side - 1)^2.
        let springs = 2 * side * (side - 1) + 2 * (side - 1) * (side - 1);
        assert_eq!(scale::spring_count(side), springs);
        assert_eq!(system.forces().edges().len(), springs, "side {side}");
        // 0.01 apart along both grid axes.
        let x = &system.particles.x;
        assert!(((x[1] - x[0]).norm() - scale::SPACING).abs() < 1e-12);
        assert!(((x[side] - x[0]).norm() - scale::SPACING).abs() < 1e-12);
    }
    assert_eq!(scale::cloth(100).system().forces().edges().len(), 39_402);
}

#[test]
fn scale_section_on_tiny_cloths() {
    let out = out_dir("scale");
    let opts = scale::Options {
        sides: vec![4, 8],
        realtime_side: 8,
        large_side: Some(6),
        repeat_seconds: 1e-3,
    };
    let progress = ProgressBar::hidden();
    let summary = scale::write(&out, &opts, &progress).unwrap();
    assert_eq!(progress.position(), scale::runs(&opts));
    check_files(&summary.files, &["scale.csv", "scale.svg"]);

    let csv = std::fs::read_to_string(out.join("scale.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some(scale::CSV_HEADER));
    let header: Vec<&str> = scale::CSV_HEADER.split(',').collect();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len() as u64, scale::runs(&opts));
    assert!(rows.iter().all(|r| r.len() == header.len()));
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    // A one-thread row per (integrator, solve, N) of the curve, every one measured.
    for method in Method::ALL {
        let solves: &[&str] = if method.is_implicit() {
            &["newton", "linearized"]
        } else {
            &["-"]
        };
        for solve in solves {
            for side in &opts.sides {
                let n = rows
                    .iter()
                    .filter(|r| r[col("integrator")] == method.name())
                    .filter(|r| r[col("solve")] == *solve && r[col("threads")] == "1")
                    .filter(|r| r[col("particles")] == (side * side).to_string())
                    .inspect(|r| assert_eq!(r[col("status")], "ok", "{r:?}"))
                    .count();
                assert_eq!(n, 1, "{method} {solve} {side}");
            }
        }
        assert!(
            summary.markdown.contains(&format!("| {method} |")),
            "{method} missing from\n{}",
            summary.markdown
        );
    }
    // The counts per step are the methods' own: one derivEval per Euler step, four per RK4
    // step, one per linearized implicit step with one Newton iterate.
    for r in &rows {
        let evals: f64 = r[col("deriv_evals_per_step")].parse().unwrap();
        let newton: f64 = r[col("newton_iters_per_step")].parse().unwrap();
        match (r[col("integrator")], r[col("solve")]) {
            ("euler" | "symplectic_euler", _) => assert_eq!(evals, 1.0),
            ("midpoint", _) => assert_eq!(evals, 2.0),
            ("rk4", _) => assert_eq!(evals, 4.0),
            (_, "linearized") => assert_eq!((evals, newton), (1.0, 1.0)),
            (_, "newton" | "exact") => assert!(newton >= 1.0, "{r:?}"),
            _ => {}
        }
    }
    // On 2 threads a case steps through the ticks of its 1-thread case, to the same bits:
    // the same counts.
    let counts = |r: &Vec<&str>| {
        [
            "warmup_steps",
            "steps_per_repeat",
            "deriv_evals_per_step",
            "cg_iters_per_step",
            "newton_iters_per_step",
            "unconverged_steps",
        ]
        .map(|c| r[col(c)].to_string())
    };
    let mut pairs = 0;
    for r in rows.iter().filter(|r| r[col("threads")] == "2") {
        let serial = rows
            .iter()
            .find(|s| {
                ["integrator", "solve", "side"]
                    .iter()
                    .all(|c| s[col(c)] == r[col(c)])
                    && s[col("threads")] == "1"
            })
            .unwrap();
        assert_eq!(counts(r), counts(serial), "{r:?}");
        pairs += 1;
    }
    // Two implicit methods, three solves (newton, exact, linearized), on the real-time and
    // the large side.
    assert_eq!(pairs, 12);
    // The large side: the implicit methods alone, in the three solves on 1 and 2 threads.
    let large: Vec<&Vec<&str>> = rows.iter().filter(|r| r[col("side")] == "6").collect();
    assert_eq!(large.len(), 12);
    assert!(summary.markdown.contains("The 6 x 6 cloth"));
    assert!(summary.markdown.contains("slope"));
}

/// Full mode: the driver's default run. Slow (tens of seconds), so only on request:
/// `cargo test --release --test bench_modules -- --ignored`.
#[test]
#[ignore]
fn both_runners_in_full_mode() {
    let out = out_dir("full");
    let progress = ProgressBar::hidden();
    let s = stability::write(&out, &stability::Options { quick: false }, &progress).unwrap();
    check_files(
        &s.files,
        &["stability_oscillator.svg", "stability_decay.svg"],
    );
    println!("{}", s.markdown);
    let p = penalty::write(&out, &penalty::Options { quick: false }, &progress).unwrap();
    println!("{}", p.markdown);
    check_files(&p.files, &["penalty.md", "penalty.svg"]);
    let quick_runs = stability::runs(&stability::Options { quick: true });
    assert!(stability::runs(&stability::Options { quick: false }) > quick_runs);
    // The three drifts and three pulls give k from 1e2 to 1e6.
    let report = std::fs::read_to_string(out.join("penalty.md")).unwrap();
    for k in ["1e2", "1e4", "1e6"] {
        assert!(report.contains(&format!(": {k},")), "k = {k}");
    }
}
