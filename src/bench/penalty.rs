//! The penalty experiment on particle-on-line: the stiffness a drift bound needs, the step
//! that stiffness allows each integrator, and what one simulated second then costs.
//!
//! A particle of mass m rests on the x axis, held there by the scene's penalty force
//! [0, -k y] (config/scenes/particle_on_line.toml, with its penalty damping kd and air drag),
//! and is pulled off it by a steady force f_max along y. It settles at y = f_max / k, so to
//! drift at most eps it needs k = f_max / eps; the constraint direction then oscillates at
//! w = sqrt(k / m) and explicit integrators need h below a constant over w.
//!
//! A step h **holds** when a run of one second (ceil(1/h) steps) never trips the blow-up guard
//! (energy factor [`GUARD_FACTOR`]), has no failed step, and keeps |y| within
//! [`DRIFT_BOUND`] f_max / k throughout. The exact motion from rest peaks below 2 f_max / k;
//! the bound is loose so that it tells a stable step from an unstable one, not an accurate
//! one from a coarse one (the display-rate table shows the drift actually held).
//! The largest h that holds comes from a bisection on log h between 1e-3 / w and [`H_CAP`].

use crate::sim::guard::Guard;
use crate::sim::params::Value;
use crate::sim::{Method, Scene, SceneError, Simulation};
use anyhow::Context;
use indicatif::ProgressBar;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the driver asks for.
pub struct Options {
    /// Fewer cases and a coarser bisection, for a run of a few seconds.
    pub quick: bool,
}

/// The files written and the section for the index.
pub struct Summary {
    pub files: Vec<PathBuf>,
    pub markdown: String,
}

/// The scene the experiment runs, as shipped.
const SCENE: &str = include_str!("../../config/scenes/particle_on_line.toml");

/// Allowed |y| over the run, in multiples of f_max / k: loose on purpose, so that it
/// catches a particle torn off its line, not the overshoot of a stable but coarse step.
pub const DRIFT_BOUND: f64 = 10.0;
pub use super::measure::GUARD_FACTOR;
/// The largest step tried (s); a method that holds there is reported as "at least" it.
pub const H_CAP: f64 = 0.5;
/// Wall-time repeats per cost figure (the median is reported).
const REPEATS: usize = 5;
/// The display rates at which every method is also run.
const DISPLAY_STEPS: [(f64, &str); 2] = [(1.0 / 60.0, "1/60"), (1.0 / 30.0, "1/30")];

/// One point of the experiment: an allowed drift and a pull.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Case {
    /// Allowed drift off the line (m).
    pub eps: f64,
    /// The steady pull (N).
    pub f_max: f64,
}

impl Case {
    /// The stiffness that holds the drift to eps against the pull.
    pub fn k(self) -> f64 {
        self.f_max / self.eps
    }
}

/// Whether the penalty and the air keep their damping.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Damping {
    /// The scene's penalty damping and air drag.
    Scene,
    /// Both set to zero: a pure oscillation at w.
    Undamped,
}

/// One second of simulated time at one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Second {
    pub holds: bool,
    pub guard_fired: bool,
    pub step_failed: bool,
    /// Largest |y| over the run (m).
    pub max_drift: f64,
    /// |y| at the end (m).
    pub final_drift: f64,
    pub steps: u64,
    pub deriv_evals: u64,
    pub substeps: u64,
    pub cg_iters: u64,
}

/// What a bisection found for the largest step that holds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bound {
    At(f64),
    /// Not even the smallest step tried holds.
    Below(f64),
    /// The cap holds.
    AtLeast(f64),
}

impl Bound {
    /// The step to measure the cost at, if one holds.
    pub fn step(self) -> Option<f64> {
        match self {
            Bound::At(h) | Bound::AtLeast(h) => Some(h),
            Bound::Below(_) => None,
        }
    }

    fn show(self, w: f64) -> String {
        match self {
            Bound::At(h) => format!("{h:.3e} ({:.3})", h * w),
            Bound::AtLeast(h) => format!(">= {h} ({:.0})", h * w),
            Bound::Below(h) => format!("< {h:.1e}"),
        }
    }
}

/// The scene, parsed once.
pub struct Experiment {
    scene: Scene,
    /// The particle's mass (kg).
    pub mass: f64,
}

impl Experiment {
    pub fn new() -> Result<Self, SceneError> {
        let scene = Scene::parse(SCENE, "particle_on_line.toml")?;
        let mass = scene.system().particles.mass[0];
        Ok(Experiment { scene, mass })
    }

