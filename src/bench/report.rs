//! The report's text: work_precision.csv, the summary and crossover tables, and index.md.

use super::measure::{Point, Reference};
use super::metrics::{self, Reach};
use super::suite::BenchScene;
use crate::sim::Method;
use std::fmt::Write as _;

/// Error levels of the "fastest to reach" table.
pub const FASTEST_LEVELS: [f64; 3] = [1e-2, 1e-4, 1e-6];
/// Error levels at which particled's best is compared with the peer's best.
pub const RATIO_LEVELS: [f64; 7] = [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8];

/// The CSV header, one column per field of [`Point`] plus the reference's error.
pub const CSV_HEADER: &str = "scene,solver,library,implicit,param,value,final_error,\
series_error,wall_median_s,wall_min_s,wall_max_s,repeats,deriv_evals,cg_iters,blew_up,\
status,reference_final_error,reference_series_error";
/// A scene's results.
pub struct SceneReport {
    pub scene: BenchScene,
    pub reference: Reference,
    pub points: Vec<Point>,
    /// Seconds the scene took, reference included.
    pub seconds: f64,
}

/// A number for the CSV: shortest round-trip form, empty for NaN.
fn num(x: f64) -> String {
    if x.is_nan() {
        String::new()
    } else {
        format!("{x:e}")
    }
}

fn quoted(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\"").replace('\n', " "))
    } else {
        s.to_string()
    }
}

/// work_precision.csv: one row per configured point.
pub fn csv_text(reports: &[SceneReport]) -> String {
    let mut out = String::from(CSV_HEADER);
    out.push('\n');
    for r in reports {
        for p in &r.points {
            let (med, min, max) =
                p.wall
                    .map(|w| (w.median, w.min, w.max))
                    .unwrap_or((f64::NAN, f64::NAN, f64::NAN));
            let _ = writeln!(
                out,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                p.scene,
                p.solver,
                p.library,
                p.implicit,
                p.param,
                num(p.value),
                num(p.final_error),
                num(p.series_error),
                num(med),
                num(min),
                num(max),
                p.repeats,
                p.deriv_evals,
                p.cg_iters,
                p.blew_up,
                quoted(&p.status),
                num(r.reference.error.0),
                num(r.reference.error.1),
            );
        }
    }
    out
}

/// One solver's (final error, median wall time) curve, in sweep order, measured points
/// only.
fn curve(points: &[Point], solver: &str) -> Vec<(f64, f64)> {
    points
        .iter()
        .filter(|p| p.solver == solver && p.is_ok())
        .filter_map(|p| p.wall.map(|w| (p.final_error, w.median)))
        .collect()
}

fn solvers(points: &[Point], keep: impl Fn(&Point) -> bool) -> Vec<&str> {
    let mut out: Vec<&str> = Vec::new();
    for p in points.iter().filter(|p| keep(p)) {
        if !out.contains(&p.solver.as_str()) {
            out.push(&p.solver);
        }
    }
    out
}

/// Whether a point is an integrator's, particled's or a library's: the baseline
/// (`bench::baseline`) is a yardstick for the cost of a step, not a contender, and stays out of
/// the "fastest" and crossover tables (it is in the CSV and the plots).
pub fn is_integrator(p: &Point) -> bool {
    p.library != super::tax::LIBRARY
}

/// The fastest of the solvers `keep` selects at `level`: (solver, reach).
pub fn fastest(
    points: &[Point],
    level: f64,
    keep: impl Fn(&Point) -> bool,
) -> Option<(&str, Reach)> {
    let names = solvers(points, keep);
    let curves: Vec<Vec<(f64, f64)>> = names.iter().map(|n| curve(points, n)).collect();
    metrics::best(curves.iter().map(|c| c.as_slice()), level).map(|(k, r)| (names[k], r))
}

fn time_text(r: Reach) -> String {
    let t = r.cost;
    let s = if t < 1e-3 {
        format!("{:.1} us", t * 1e6)
    } else if t < 1.0 {
        format!("{:.2} ms", t * 1e3)
    } else {
        format!("{t:.2} s")
    };
    if r.upper_bound {
        format!("<= {s}")
    } else {
        s
    }
}

