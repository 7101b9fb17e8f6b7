//! The constrained particle-on-line beside the penalty table: the same particle under the
//! same steady pull f_max, held to its line by Witkin's constraint force
//! (config/scenes/particle_on_line_constrained.toml) or by a hard XPBD constraint
//! (config/scenes/particle_on_line_xpbd.toml with `rail.alpha = 0`), at display rates.
//! The line is tilted to [`TILT`] and the pull is perpendicular to it: along an axis the
//! constraint force cancels the pull's component exactly in floating point, and the drift
//! would be exactly zero, which says nothing about the integrator.
//!
//! What the penalty buys with k = f_max / eps and a small step, the constraint gets at
//! h = 1/60: its drift off the line is the integrator's error on a constraint direction with
//! no stiff mode, whatever eps, and so the same runs answer every row with the same f_max.

use super::cost::{self, PerSecond, Wall, Work};
use super::experiment::{Bound, Case, Experiment, Row, DISPLAY_STEPS};
use crate::sim::params::Value;
use crate::sim::{Method, Scene, Simulation, Vec3};
use anyhow::Context;
use std::fmt::Write as _;

const WITKIN: &str = include_str!("../../../config/scenes/particle_on_line_constrained.toml");
const XPBD: &str = include_str!("../../../config/scenes/particle_on_line_xpbd.toml");

/// The integrators run on the constrained line: Witkin's force under the explicit and an
/// implicit integrator, and XPBD.
pub const LINE_METHODS: [Method; 5] = [
    Method::Rk4,
    Method::SymplecticEuler,
    Method::Midpoint,
    Method::ImplicitEuler,
    Method::Xpbd,
];

/// The line's direction (normalized by the scene).
pub const TILT: [f64; 3] = [1.0, 2.0, -0.5];

/// The scene's line along the x axis, as shipped.
const AXIS: &str = "direction = [1.0, 0.0, 0.0]";

/// The ones beside the penalty in the comparison table.
const SIDE_BY_SIDE: [Method; 3] = [Method::Rk4, Method::SymplecticEuler, Method::Xpbd];

/// One simulated second of the constrained line at one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineRun {
    pub method: Method,
    pub h: f64,
    pub f_max: f64,
    /// Largest distance from the line after any step (m).
    pub max_drift: f64,
    /// Distance from the line at the end (m).
    pub final_drift: f64,
    /// A step failed or the state went non-finite.
    pub failed: bool,
    /// Steps whose constraint solve fell short.
    pub degraded: u64,
    pub work: PerSecond,
    pub wall: Option<Wall>,
}

/// The two constrained scenes, parsed once.
pub struct Line {
    witkin: Scene,
    xpbd: Scene,
    /// XPBD's substeps, as the scene ships them.
    pub substeps: u32,
    /// The line's unit direction.
    direction: Vec3,
    /// The pull's unit direction, perpendicular to the line.
    across: Vec3,
}

impl Line {
    pub fn new() -> anyhow::Result<Self> {
        let tilt = format!("direction = [{}, {}, {}]", TILT[0], TILT[1], TILT[2]);
        let tilted = |text: &str, file: &str| {
            anyhow::ensure!(text.contains(AXIS), "{file} no longer has `{AXIS}`");
            Ok(Scene::parse(&text.replace(AXIS, &tilt), file)?)
        };
        let witkin = tilted(WITKIN, "particle_on_line_constrained.toml")?;
        let xpbd = tilted(XPBD, "particle_on_line_xpbd.toml")?;
        let substeps = xpbd.build().settings.substeps;
        let direction = Vec3::from(TILT).normalize();
        let across = (Vec3::y() - direction * direction.y).normalize();
        Ok(Line {
            witkin,
            xpbd,
            substeps,
            direction,
            across,
        })
    }