    /// w = sqrt(k / m).
    pub fn rate(&self, k: f64) -> f64 {
        (k / self.mass).sqrt()
    }

    /// The scene with penalty stiffness k, pull f along y, and step h.
    pub fn simulation(
        &self,
        method: Method,
        h: f64,
        k: f64,
        f: f64,
        damping: Damping,
    ) -> anyhow::Result<Simulation> {
        let mut sim = self.scene.build_with(Some(method), Some(h));
        let mut values = vec![
            ("penalty.k".to_string(), Value::Float(k)),
            ("pull.force".to_string(), Value::Vec3([0.0, f, 0.0])),
        ];
        if damping == Damping::Undamped {
            values.push(("penalty.kd".to_string(), Value::Float(0.0)));
            values.push(("air.kd".to_string(), Value::Float(0.0)));
        }
        sim.set_params(&values)
            .context("setting particle_on_line's parameters")?;
        Ok(sim)
    }

    /// Runs one second at step h with the guard watching.
    pub fn second(
        &self,
        method: Method,
        h: f64,
        k: f64,
        f: f64,
        damping: Damping,
    ) -> anyhow::Result<Second> {
        let mut sim = self.simulation(method, h, k, f, damping)?;
        let mut guard = Guard::new(&sim, GUARD_FACTOR);
        let steps = (1.0 / h - 1e-9).ceil() as u64;
        let mut out = Second {
            holds: false,
            guard_fired: false,
            step_failed: false,
            max_drift: 0.0,
            final_drift: 0.0,
            steps: 0,
            deriv_evals: 0,
            substeps: 0,
            cg_iters: 0,
        };
        let bound = DRIFT_BOUND * f / k;
        for _ in 0..steps {
            match sim.step() {
                Ok(report) => {
                    out.steps += 1;
                    out.deriv_evals += u64::from(report.deriv_evals);
                    out.substeps += u64::from(report.substeps);
                    out.cg_iters += u64::from(report.cg_iters);
                }
                Err(_) => {
                    out.step_failed = true;
                    return Ok(out);
                }
            }
            if guard.check(&sim, h).is_err() {
                out.guard_fired = true;
                return Ok(out);
            }
            let y = sim.x()[0].y.abs();
            out.final_drift = y;
            out.max_drift = out.max_drift.max(y);
            if y.is_nan() || y > bound {
                return Ok(out);
            }
        }
        out.holds = true;
        Ok(out)
    }