/// Half-decade levels from 1 down to 1e-8, for the crossover search.
fn crossover_levels() -> Vec<f64> {
    (0..=16).map(|k| 10f64.powf(-(k as f64) / 2.0)).collect()
}

/// The crossover between implicit and explicit integrators on one scene, from the data:
/// at each level, which family reaches it faster. Returns the table and a sentence.
pub fn crossover(points: &[Point]) -> (String, String) {
    let mut table =
        String::from("| final error | fastest implicit | fastest explicit | faster family |\n");
    table.push_str("|---|---|---|---|\n");
    // Going from loose to tight: the levels at which each family is faster.
    let mut winners: Vec<(f64, &str)> = Vec::new();
    for level in crossover_levels() {
        let imp = fastest(points, level, |p| p.implicit && is_integrator(p));
        let exp = fastest(points, level, |p| !p.implicit && is_integrator(p));
        let cell = |x: Option<(&str, Reach)>| match x {
            Some((n, r)) => format!("{n} {}", time_text(r)),
            None => "not reached".into(),
        };
        // A bound (`<=`) wins only when it is below the other side's cost; a bound above
        // an interpolated cost, or two bounds, decide nothing.
        let beats = |a: Reach, b: Reach| a.cost < b.cost && !b.upper_bound;
        let winner = match (imp, exp) {
            (Some(i), Some(e)) if beats(i.1, e.1) => "implicit",
            (Some(i), Some(e)) if beats(e.1, i.1) => "explicit",
            (Some(_), Some(_)) => "undecided",
            (Some(_), None) => "implicit",
            (None, Some(_)) => "explicit",
            (None, None) => "neither",
        };
        winners.push((level, winner));
        let _ = writeln!(
            table,
            "| {level:.0e} | {} | {} | {winner} |",
            cell(imp),
            cell(exp)
        );
    }
    let tightest = |who: &str| {
        winners
            .iter()
            .filter(|w| w.1 == who)
            .map(|w| w.0)
            .reduce(f64::min)
    };
    let loosest = |who: &str| winners.iter().find(|w| w.1 == who).map(|w| w.0);
    let implicit: Vec<&str> = Method::ALL
        .iter()
        .filter(|m| m.is_implicit())
        .map(|m| m.name())
        .collect();
    let family = format!("The implicit integrators ({})", implicit.join(", "));
    let why = "They buy stability at large steps, where the explicit methods blow up, not \
               accuracy: implicit Euler's error is first order and it damps the motion, so \
               each further digit costs it ten times the steps; BDF2 is second order, but \
               each of its steps is a Newton solve of several CG iterations, so at the steps \
               an explicit method can take, the explicit method reaches the same error for \
               less time.";
    let explicit_blowups = points.iter().filter(|p| !p.implicit && p.blew_up).count();
    let sentence = match (tightest("implicit"), loosest("explicit")) {
        (None, Some(_)) => format!(
            "{family} are never the faster family at final errors from 1 to 1e-8 (levels \
             marked undecided compare two bounds). {why}"
        ),
        (None, None) => "Neither family is decidedly faster at any level here.".to_string(),
        (Some(imp), None) => format!(
            "Only the implicit integrators are decidedly faster here (down to {imp:.0e}); \
             {explicit_blowups} explicit runs of the sweep blew up."
        ),
        (Some(imp), Some(exp)) if imp > exp => format!(
            "{family} are the faster family at final errors of {imp:.0e} and looser; from \
             {exp:.0e} down an explicit integrator, at a step inside its stability limit, is \
             faster. The crossover is between {imp:.0e} and {exp:.0e}. {why}"
        ),
        (Some(imp), Some(exp)) => format!(
            "The families alternate (implicit faster down to {imp:.0e}, explicit from \
             {exp:.0e}; see the table): no single crossover."
        ),
    };
    (table, sentence)
}

