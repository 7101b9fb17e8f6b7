//! The penalty experiment's text: penalty.md and its section of index.md.

use super::experiment::{Bound, Case, Experiment, Row, DISPLAY_STEPS, DRIFT_BOUND, H_CAP, REPEATS};
use crate::bench::measure::GUARD_FACTOR;
use crate::sim::Method;
use std::fmt::Write as _;

const EXPLANATION: &str = "\
To hold a particle within eps of its line against a pull f_max, a penalty force needs \
k >= f_max / eps: really big k. The constraint direction then oscillates at \
w = sqrt(k / m), and every explicit integrator is stable only below a constant over w \
(2 for symplectic Euler, about 2.8 for RK4 on a lightly damped mode), or, for explicit Euler, \
only as long as the mode's damping outweighs its growth, h < about (kd + air) / k, a margin \
that shrinks like 1 / k (midpoint's shrinks too): really small h. \
Ten times less drift or ten times more pull is ten times k, and so a step sqrt(10) times \
smaller and a second sqrt(10) times dearer. An implicit integrator can escape, because it \
damps the fast mode instead of resolving it; what it loses is the oscillation itself (the \
settling it reports is not the underdamped ringing of the exact motion).";

/// The methods that held at the cap for every case, as a sentence from the data.
fn at_cap(table: &[(Case, Vec<Row>)]) -> String {
    let held: Vec<&str> = Method::ALL
        .iter()
        .enumerate()
        .filter(|(i, _)| {
            !table.is_empty()
                && table.iter().all(|(_, rows)| {
                    matches!(rows.get(*i).and_then(|r| r.bound), Some(Bound::AtLeast(_)))
                })
        })
        .map(|(_, m)| m.name())
        .collect();
    if held.is_empty() {
        format!("No integrator held at the largest step tried ({H_CAP} s) for every k here.")
    } else {
        format!(
            "Here {} held at the largest step tried, {H_CAP} s, for every k.",
            held.join(" and ")
        )
    }
}

fn header(s: &mut String, first: &str) {
    let _ = write!(s, "| {first} |");
    for method in Method::ALL {
        let _ = write!(s, " {method} |");
    }
    let _ = write!(s, "\n|---|");
    for _ in Method::ALL {
        let _ = write!(s, "---|");
    }
    s.push('\n');
}

fn h_table(s: &mut String, exp: &Experiment, table: &[(Case, Vec<Row>)]) {
    header(s, "eps (m), f_max (N): k (N/m), w (rad/s)");
    for (case, rows) in table {
        let k = case.k();
        let w = exp.rate(k);
        let _ = write!(s, "| {:.0e}, {}: {k:.0e}, {w:.0} |", case.eps, case.f_max);
        for row in rows {
            let cell = match row.bound {
                Some(b) => b.show(w),
                None => "adaptive".to_string(),
            };
            let _ = write!(s, " {cell} |");
        }
        s.push('\n');
    }
}

/// penalty.md: the explanation, the step and cost tables, the display-rate runs.
pub(super) fn report(exp: &Experiment, table: &[(Case, Vec<Row>)]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Penalty versus step size: particle-on-line\n");
    let _ = writeln!(s, "{EXPLANATION} {}\n", at_cap(table));
    let _ = writeln!(
        s,
        "Scene: config/scenes/particle_on_line.toml (m = {} kg, penalty damping and air drag \
         as shipped), penalty.k = f_max / eps, a steady pull f_max along y from rest on the \
         line. A step holds when one second of simulated time never trips the blow-up guard \
         (energy factor {GUARD_FACTOR}), no step fails, and |y| stays within {DRIFT_BOUND} \
         f_max / k. The largest step that holds comes from a bisection on log h between \
         1e-3 / w and {H_CAP} s. dopri5 and dop853 are adaptive: their h is only the output \
         interval, so their cost is given at h = 1/60 with their default tolerances.\n",
        exp.mass
    );
    let _ = writeln!(s, "## Largest step that holds, h (s) and (h w)\n");
    h_table(&mut s, exp, table);
    let _ = writeln!(
        s,
        "\n## Cost of one simulated second at that step\n\nSteps / derivative evaluations \
         (/ CG iterations for implicit methods) / wall time, the median of {REPEATS} runs \
         (min-max) in us, on this machine.\n"
    );
    header(&mut s, "eps, f_max");
    for (case, rows) in table {
        let _ = write!(s, "| {:.0e}, {} |", case.eps, case.f_max);
        for row in rows {
            let cell = match (row.cost, row.wall, row.cost_step) {
                (Some(c), Some((med, lo, hi)), Some(_)) => {
                    let cg = if c.cg_iters > 0 {
                        format!(" / {}", c.cg_iters)
                    } else {
                        String::new()
                    };
                    format!(
                        "{} / {}{cg} / {:.1} ({:.1}-{:.1})",
                        c.steps,
                        c.deriv_evals,
                        med * 1e6,
                        lo * 1e6,
                        hi * 1e6
                    )
                }
                _ => "no step holds".to_string(),
            };
            let _ = write!(s, " {cell} |");
        }
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "\n## At display rates\n\nLargest |y| over one second, and |y| at its end, in units \
         of eps = f_max / k; \"blows up\" when the guard fires or a step fails, \"drifts\" \
         when |y| passes {DRIFT_BOUND} eps.\n"
    );
    header(&mut s, "eps, f_max, h");
    for (case, rows) in table {
        for (i, &(_, label)) in DISPLAY_STEPS.iter().enumerate() {
            let _ = write!(s, "| {:.0e}, {}, {label} |", case.eps, case.f_max);
            for row in rows {
                let d = row.display[i];
                let cell = if d.guard_fired || d.step_failed {
                    "blows up".to_string()
                } else if !d.holds {
                    format!("drifts ({:.2e})", d.max_drift / case.eps)
                } else {
                    format!(
                        "{:.3} / {:.3}",
                        d.max_drift / case.eps,
                        d.final_drift / case.eps
                    )
                };
                let _ = write!(s, " {cell} |");
            }
            s.push('\n');
        }
    }
    let _ = writeln!(
        s,
        "\nPlot: [penalty.svg](penalty.svg): the largest step that holds against k, log-log, \
         with the lines h = 2 / w and h = 2.8284 / w (the undamped limits of symplectic Euler \
         and RK4; the penalty mode is lightly damped)."
    );
    s
}

/// The penalty section of index.md.
pub(super) fn index_section(exp: &Experiment, table: &[(Case, Vec<Row>)]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## Penalty versus step size\n");
    let _ = writeln!(
        s,
        "Particle-on-line held within eps of its line against a pull f_max needs \
         k = f_max / eps. The table gives each integrator's largest step that holds one \
         second (no blow-up, |y| within {DRIFT_BOUND} f_max / k), and h w in brackets. \
         Explicit methods need h ~ 1 / w. {} Costs, display-rate runs and the full \
         explanation: [penalty.md](penalty.md); plot: [penalty.svg](penalty.svg).\n",
        at_cap(table)
    );
    h_table(&mut s, exp, table);
    s
}
