//! The scale section's text: scale.csv, the fitted log-log slopes of step cost against N, and
//! the index section's tables.

use super::{Case, Options, Solve, Timing};
use crate::sim::Method;
use std::fmt::Write as _;

/// scale.csv's header: one row per timed case.
pub const CSV_HEADER: &str = "integrator,solve,threads,side,particles,springs,h,\
warmup_steps,steps_per_repeat,repeats,ns_per_step_median,ns_per_step_min,ns_per_step_max,\
ns_per_particle_step,steps_per_second,deriv_evals_per_step,cg_iters_per_step,\
newton_iters_per_step,unconverged_steps,status";

/// A number for the CSV, empty for NaN.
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

/// scale.csv: one row per case, in the order timed.
pub fn csv_text(timings: &[Timing]) -> String {
    let mut out = String::from(CSV_HEADER);
    out.push('\n');
    for t in timings {
        let c = &t.case;
        let (med, min, max) = t
            .per_step
            .map(|s| (s.median * 1e9, s.min * 1e9, s.max * 1e9))
            .unwrap_or((f64::NAN, f64::NAN, f64::NAN));
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            c.method,
            c.solve.map(Solve::name).unwrap_or("-"),
            c.threads,
            c.side,
            c.particles(),
            t.springs,
            num(c.h()),
            t.warmup_steps,
            t.steps_per_repeat,
            t.repeats,
            num(med),
            num(min),
            num(max),
            num(t.ns_per_particle_step().unwrap_or(f64::NAN)),
            num(t.steps_per_second().unwrap_or(f64::NAN)),
            num(t.deriv_evals),
            num(t.cg_iters),
            num(t.newton_iters),
            t.unconverged,
            quoted(&t.status),
        );
    }
    out
}

/// The least-squares slope of ln y against ln x over the points with positive finite
/// coordinates: the exponent p of y ~ x^p. None with fewer than two distinct x.
pub fn slope(points: &[(f64, f64)]) -> Option<f64> {
    let logs: Vec<(f64, f64)> = points
        .iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite() && *x > 0.0 && *y > 0.0)
        .map(|(x, y)| (x.ln(), y.ln()))
        .collect();
    let n = logs.len() as f64;
    let mx = logs.iter().map(|p| p.0).sum::<f64>() / n;
    let my = logs.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = logs.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = logs.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (logs.len() >= 2 && sxx > 0.0).then(|| sxy / sxx)
}

/// Whether a timing is on the cost-against-N curve: one thread, and the sides of the curve.
fn on_curve(t: &Timing, opts: &Options) -> bool {
    t.case.threads == 1 && opts.sides.contains(&t.case.side)
}

/// The curves: (name, [(particles, ns per step)]) in `Method::ALL` order, the linearized
/// implicit ones after their Newton ones. Measured points only.
pub fn curves(timings: &[Timing], opts: &Options) -> Vec<(String, Vec<(f64, f64)>)> {
    let mut out: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for t in timings.iter().filter(|t| on_curve(t, opts)) {
        let name = t.case.curve();
        let Some(ns) = t.ns_per_step() else { continue };
        let point = (t.case.particles() as f64, ns);
        match out.iter_mut().find(|c| c.0 == name) {
            Some(c) => c.1.push(point),
            None => out.push((name, vec![point])),
        }
    }
    out
}

/// Each curve's fitted slope of ln(ns per step) against ln N (1: cost linear in N).
pub fn slopes(timings: &[Timing], opts: &Options) -> Vec<(String, Option<f64>)> {
    curves(timings, opts)
        .into_iter()
        .map(|(name, points)| (name, slope(&points)))
        .collect()
}

fn find(timings: &[Timing], case: Case) -> Option<&Timing> {
    timings.iter().find(|t| t.case == case)
}

fn cell(x: Option<f64>, digits: usize) -> String {
    x.map(|v| format!("{v:.digits$}"))
        .unwrap_or_else(|| "-".into())
}

/// A timing's spread as "median (min - max)" in the unit `scale` converts seconds to.
fn spread_cell(t: &Timing, scale: f64, digits: usize) -> String {
    match t.per_step {
        Some(s) => format!(
            "{:.d$} ({:.d$} - {:.d$})",
            s.median * scale,
            s.min * scale,
            s.max * scale,
            d = digits
        ),
        None => t.status.clone(),
    }
}

fn h_text(method: Method) -> &'static str {
    if method.is_implicit() {
        "1/60"
    } else if method.is_adaptive() {
        "1e-3"
    } else {
        "1e-4"
    }
}