/// Machine, date and commit, for index.md.
fn machine() -> (String, usize, String, String) {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let commit = std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    (cpu, cores, utc_date(secs), commit)
}

/// "YYYY-MM-DD HH:MM UTC" from Unix seconds (days to civil date, proleptic Gregorian).
pub fn utc_date(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02} UTC",
        rem / 3600,
        (rem % 3600) / 60
    )
}

/// The per-scene summary tables (also what the README quotes).
pub fn summary_text(reports: &[SceneReport]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Fastest integrator to reach each final error (cost read off each curve by log-log \
         interpolation between the two measured points around the level; `<=` marks a level \
         already met by the curve's cheapest point, whose time is then an upper bound):\n"
    );
    let _ = writeln!(s, "| scene | 1e-2 | 1e-4 | 1e-6 |");
    let _ = writeln!(s, "|---|---|---|---|");
    for r in reports {
        let cells: Vec<String> = FASTEST_LEVELS
            .iter()
            .map(|&l| match fastest(&r.points, l, is_integrator) {
                Some((n, reach)) => format!("{n} {}", time_text(reach)),
                None => "not reached".into(),
            })
            .collect();
        let _ = writeln!(s, "| {} | {} |", r.scene.name, cells.join(" | "));
    }
    let peers: Vec<&SceneReport> = reports
        .iter()
        .filter(|r| r.points.iter().any(|p| p.library == "ode_solvers"))
        .collect();
    if !peers.is_empty() {
        let _ = writeln!(
            s,
            "\nparticled's best against ode_solvers' best at the same final error \
             (ratio = particled time / ode_solvers time; below 1, particled is faster; `<=` \
             where particled's time is itself a bound, `-` where ode_solvers' is, since its \
             true cost may be anything below it):\n"
        );
        let _ = writeln!(
            s,
            "| scene | {} |",
            RATIO_LEVELS
                .iter()
                .map(|l| format!("{l:.0e}"))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        let _ = writeln!(s, "|---|{}", "---|".repeat(RATIO_LEVELS.len()));
        for r in peers {
            let cells: Vec<String> = RATIO_LEVELS
                .iter()
                .map(|&l| {
                    let ours = fastest(&r.points, l, |p| p.library == "particled");
                    let theirs = fastest(&r.points, l, |p| p.library == "ode_solvers");
                    metrics::ratio_text(metrics::cost_ratio(ours.map(|o| o.1), theirs.map(|t| t.1)))
                })
                .collect();
            let _ = writeln!(s, "| {} | {} |", r.scene.name, cells.join(" | "));
        }
    }
    s
}

/// Seconds the report's parts took, for index.md.
pub struct Seconds {
    pub work_precision: f64,
    pub scale: f64,
    pub total: f64,
}

pub fn index_text(
    command_line: &str,
    repeats: usize,
    reports: &[SceneReport],
    sections: &[&str],
    seconds: Seconds,
) -> String {
    let (cpu, cores, date, commit) = machine();
    let mut s = String::from("# Speed against error\n\n");
    let _ = writeln!(s, "- command: `{}`", command_line);
    let _ = writeln!(s, "- machine: {cpu}, {cores} cores available");
    let _ = writeln!(s, "- date: {date}; commit: {commit}");
    if reports.is_empty() {
        // `--scale`: the scale section alone, which says how it times.
        let _ = writeln!(s, "- ran in {:.1} s\n", seconds.total);
        for section in sections.iter().filter(|m| !m.trim().is_empty()) {
            let _ = writeln!(s, "{section}\n");
        }
        return s;
    }
    let _ = writeln!(
        s,
        "- timing: one warm-up run (which also checks for blow-up and measures the error), \
         then the median of {} timed runs (min and max in the CSV); wall time covers the \
         stepping alone, not building the system",
        repeats
    );
    let _ = writeln!(
        s,
        "- error: RMS over free particles of |x_i(T) - x_ref_i(T)| at the final time; the \
         time-series error is the RMS of that over the sample times (CSV)"
    );
    let _ = writeln!(
        s,
        "- ran in {:.1} s (work-precision), {:.1} s (scale), {:.1} s in all\n",
        seconds.work_precision, seconds.scale, seconds.total
    );
    let _ = writeln!(s, "## Summary\n\n{}", summary_text(reports));
    let _ = writeln!(s, "## References\n");
    let _ = writeln!(
        s,
        "| scene | reference | checked against | est. final error | est. series error | \
         reference time | scene time |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in reports {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.1e} | {:.1e} | {:.1} s | {:.1} s |",
            r.scene.name,
            r.reference.method,
            r.reference.check,
            r.reference.error.0,
            r.reference.error.1,
            r.reference.wall,
            r.seconds
        );
    }
    let _ = writeln!(s);
    for r in reports {
        let _ = writeln!(s, "## {}\n", r.scene.name);
        let _ = writeln!(
            s,
            "{} ({} particles, T = {} s). Reference: {}.\n",
            r.scene.scene.description,
            r.scene.scene.system().len(),
            r.scene.duration,
            r.scene.note
        );
        let _ = writeln!(
            s,
            "![work-precision {0}](work_precision_{0}.svg)\n",
            r.scene.name
        );
        let ok = r.points.iter().filter(|p| p.is_ok()).count();
        let blown = r.points.iter().filter(|p| p.blew_up).count();
        let failed = r
            .points
            .iter()
            .filter(|p| p.status.starts_with("failed"))
            .count();
        let skipped = r
            .points
            .iter()
            .filter(|p| p.status.starts_with("skipped"))
            .count();
        let _ = writeln!(
            s,
            "{} points: {ok} measured, {blown} blew up, {failed} failed, {skipped} skipped.\n",
            r.points.len()
        );
        let _ = writeln!(s, "| final error | fastest | time |");
        let _ = writeln!(s, "|---|---|---|");
        for level in FASTEST_LEVELS {
            match fastest(&r.points, level, is_integrator) {
                Some((n, reach)) => {
                    let _ = writeln!(s, "| {level:.0e} | {n} | {} |", time_text(reach));
                }
                None => {
                    let _ = writeln!(s, "| {level:.0e} | not reached | |");
                }
            }
        }
        let _ = writeln!(s);
        if r.points.iter().any(|p| p.library == "ode_solvers") {
            let _ = writeln!(
                s,
                "| final error | particled best | ode_solvers best | ratio |\n|---|---|---|---|"
            );
            for level in RATIO_LEVELS {
                let ours = fastest(&r.points, level, |p| p.library == "particled");
                let theirs = fastest(&r.points, level, |p| p.library == "ode_solvers");
                let cell = |x: Option<(&str, Reach)>| match x {
                    Some((n, reach)) => format!("{n} {}", time_text(reach)),
                    None => "not reached".into(),
                };
                let ratio = metrics::ratio_text(metrics::cost_ratio(
                    ours.map(|o| o.1),
                    theirs.map(|t| t.1),
                ));
                let _ = writeln!(
                    s,
                    "| {level:.0e} | {} | {} | {ratio} |",
                    cell(ours),
                    cell(theirs)
                );
            }
            let _ = writeln!(s);
        }
        if r.scene.stiff {
            let (table, sentence) = crossover(&r.points);
            let _ = writeln!(s, "Implicit against explicit:\n\n{table}\n{sentence}\n");
        }
    }
    for section in sections.iter().filter(|m| !m.trim().is_empty()) {
        let _ = writeln!(s, "{section}\n");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_date_of_known_instants() {
        assert_eq!(utc_date(0), "1970-01-01 00:00 UTC");
        // 2000-02-29 12:34 UTC: a leap day in a century year divisible by 400.
        assert_eq!(utc_date(951_827_640), "2000-02-29 12:34 UTC");
    }

    #[test]
    fn csv_quotes_fields_with_commas() {
        assert_eq!(quoted("ok"), "ok");
        assert_eq!(quoted("failed: a, b"), "\"failed: a, b\"");
        assert_eq!(num(f64::NAN), "");
        assert_eq!(num(0.001), "1e-3");
    }
}