    /// The largest step that holds for one second, to a relative width `rel`.
    pub fn largest_step(
        &self,
        method: Method,
        k: f64,
        f: f64,
        damping: Damping,
        rel: f64,
    ) -> anyhow::Result<Bound> {
        let holds = |h: f64| self.second(method, h, k, f, damping).map(|s| s.holds);
        let (mut lo, mut hi) = (1e-3 / self.rate(k), H_CAP);
        if holds(hi)? {
            return Ok(Bound::AtLeast(hi));
        }
        if !holds(lo)? {
            return Ok(Bound::Below(lo));
        }
        while hi / lo > 1.0 + rel {
            let mid = (lo * hi).sqrt();
            if holds(mid)? {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(Bound::At(lo))
    }

    /// Wall time of one simulated second at step h, without the guard: the median and the
    /// extremes of [`REPEATS`] runs after one warm-up, in seconds.
    pub fn wall_time(
        &self,
        method: Method,
        h: f64,
        k: f64,
        f: f64,
    ) -> anyhow::Result<(f64, f64, f64)> {
        let steps = (1.0 / h - 1e-9).ceil() as u64;
        let mut times = Vec::with_capacity(REPEATS);
        for repeat in 0..=REPEATS {
            let mut sim = self.simulation(method, h, k, f, Damping::Scene)?;
            let start = Instant::now();
            for _ in 0..steps {
                sim.step()
                    .context("a step that held under the guard failed")?;
            }
            let elapsed = start.elapsed().as_secs_f64();
            if repeat > 0 {
                times.push(elapsed);
            }
        }
        times.sort_by(f64::total_cmp);
        Ok((times[times.len() / 2], times[0], times[times.len() - 1]))
    }
}

/// The cases run: every pair of drift and pull.
pub fn cases(opts: &Options) -> Vec<Case> {
    let (eps, pulls): (&[f64], &[f64]) = if opts.quick {
        (&[1e-2, 1e-3], &[1.0, 10.0])
    } else {
        (&[1e-2, 1e-3, 1e-4], &[1.0, 10.0, 100.0])
    };
    eps.iter()
        .flat_map(|&eps| pulls.iter().map(move |&f_max| Case { eps, f_max }))
        .collect()
}

/// Progress increments [`write`] makes: one per case and method.
pub fn runs(opts: &Options) -> u64 {
    (cases(opts).len() * Method::ALL.len()) as u64
}

/// Everything measured for one case and method.
struct Row {
    /// None for adaptive methods, whose h is only the output interval.
    bound: Option<Bound>,
    /// The step the cost was measured at.
    cost_step: Option<f64>,
    cost: Option<Second>,
    wall: Option<(f64, f64, f64)>,
    display: Vec<Second>,
}

/// Writes `penalty.md` and `penalty.svg` into `out` and returns the index section.
pub fn write(out: &Path, opts: &Options, progress: &ProgressBar) -> anyhow::Result<Summary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let exp = Experiment::new()?;
    let rel = if opts.quick { 1e-2 } else { 1e-3 };
    let cases = cases(opts);
    let mut table = Vec::new();
    for &case in &cases {
        let (k, f) = (case.k(), case.f_max);
        let mut rows = Vec::new();
        for method in Method::ALL {
            progress.set_message(format!("penalty k = {k:.0e} {method}"));
            let bound = if method.is_adaptive() {
                None
            } else {
                Some(exp.largest_step(method, k, f, Damping::Scene, rel)?)
            };
            let cost_step = match bound {
                Some(b) => b.step(),
                None => Some(DISPLAY_STEPS[0].0),
            };
            let (cost, wall) = match cost_step {
                Some(h) => (
                    Some(exp.second(method, h, k, f, Damping::Scene)?),
                    Some(exp.wall_time(method, h, k, f)?),
                ),
                None => (None, None),
            };
            let display = DISPLAY_STEPS
                .iter()
                .map(|&(h, _)| exp.second(method, h, k, f, Damping::Scene))
                .collect::<anyhow::Result<Vec<_>>>()?;
            rows.push(Row {
                bound,
                cost_step,
                cost,
                wall,
                display,
            });
            progress.inc(1);
        }
        table.push((case, rows));
    }
    let md_path = out.join("penalty.md");
    let svg_path = out.join("penalty.svg");
    std::fs::write(&md_path, report(&exp, &table))
        .with_context(|| format!("writing {}", md_path.display()))?;
    plot::draw(&svg_path, &exp, &table)
        .with_context(|| format!("drawing {}", svg_path.display()))?;
    Ok(Summary {
        files: vec![md_path, svg_path],
        markdown: index_section(&exp, &table),
    })
}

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

fn report(exp: &Experiment, table: &[(Case, Vec<Row>)]) -> String {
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
         1e-3 / w and {H_CAP} s. dopri5 is adaptive: its h is only the output interval, so \
         its cost is given at h = 1/60 with its default tolerances.\n",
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

fn index_section(exp: &Experiment, table: &[(Case, Vec<Row>)]) -> String {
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

/// The largest step that holds against k, per method.
mod plot {
    use super::{Bound, Case, Experiment, Row};
    use crate::sim::Method;
    use plotters::prelude::*;
    use std::path::Path;

    const PALETTE: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
    ];

    pub fn draw(path: &Path, exp: &Experiment, table: &[(Case, Vec<Row>)]) -> anyhow::Result<()> {
        let mut ks: Vec<f64> = table.iter().map(|(c, _)| c.k()).collect();
        ks.sort_by(f64::total_cmp);
        ks.dedup();
        let (k_lo, k_hi) = (ks[0] / 2.0, ks[ks.len() - 1] * 2.0);
        let points = |m: usize| -> Vec<(f64, f64)> {
            let mut p: Vec<(f64, f64)> = table
                .iter()
                .filter_map(|(c, rows)| match rows[m].bound {
                    Some(Bound::At(h)) | Some(Bound::AtLeast(h)) => Some((c.k(), h)),
                    _ => None,
                })
                .collect();
            p.sort_by(|a, b| a.0.total_cmp(&b.0));
            p.dedup_by(|a, b| a.0 == b.0);
            p
        };
        let h_min = (0..Method::ALL.len())
            .flat_map(points)
            .map(|(_, h)| h)
            .fold(f64::INFINITY, f64::min)
            .min(2.0 / exp.rate(k_hi));
        let (h_lo, h_hi) = (h_min / 3.0, super::H_CAP * 3.0);
        let root = SVGBackend::new(path, (900, 640)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "particle-on-line: largest step that holds one second, against k",
                ("sans-serif", 18),
            )
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d((k_lo..k_hi).log_scale(), (h_lo..h_hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("penalty stiffness k = f_max / eps (N/m)")
            .y_desc("largest step h (s)")
            .x_label_formatter(&|v| format!("{v:.0e}"))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()?;
        for (c, grey) in [
            (2.0, RGBColor(60, 60, 60)),
            (2.8284, RGBColor(150, 150, 150)),
        ] {
            let line: Vec<(f64, f64)> = (0..=100)
                .map(|i| k_lo * (k_hi / k_lo).powf(i as f64 / 100.0))
                .map(|k| (k, c / exp.rate(k)))
                .collect();
            chart
                .draw_series(LineSeries::new(line, grey.stroke_width(1)))?
                .label(format!("h = {c} / w"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], grey));
        }
        for (m, method) in Method::ALL.iter().enumerate() {
            if method.is_adaptive() {
                continue;
            }
            let colour = PALETTE[m % PALETTE.len()];
            let p = points(m);
            let capped = table
                .iter()
                .any(|(_, rows)| matches!(rows[m].bound, Some(Bound::AtLeast(_))));
            let label = if capped {
                format!("{method} (holds at the {} s cap)", super::H_CAP)
            } else {
                method.to_string()
            };
            chart
                .draw_series(LineSeries::new(p.clone(), colour.stroke_width(2)))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour));
            chart.draw_series(PointSeries::of_element(p, 4, colour, &|c, s, st| {
                EmptyElement::at(c) + Circle::new((0, 0), s, st.filled())
            }))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerLeft)
            .draw()?;
        root.present()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn explicit_euler_on_an_undamped_penalty_mode_has_no_step_limit_over_w() {
        // Euler multiplies the mode's energy by 1 + h^2 w^2 every step: unstable at every h.
        // Over one second that is a factor of about exp(h w^2), so what still holds is a step
        // far below any c / w, shrinking like 1 / w^2 as k grows.
        let exp = Experiment::new().unwrap();
        let hw = |k: f64| match exp
            .largest_step(Method::Euler, k, 10.0, Damping::Undamped, 1e-2)
            .unwrap()
        {
            Bound::At(h) => h * exp.rate(k),
            Bound::Below(_) => 0.0,
            other => panic!("k {k}: {other:?}"),
        };
        let (at_1e4, at_1e6) = (hw(1e4), hw(1e6));
        assert!(at_1e4 < 0.2, "h w = {at_1e4} at k = 1e4");
        assert!(
            at_1e6 < 0.3 * at_1e4,
            "h w = {at_1e6} at k = 1e6, {at_1e4} at 1e4"
        );
    }

    #[test]
    fn rk4_on_an_undamped_penalty_mode_holds_up_to_2_83_over_w() {
        let exp = Experiment::new().unwrap();
        let k = 1e4;
        let w = exp.rate(k);
        match exp
            .largest_step(Method::Rk4, k, 10.0, Damping::Undamped, 1e-3)
            .unwrap()
        {
            Bound::At(h) => {
                let hw = h * w;
                assert!((hw - 2.8284).abs() < 0.02 * 2.8284, "h w = {hw}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn implicit_euler_holds_the_drift_at_display_rates() {
        let exp = Experiment::new().unwrap();
        let (k, f) = (1e6, 100.0);
        for (h, _) in DISPLAY_STEPS {
            let s = exp
                .second(Method::ImplicitEuler, h, k, f, Damping::Scene)
                .unwrap();
            assert!(s.holds, "h = {h}: {s:?}");
            // Settled by the end of the second: within 1% of f / k.
            assert!((s.final_drift - f / k).abs() < 0.01 * f / k, "{s:?}");
        }
    }

    #[test]
    fn the_largest_step_scales_as_one_over_w() {
        // Symplectic Euler on the undamped mode: h w = 2 whatever k.
        let exp = Experiment::new().unwrap();
        for k in [1e2, 1e4] {
            let w = exp.rate(k);
            match exp
                .largest_step(Method::SymplecticEuler, k, 1.0, Damping::Undamped, 1e-3)
                .unwrap()
            {
                Bound::At(h) => assert!((h * w - 2.0).abs() < 0.05, "k {k}: h w = {}", h * w),
                other => panic!("k {k}: {other:?}"),
            }
        }
    }
}