    /// The scene for `method` at step h, pulled by f across the line (XPBD's rail made
    /// hard).
    pub fn simulation(&self, method: Method, h: f64, f: f64) -> anyhow::Result<Simulation> {
        let pull = self.across * f;
        let mut values = vec![(
            "pull.force".to_string(),
            Value::Vec3([pull.x, pull.y, pull.z]),
        )];
        let sim = if method == Method::Xpbd {
            values.push(("rail.alpha".to_string(), Value::Float(0.0)));
            self.xpbd.build_with(None, Some(h))
        } else {
            self.witkin.build_with(Some(method), Some(h))
        };
        let mut sim = sim;
        sim.set_params(&values)
            .context("setting the constrained line's parameters")?;
        Ok(sim)
    }

    /// One simulated second at step h, then its wall time over `repeats` runs.
    pub fn second(
        &self,
        method: Method,
        h: f64,
        f: f64,
        repeats: usize,
    ) -> anyhow::Result<LineRun> {
        let mut sim = self.simulation(method, h, f)?;
        let steps = (1.0 / h - 1e-9).ceil() as u64;
        let mut work = Work::default();
        let (mut max_drift, mut final_drift, mut failed) = (0.0f64, 0.0, false);
        for _ in 0..steps {
            match sim.step() {
                Ok(report) => work.add(&report),
                Err(_) => {
                    failed = true;
                    break;
                }
            }
            let x = sim.x()[0];
            final_drift = (x - self.direction * self.direction.dot(&x)).norm();
            if !final_drift.is_finite() {
                failed = true;
                break;
            }
            max_drift = max_drift.max(final_drift);
        }
        let seconds = steps as f64 * h;
        let wall = if failed {
            None
        } else {
            Some(cost::wall_time(
                || self.simulation(method, h, f),
                steps,
                seconds,
                repeats,
            )?)
        };
        Ok(LineRun {
            method,
            h,
            f_max: f,
            max_drift,
            final_drift,
            failed,
            degraded: work.degraded,
            work: work.per_second(seconds),
            wall,
        })
    }
}

/// The pulls of the cases, each once, in order.
pub fn pulls(cases: &[Case]) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    for c in cases {
        if !out.contains(&c.f_max) {
            out.push(c.f_max);
        }
    }
    out
}

/// Progress increments of [`measure`].
pub fn runs(cases: &[Case]) -> u64 {
    (pulls(cases).len() * LINE_METHODS.len() * DISPLAY_STEPS.len()) as u64
}

/// Every method of [`LINE_METHODS`] at every display step under every pull of `cases`.
pub fn measure(
    cases: &[Case],
    repeats: usize,
    mut tick: impl FnMut(&str),
) -> anyhow::Result<(Line, Vec<LineRun>)> {
    let line = Line::new()?;
    let mut out = Vec::new();
    for f in pulls(cases) {
        for method in LINE_METHODS {
            for &(h, label) in &DISPLAY_STEPS {
                tick(&format!(
                    "constrained line f_max = {f} {method} h = {label}"
                ));
                out.push(line.second(method, h, f, repeats)?);
            }
        }
    }
    Ok((line, out))
}

/// The run of `method` at step h under pull f, if measured.
pub fn find(runs: &[LineRun], method: Method, h: f64, f: f64) -> Option<&LineRun> {
    runs.iter()
        .find(|r| r.method == method && r.h == h && r.f_max == f)
}

fn column(method: Method) -> usize {
    Method::ALL
        .iter()
        .position(|&m| m == method)
        .expect("a method of Method::ALL")
}

fn label(h: f64) -> &'static str {
    DISPLAY_STEPS
        .iter()
        .find(|&&(s, _)| s == h)
        .map_or("?", |&(_, l)| l)
}

fn drift_cell(run: &LineRun) -> String {
    if run.failed {
        "fails".to_string()
    } else {
        format!("{:.1e}", run.max_drift)
    }
}

fn us(wall: Option<Wall>) -> String {
    wall.map_or("-".to_string(), |w| format!("{:.1}", w.median * 1e6))
}

