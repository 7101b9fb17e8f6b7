//! The stability-map and penalty runners in quick mode: they write their files, make exactly
//! the progress increments they announce, and their index sections name every method that
//! applies.

use indicatif::ProgressBar;
use particled::bench::{penalty, stability};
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