/// The rows of a steps-per-second table on the `side` cloth: every case of that side.
fn steps_table(s: &mut String, timings: &[Timing], side: usize, rk4: Option<f64>) {
    let _ = writeln!(
        s,
        "| integrator | solve | threads | h (s) | ms per step, median (min - max) | steps/s | \
         rk4 steps | derivEvals/step | CG iters/step | Newton iters/step | unconverged |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|");
    for t in timings.iter().filter(|t| t.case.side == side) {
        let c = &t.case;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} of {} |",
            c.method,
            c.solve.map(Solve::name).unwrap_or("-"),
            c.threads,
            h_text(c.method),
            spread_cell(t, 1e3, 3),
            cell(t.steps_per_second(), 1),
            cell(rk4.zip(t.ns_per_step()).map(|(r, ns)| ns / r), 1),
            cell(Some(t.deriv_evals).filter(|v| v.is_finite()), 2),
            cell(Some(t.cg_iters).filter(|v| v.is_finite()), 1),
            cell(Some(t.newton_iters).filter(|v| v.is_finite()), 2),
            t.unconverged,
            t.steps_per_repeat * t.repeats as u64,
        );
    }
}

/// The index section: the ns per particle-step table with each curve's slope, and the
/// steps per second of the 100 x 100 (and, full mode, the 320 x 320) cloth.
pub fn markdown(timings: &[Timing], opts: &Options) -> String {
    let mut s = String::from("## Scale\n\n");
    let sides = &opts.sides;
    let _ = writeln!(
        s,
        "config/scenes/cloth.toml resized to side x side particles 0.01 apart (structural and \
         shear springs, two corners pinned). Explicit methods at h = 1e-4, dopri5 at h = 1e-3 \
         (rtol 1e-6), implicit ones at h = 1/60, Newton to the default tolerance (`newton`), \
         Newton with the exact curvature (`exact`, `integrator.newton_curvature = \"exact\"`) \
         and one linear solve (`linearized`, `newton_max_iter = 1`). Each case: a warm-up, \
         then the median of {} repeats of consecutive steps, each repeat lasting about {} s \
         (at least one step); min and max, and every count, in scale.csv.\n",
        super::REPEATS,
        opts.repeat_seconds
    );
    let _ = writeln!(s, "![scale](scale.svg)\n");
    let _ = writeln!(
        s,
        "ns per particle-step (median), one thread, and the least-squares slope of \
         ln(ns per step) against ln N (1.0: cost linear in N):\n"
    );
    let header: Vec<String> = sides
        .iter()
        .map(|n| format!("{n} x {n} ({})", n * n))
        .collect();
    let _ = writeln!(s, "| integrator | h (s) | {} | slope |", header.join(" | "));
    let _ = writeln!(s, "|---|---|{}---|", "---|".repeat(sides.len()));
    let slopes = slopes(timings, opts);
    for (name, slope) in &slopes {
        let mut method = None;
        let cells: Vec<String> = sides
            .iter()
            .map(|&side| {
                let t = timings
                    .iter()
                    .find(|t| on_curve(t, opts) && t.case.side == side && &t.case.curve() == name);
                method = method.or(t.map(|t| t.case.method));
                match t {
                    Some(t) => match t.ns_per_particle_step() {
                        Some(ns) => format!("{ns:.0}"),
                        None => t.status.clone(),
                    },
                    None => "-".into(),
                }
            })
            .collect();
        let _ = writeln!(
            s,
            "| {name} | {} | {} | {} |",
            method.map(h_text).unwrap_or("-"),
            cells.join(" | "),
            cell(*slope, 2)
        );
    }
    let rk4 = |side| {
        find(
            timings,
            Case {
                method: Method::Rk4,
                side,
                solve: None,
                threads: 1,
            },
        )
        .and_then(Timing::ns_per_step)
    };
    let _ = writeln!(
        s,
        "\nThe {0} x {0} cloth: steps per second of every integrator at its step (explicit \
         ones at their small h, so their steps per second are not real-time figures), and \
         each step's cost in particled RK4 steps of the same cloth:\n",
        opts.realtime_side
    );
    steps_table(&mut s, timings, opts.realtime_side, rk4(opts.realtime_side));
    if let Some(large) = opts.large_side {
        let _ = writeln!(
            s,
            "\nThe {0} x {0} cloth ({1} particles) stepped implicitly at h = 1/60:\n",
            large,
            large * large
        );
        steps_table(&mut s, timings, large, None);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slope_of_exact_power_laws_is_their_exponent() {
        for p in [0.5, 1.0, 1.3, 2.0] {
            let points: Vec<(f64, f64)> = [1e2, 1e3, 1e4, 1e5]
                .iter()
                .map(|&n: &f64| (n, 7.0 * n.powf(p)))
                .collect();
            let s = slope(&points).unwrap();
            assert!((s - p).abs() < 1e-12, "{s} for {p}");
        }
        assert_eq!(slope(&[(10.0, 1.0)]), None);
        // Non-positive points are left out.
        let s = slope(&[(10.0, 10.0), (100.0, 100.0), (1000.0, 0.0)]).unwrap();
        assert!((s - 1.0).abs() < 1e-12);
    }
}