/// The penalty's largest step and its cost for one case and method, as a cell.
fn penalty_cell(rows: &[Row], method: Method) -> String {
    let row = &rows[column(method)];
    match (row.bound, row.wall) {
        (Some(b @ (Bound::At(h) | Bound::AtLeast(h))), Some((med, _, _))) => {
            let op = if matches!(b, Bound::AtLeast(_)) {
                ">= "
            } else {
                ""
            };
            format!("{op}{h:.2e} s, {:.1} us", med * 1e6)
        }
        (Some(Bound::Below(h)), _) => format!("< {h:.1e} s"),
        _ => "-".to_string(),
    }
}

/// What the penalty does at 1/60 for one case and method, in words.
fn penalty_at_display(rows: &[Row], method: Method) -> &'static str {
    let d = rows[column(method)].display[0];
    if d.guard_fired || d.step_failed {
        "blows up"
    } else if !d.holds {
        "drifts off"
    } else {
        "holds"
    }
}

/// The generated summary: the hardest case's penalty against the constraint.
fn summary(exp: &Experiment, table: &[(Case, Vec<Row>)], line: &Line, runs: &[LineRun]) -> String {
    let Some((case, rows)) = table.iter().max_by(|a, b| {
        a.0.k()
            .total_cmp(&b.0.k())
            .then(a.0.f_max.total_cmp(&b.0.f_max))
    }) else {
        return String::new();
    };
    let (h60, _) = DISPLAY_STEPS[0];
    let mut s = String::new();
    let bound = |m: Method| match rows[column(m)].bound {
        Some(Bound::At(h)) => format!("a step below {h:.2e} s"),
        Some(Bound::AtLeast(h)) => format!("no step limit up to {h} s"),
        Some(Bound::Below(h)) => format!("a step below even {h:.1e} s"),
        None => "an adaptive step".to_string(),
    };
    let cost = |m: Method| {
        let row = &rows[column(m)];
        match (row.cost, row.wall) {
            (Some(c), Some((med, _, _))) => {
                format!(
                    "{} steps and {:.1} us a simulated second",
                    c.steps,
                    med * 1e6
                )
            }
            _ => "no step that holds".to_string(),
        }
    };
    let _ = write!(
        s,
        "At eps = {:.0e} m and f_max = {} N the penalty needs k = {:.0e} N/m (w = {:.0} rad/s) \
         and, with rk4, {} ({}; symplectic Euler: {}, {}); at h = 1/60 rk4 {} and symplectic \
         Euler {}. ",
        case.eps,
        case.f_max,
        case.k(),
        exp.rate(case.k()),
        bound(Method::Rk4),
        cost(Method::Rk4),
        bound(Method::SymplecticEuler),
        cost(Method::SymplecticEuler),
        penalty_at_display(rows, Method::Rk4),
        penalty_at_display(rows, Method::SymplecticEuler),
    );
    let run = |m: Method| find(runs, m, h60, case.f_max);
    if let (Some(rk4), Some(se), Some(xpbd)) = (
        run(Method::Rk4),
        run(Method::SymplecticEuler),
        run(Method::Xpbd),
    ) {
        let _ = write!(
            s,
            "The constraint holds the particle within {:.1e} m of its line at h = 1/60 with rk4, \
             for {:.0} steps, {:.0} derivative evaluations, {:.0} constraint CG iteration{} \
             and {} us a simulated second (within {:.1e} m with symplectic Euler, for {} us), and \
             XPBD ({} substeps, alpha = 0) within {:.1e} m for {} us: ",
            rk4.max_drift,
            rk4.work.steps,
            rk4.work.deriv_evals,
            rk4.work.constraint_iters,
            if rk4.work.constraint_iters == 1.0 {
                ""
            } else {
                "s"
            },
            us(rk4.wall),
            se.max_drift,
            us(se.wall),
            line.substeps,
            xpbd.max_drift,
            us(xpbd.wall),
        );
        let ratio = |c: &LineRun| {
            let pen = rows[column(Method::Rk4)].wall.map(|w| w.0);
            match (pen, c.wall) {
                (Some(p), Some(w)) if w.median > 0.0 => format!("{:.1}", p / w.median),
                _ => "-".to_string(),
            }
        };
        let _ = write!(
            s,
            "{:.0e} times less drift than the penalty's eps, at {} times less wall time than \
             the penalty's rk4 at its largest step.",
            case.eps / rk4.max_drift.max(f64::MIN_POSITIVE),
            ratio(rk4)
        );
    }
    s
}

