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