/// The section of penalty.md: the generated summary, the side-by-side table, the runs.
pub(super) fn markdown(
    exp: &Experiment,
    table: &[(Case, Vec<Row>)],
    line: &Line,
    runs: &[LineRun],
    repeats: usize,
) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## The constraint instead of the penalty\n");
    let _ = writeln!(s, "{}\n", summary(exp, table, line, runs));
    let _ = writeln!(
        s,
        "Scenes: config/scenes/particle_on_line_constrained.toml (Witkin's constraint force, \
         drift feedback ks and kd as shipped) and config/scenes/particle_on_line_xpbd.toml \
         with rail.alpha = 0 (hard, {} substeps as shipped), both with the line tilted to \
         direction {TILT:?} (along an axis the constraint force cancels the pull exactly and \
         the drift is exactly 0), a steady pull f_max perpendicular to it from rest on the \
         line, one simulated second. Drift: the largest distance from the line \
         after any step, in metres. The constraint's drift does not depend on eps, so rows \
         with the same f_max share their runs. Penalty columns: the largest step that holds \
         (from the table above) and the median wall time of a simulated second at it.\n",
        line.substeps
    );
    let _ = write!(
        s,
        "| eps, f_max: k | penalty rk4: h, us | penalty symplectic_euler: h, us |"
    );
    for m in SIDE_BY_SIDE {
        for &(_, l) in &DISPLAY_STEPS {
            let _ = write!(s, " {m} {l}: drift (m), us |");
        }
    }
    let _ = write!(s, "\n|---|---|---|");
    for _ in 0..SIDE_BY_SIDE.len() * DISPLAY_STEPS.len() {
        s.push_str("---|");
    }
    s.push('\n');
    for (case, rows) in table {
        let _ = write!(
            s,
            "| {:.0e}, {}: {:.0e} | {} | {} |",
            case.eps,
            case.f_max,
            case.k(),
            penalty_cell(rows, Method::Rk4),
            penalty_cell(rows, Method::SymplecticEuler)
        );
        for m in SIDE_BY_SIDE {
            for &(h, _) in &DISPLAY_STEPS {
                let cell = find(runs, m, h, case.f_max).map_or("-".to_string(), |r| {
                    format!("{}, {}", drift_cell(r), us(r.wall))
                });
                let _ = write!(s, " {cell} |");
            }
        }
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "\n### The constrained runs\n\nPer simulated second: steps / derivative evaluations / \
         constraint CG iterations (/ Newton's CG iterations for implicit_euler) / wall time, \
         the median of {repeats} runs (min-max) in us, on this machine. XPBD evaluates the \
         applied forces once a substep and solves no CG: it projects.\n"
    );
    let _ = writeln!(
        s,
        "| f_max (N) | integrator | h | largest drift (m) | drift at the end (m) | cost |\n\
         |---|---|---|---|---|---|"
    );
    for r in runs {
        let cost = match r.wall {
            Some(w) => cost::show(r.work, w),
            None => "fails".to_string(),
        };
        let degraded = if r.degraded > 0 {
            format!(" ({} steps degraded)", r.degraded)
        } else {
            String::new()
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.1e} | {cost}{degraded} |",
            r.f_max,
            r.method,
            label(r.h),
            drift_cell(r),
            r.final_drift
        );
    }
    s
}
