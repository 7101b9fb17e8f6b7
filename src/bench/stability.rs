//! Stability maps: where each fixed-step integrator is stable, oscillating or exploding over
//! stiffness k and step h, on an undamped and on a damped mode, beside the theoretical limits.
//!
//! Two one-particle modes of unit mass, built from the real force objects:
//!
//! - `oscillator`: a penalty force -k x toward the plane x = 0, no damping; eigenvalues
//!   +-i w on the imaginary axis, w = sqrt(k/m). Starts at x = 1, v = 0.
//! - `decay`: a particle in strong viscous drag -k v; the velocity obeys v' = -(k/m) v, an
//!   eigenvalue -w on the negative real axis with w = k/m. Starts at x = 0, v = 1.
//!
//! Each cell (k, h) runs the real integrator for [`STEPS`] steps with the run's blow-up
//! [`Guard`] watching, and is classified from the mode's amplitude A (the energy norm
//! sqrt(k x^2 + m v^2) on the oscillator, |v| on the decay) and from the sign of its coordinate
//! q (x on the oscillator, v on the decay):
//!
//! - **exploding**: the guard fires (factor [`GUARD_FACTOR`]), the state turns non-finite, a
//!   step fails, A passes 1e6 times its start, or A grows at more than [`GROWTH_RATE`] per
//!   step: ln(max A over the last tenth of the run / max A over the first tenth) divided by the
//!   steps between them. Over 2000 steps that is growth by a factor of about 1.2.
//! - **oscillating**: not exploding, but q changes sign from one step to the next on more
//!   steps than the exact solution changes sign over the same time, by more than
//!   [`EXCESS_FLIPS`] of the steps: spurious step-to-step sign flips, like explicit Euler's on
//!   the decay for 1 < h w < 2, or a discrete rotation faster than the true one.
//! - **stable**: neither.
//!
//! The growth threshold makes the horizon finite: explicit Euler on the oscillator multiplies
//! A by (1 + h^2 w^2)^(1/2) every step, unstable for every h in theory, but below h w = 0.0141
//! it grows less than the threshold and the map shows it stable (midpoint likewise below
//! h w = 0.168). The adaptive integrator is not mapped: its controller picks its own
//! substeps inside every step h, so a map over h would only show its tolerance.

use crate::sim::force::{Drag, Force, Penalty, PenaltyShape, Targets};
use crate::sim::guard::Guard;
use crate::sim::system::NamedForce;
use crate::sim::{Method, ParticleSystem, Particles, Settings, Simulation, Vec3};
use anyhow::Context;
use indicatif::ProgressBar;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What the driver asks for.
pub struct Options {
    /// A coarse grid, for a run of a few seconds.
    pub quick: bool,
}

/// The files written and the section for the index.
pub struct Summary {
    pub files: Vec<PathBuf>,
    pub markdown: String,
}

/// Steps per cell.
pub const STEPS: usize = 2000;
/// Steps in each of the two windows whose amplitude maxima give the growth rate.
const WINDOW: usize = STEPS / 10;
/// Growth per step (of ln A) above which a run is exploding.
pub const GROWTH_RATE: f64 = 1e-4;
/// Excess fraction of sign-changing steps above which a run is oscillating.
pub const EXCESS_FLIPS: f64 = 0.1;
pub use super::measure::GUARD_FACTOR;
/// Amplitude ratios past which a run stops early: exploded, or decayed to nothing.
const BLOWN: f64 = 1e6;
const VANISHED: f64 = 1e-100;
/// Particle mass (kg).
const MASS: f64 = 1.0;

/// The two test modes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Penalty spring without damping: eigenvalues on the imaginary axis.
    Oscillator,
    /// Strong drag: an eigenvalue on the negative real axis.
    Decay,
}

impl Mode {
    pub const ALL: [Mode; 2] = [Mode::Oscillator, Mode::Decay];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Oscillator => "oscillator",
            Mode::Decay => "decay",
        }
    }

    /// |eigenvalue| w of the mode for stiffness (or drag coefficient) k.
    pub fn rate(self, k: f64) -> f64 {
        match self {
            Mode::Oscillator => (k / MASS).sqrt(),
            Mode::Decay => k / MASS,
        }
    }

    /// The stiffness that gives |eigenvalue| w.
    pub fn stiffness(self, w: f64) -> f64 {
        match self {
            Mode::Oscillator => w * w * MASS,
            Mode::Decay => w * MASS,
        }
    }

    /// The one-particle system of this mode.
    pub fn system(self, k: f64) -> ParticleSystem {
        let mut p = Particles::default();
        let (force, x0, v0) = match self {
            Mode::Oscillator => (
                Force::Penalty(Penalty {
                    k,
                    kd: 0.0,
                    shape: PenaltyShape::Plane {
                        point: Vec3::zeros(),
                        normal: Vec3::x(),
                    },
                    targets: Targets::All,
                }),
                1.0,
                0.0,
            ),
            Mode::Decay => (
                Force::Drag(Drag {
                    kd: k,
                    targets: Targets::All,
                }),
                0.0,
                1.0,
            ),
        };
        p.push(
            Vec3::new(x0, 0.0, 0.0),
            Vec3::new(v0, 0.0, 0.0),
            MASS,
            false,
        );
        let named = NamedForce {
            name: self.name().to_string(),
            force,
        };
        ParticleSystem::new(p, vec![named], vec![])
    }

    /// The mode's amplitude at a state.
    fn amplitude(self, k: f64, x: &Vec3, v: &Vec3) -> f64 {
        match self {
            Mode::Oscillator => (k * x.x * x.x + MASS * v.x * v.x).sqrt(),
            Mode::Decay => v.x.abs(),
        }
    }

    /// The coordinate whose sign changes are counted.
    fn coordinate(self, x: &Vec3, v: &Vec3) -> f64 {
        match self {
            Mode::Oscillator => x.x,
            Mode::Decay => v.x,
        }
    }

    /// How many times the exact solution's coordinate changes sign over (0, t].
    fn exact_sign_changes(self, k: f64, t: f64) -> f64 {
        match self {
            // x = cos(w t): zeros at w t = pi/2 + j pi.
            Mode::Oscillator => (self.rate(k) * t / std::f64::consts::PI + 0.5).floor(),
            Mode::Decay => 0.0,
        }
    }

    /// The k axis: its label and its range.
    fn k_axis(self) -> (&'static str, f64, f64) {
        match self {
            Mode::Oscillator => ("penalty stiffness k (N/m), w = sqrt(k/m)", 1.0, 1e6),
            Mode::Decay => ("drag coefficient k (N s/m), w = k/m", 1.0, 1e4),
        }
    }

    fn axis(self) -> &'static str {
        match self {
            Mode::Oscillator => "imaginary",
            Mode::Decay => "negative real",
        }
    }
}

/// The range of h on both maps (s).
const H_RANGE: (f64, f64) = (1e-4, 1.0);

/// What theory says of a method's step limit on a mode (h times |eigenvalue|).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Limit {
    /// Bounded for h w below this constant.
    At(f64),
    /// Growing for every h > 0.
    Never,
    /// Bounded for every h.
    Always,
    /// Not stated here.
    Unknown,
}

/// The theoretical limits (DESIGN.md: "Integrators: facts to build and test against").
pub fn theoretical_limit(method: Method, mode: Mode) -> Limit {
    match (method, mode) {
        (Method::Euler | Method::Midpoint, Mode::Decay) => Limit::At(2.0),
        (Method::Euler | Method::Midpoint, Mode::Oscillator) => Limit::Never,
        (Method::SymplecticEuler, _) => Limit::At(2.0),
        (Method::Rk4, Mode::Decay) => Limit::At(2.7853),
        (Method::Rk4, Mode::Oscillator) => Limit::At(2.8284),
        (Method::Dopri5, Mode::Decay) => Limit::At(3.3066),
        _ if method.is_implicit() => Limit::Always,
        _ => Limit::Unknown,
    }
}

/// Where spurious oscillation starts in theory (h w), for the methods whose decay factor
/// turns negative: 1 - h w for explicit and symplectic Euler.
pub fn theoretical_onset(method: Method, mode: Mode) -> Option<f64> {
    match (method, mode) {
        (Method::Euler | Method::SymplecticEuler, Mode::Decay) => Some(1.0),
        _ => None,
    }
}

/// The class of one run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Class {
    Stable,
    Oscillating,
    Exploding,
}

impl Class {
    pub fn name(self) -> &'static str {
        match self {
            Class::Stable => "stable",
            Class::Oscillating => "oscillating",
            Class::Exploding => "exploding",
        }
    }
}

/// One classified run and the measurements behind its class.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cell {
    pub class: Class,
    /// Measured growth of ln A per step (negative when decaying).
    pub growth_rate: f64,
    /// Steps on which q changed sign, less the exact solution's sign changes over the same
    /// time, as a fraction of the steps.
    pub excess_flips: f64,
    /// Steps run (fewer than [`STEPS`] when the run stopped early).
    pub steps: usize,
    /// The guard fired.
    pub guard_fired: bool,
    /// A step returned an error.
    pub step_failed: bool,
}

/// Runs `method` on `mode` with stiffness `k` and step `h`, and classifies the run.
pub fn classify(method: Method, mode: Mode, k: f64, h: f64) -> Cell {
    let mut sim = Simulation::new(mode.system(k), method, h, Settings::default());
    let mut guard = Guard::new(&sim, GUARD_FACTOR);
    let a0 = mode.amplitude(k, &sim.x()[0], &sim.v()[0]);
    let (mut first, mut last) = (a0, 0.0_f64);
    let mut q_prev = mode.coordinate(&sim.x()[0], &sim.v()[0]);
    let mut flips = 0usize;
    let (mut guard_fired, mut step_failed, mut blown) = (false, false, false);
    let mut a = a0;
    let mut steps = 0;
    for n in 1..=STEPS {
        if sim.step().is_err() {
            step_failed = true;
            break;
        }
        steps = n;
        if guard.check(&sim, h).is_err() {
            guard_fired = true;
            break;
        }
        let (x, v) = (&sim.x()[0], &sim.v()[0]);
        a = mode.amplitude(k, x, v);
        if a.is_nan() || a > BLOWN * a0 {
            blown = true;
            break;
        }
        if n <= WINDOW {
            first = first.max(a);
        }
        if n > STEPS - WINDOW {
            last = last.max(a);
        }
        let q = mode.coordinate(x, v);
        if q * q_prev < 0.0 {
            flips += 1;
        }
        if q != 0.0 {
            q_prev = q;
        }
        if a < VANISHED * a0 {
            break;
        }
    }
    let growth_rate = if steps == STEPS {
        (last / first).ln() / (STEPS - WINDOW) as f64
    } else if steps > 0 {
        (a / a0).ln() / steps as f64
    } else {
        f64::INFINITY
    };
    let excess_flips = if steps > 0 {
        (flips as f64 - mode.exact_sign_changes(k, steps as f64 * h)) / steps as f64
    } else {
        0.0
    };
    let exploding =
        guard_fired || step_failed || blown || growth_rate.is_nan() || growth_rate > GROWTH_RATE;
    let class = if exploding {
        Class::Exploding
    } else if excess_flips > EXCESS_FLIPS {
        Class::Oscillating
    } else {
        Class::Stable
    };
    Cell {
        class,
        growth_rate,
        excess_flips,
        steps,
        guard_fired,
        step_failed,
    }
}

/// What a bisection found for the largest h w at which a run is not exploding.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bound {
    /// The boundary, to the bisection's precision.
    At(f64),
    /// Exploding already at the smallest h w searched.
    Below(f64),
    /// Bounded still at the largest h w searched.
    Above(f64),
}

impl Bound {
    pub fn show(self) -> String {
        match self {
            Bound::At(x) => format!("{x:.4}"),
            Bound::Below(x) => format!("< {x:.0e}"),
            Bound::Above(x) => format!("> {x:.0e}"),
        }
    }
}

/// The span of h w the bisection searches.
pub const SEARCH: (f64, f64) = (1e-3, 1e3);

/// Largest h w at which `method` on `mode` with |eigenvalue| `w` is not exploding: a
/// bisection on log h between [`SEARCH`]'s ends, to a relative width of `rel`. It assumes
/// one boundary in the span (true of every method here).
pub fn largest_bounded_hw(method: Method, mode: Mode, w: f64, rel: f64) -> Bound {
    let k = mode.stiffness(w);
    let bounded = |hw: f64| classify(method, mode, k, hw / w).class != Class::Exploding;
    let (mut lo, mut hi) = SEARCH;
    if !bounded(lo) {
        return Bound::Below(lo);
    }
    if bounded(hi) {
        return Bound::Above(hi);
    }
    while hi / lo > 1.0 + rel {
        let mid = (lo * hi).sqrt();
        if bounded(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Bound::At((lo * hi).sqrt())
}

/// The methods mapped: every fixed-step one.
pub fn mapped_methods() -> Vec<Method> {
    Method::ALL
        .into_iter()
        .filter(|m| !m.is_adaptive())
        .collect()
}

/// Grid points per axis.
fn resolution(opts: &Options) -> usize {
    if opts.quick {
        12
    } else {
        36
    }
}

/// |eigenvalue| at which the bisection runs (rad/s).
const BISECTION_RATE: f64 = 100.0;

/// `n` points evenly spaced in log between `lo` and `hi`.
fn log_points(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| lo * (hi / lo).powf(i as f64 / (n - 1) as f64))
        .collect()
}

/// Progress increments [`write`] makes: one per cell and one per bisection.
pub fn runs(opts: &Options) -> u64 {
    let n = resolution(opts) as u64;
    Mode::ALL.len() as u64 * mapped_methods().len() as u64 * (n * n + 1)
}

/// One mode's map: every method's cells, and its bisection.
struct Map {
    mode: Mode,
    ks: Vec<f64>,
    hs: Vec<f64>,
    panels: Vec<(Method, Vec<Cell>, Bound)>,
}

/// Writes `stability_<mode>.svg` for each mode into `out` and returns the index section.
pub fn write(out: &Path, opts: &Options, progress: &ProgressBar) -> anyhow::Result<Summary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let n = resolution(opts);
    let rel = if opts.quick { 1e-3 } else { 1e-4 };
    let mut maps = Vec::new();
    for mode in Mode::ALL {
        let (_, k_lo, k_hi) = mode.k_axis();
        let ks = log_points(k_lo, k_hi, n);
        let hs = log_points(H_RANGE.0, H_RANGE.1, n);
        let mut panels = Vec::new();
        for method in mapped_methods() {
            progress.set_message(format!("stability {} {method}", mode.name()));
            let mut cells = Vec::with_capacity(n * n);
            for &k in &ks {
                for &h in &hs {
                    cells.push(classify(method, mode, k, h));
                    progress.inc(1);
                }
            }
            let bound = largest_bounded_hw(method, mode, BISECTION_RATE, rel);
            progress.inc(1);
            panels.push((method, cells, bound));
        }
        maps.push(Map {
            mode,
            ks,
            hs,
            panels,
        });
    }
    let mut files = Vec::new();
    for map in &maps {
        let path = out.join(format!("stability_{}.svg", map.mode.name()));
        plot::draw(&path, map.mode, &map.ks, &map.hs, &map.panels)
            .with_context(|| format!("drawing {}", path.display()))?;
        files.push(path);
    }
    Ok(Summary {
        files,
        markdown: markdown(&maps, n),
    })
}

fn show_limit(limit: Limit) -> String {
    match limit {
        Limit::At(c) => format!("{c}"),
        Limit::Never => "none: grows for every h".into(),
        Limit::Always => "none: bounded for every h".into(),
        Limit::Unknown => "not stated".into(),
    }
}

fn markdown(maps: &[Map], n: usize) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## Stability maps\n");
    let _ = writeln!(
        s,
        "Each map is a {n} x {n} grid over k and h (both log), one panel per fixed-step \
         integrator; every cell runs the real integrator on the real force objects for \
         {STEPS} steps with the blow-up guard watching. Unit mass. `oscillator`: a penalty \
         force -k x, no damping, eigenvalues +-i w with w = sqrt(k/m), amplitude \
         A = sqrt(k x^2 + m v^2). `decay`: viscous drag -k v, eigenvalue -w with w = k/m, \
         amplitude A = |v|. The adaptive dopri5 is not mapped: it picks its own substeps \
         inside every step.\n"
    );
    let _ = writeln!(
        s,
        "- **exploding**: the guard fires (energy factor {GUARD_FACTOR}), a step fails, the \
         state is non-finite, or ln A grows by more than {GROWTH_RATE:e} per step (max of A \
         over the last tenth of the run against the first tenth).\n\
         - **oscillating**: not exploding, and the mode's coordinate (x, or v for the decay) \
         changes sign between steps more often than the exact solution changes sign over \
         the same time, by more than {EXCESS_FLIPS} of the steps.\n\
         - **stable**: neither.\n"
    );
    let _ = writeln!(
        s,
        "The lines on the maps are the theoretical limits h = c / w (and, in grey, the onset \
         of oscillation h = 1 / w for the Euler methods on the decay). The table gives the \
         largest h w that is not exploding, from a bisection on h at w = 100 with the same \
         classification, beside the theoretical constant.\n"
    );
    let _ = writeln!(s, "| method | mode | measured largest h w | theory |");
    let _ = writeln!(s, "|---|---|---|---|");
    for map in maps {
        for (method, _, bound) in &map.panels {
            let _ = writeln!(
                s,
                "| {method} | {} ({} axis) | {} | {} |",
                map.mode.name(),
                map.mode.axis(),
                bound.show(),
                show_limit(theoretical_limit(*method, map.mode)),
            );
        }
    }
    let euler = ((2.0 * GROWTH_RATE).exp() - 1.0).sqrt();
    let midpoint = (4.0 * ((2.0 * GROWTH_RATE).exp() - 1.0)).powf(0.25);
    let _ = writeln!(
        s,
        "\nWhere theory says \"grows for every h\" (euler and midpoint on the oscillator), the \
         measured value is where the growth per step reaches the threshold: \
         (1 + h^2 w^2)^(1/2) for euler gives h w = {euler:.4}, (1 + h^4 w^4 / 4)^(1/2) for \
         midpoint gives h w = {midpoint:.4}. Below it the growth over {STEPS} steps is under \
         a factor {:.2}.\n",
        (GROWTH_RATE * (STEPS - WINDOW) as f64).exp()
    );
    for map in maps {
        let _ = write!(s, "Cells per class, `{}`:", map.mode.name());
        for (method, cells, _) in &map.panels {
            let count = |c: Class| cells.iter().filter(|x| x.class == c).count();
            let _ = write!(
                s,
                " {method} {}/{}/{};",
                count(Class::Stable),
                count(Class::Oscillating),
                count(Class::Exploding)
            );
        }
        let _ = writeln!(
            s,
            " (stable/oscillating/exploding). Map: [stability_{0}.svg](stability_{0}.svg).\n",
            map.mode.name()
        );
    }
    s
}

/// The maps as SVG: one panel per method, cells coloured by class, the limits as lines.
mod plot {
    use super::{theoretical_limit, theoretical_onset, Bound, Cell, Class, Limit, Mode, H_RANGE};
    use crate::sim::Method;
    use plotters::prelude::*;
    use std::path::Path;

    const STABLE: RGBColor = RGBColor(140, 200, 140);
    const OSCILLATING: RGBColor = RGBColor(245, 190, 80);
    const EXPLODING: RGBColor = RGBColor(215, 85, 75);

    fn colour(class: Class) -> RGBColor {
        match class {
            Class::Stable => STABLE,
            Class::Oscillating => OSCILLATING,
            Class::Exploding => EXPLODING,
        }
    }

    /// Cell edges: the geometric midpoints of log-spaced points, and half a step past each end.
    fn edges(points: &[f64]) -> Vec<f64> {
        let n = points.len();
        let half = (points[n - 1] / points[0]).powf(0.5 / (n - 1) as f64);
        let mut e = Vec::with_capacity(n + 1);
        e.push(points[0] / half);
        e.extend(points.windows(2).map(|w| (w[0] * w[1]).sqrt()));
        e.push(points[n - 1] * half);
        e
    }

    /// Points (k, c / w(k)) of the line h w = c inside the map.
    fn limit_line(mode: Mode, c: f64, k: (f64, f64), h: (f64, f64)) -> Vec<(f64, f64)> {
        (0..=200)
            .map(|i| k.0 * (k.1 / k.0).powf(i as f64 / 200.0))
            .map(|kk| (kk, c / mode.rate(kk)))
            .filter(|&(_, hh)| hh >= h.0 && hh <= h.1)
            .collect()
    }

    pub fn draw(
        path: &Path,
        mode: Mode,
        ks: &[f64],
        hs: &[f64],
        panels: &[(Method, Vec<Cell>, Bound)],
    ) -> anyhow::Result<()> {
        let cols = 3;
        let rows = panels.len().div_ceil(cols).max(1);
        let root = SVGBackend::new(path, (1260, 60 + 400 * rows as u32)).into_drawing_area();
        root.fill(&WHITE)?;
        let title = format!(
            "stability_{}: green stable, orange oscillating, red exploding; \
             black: theoretical limit h = c / w, grey: oscillation onset h = 1 / w",
            mode.name()
        );
        let root = root.titled(&title, ("sans-serif", 17))?;
        let (k_label, _, _) = mode.k_axis();
        let ke = edges(ks);
        let he = edges(hs);
        let k_span = (ke[0], ke[ke.len() - 1]);
        let h_span = (he[0].max(H_RANGE.0 / 2.0), he[he.len() - 1]);
        for (area, (method, cells, _)) in root.split_evenly((rows, cols)).iter().zip(panels) {
            let mut chart = ChartBuilder::on(area)
                .caption(method.name(), ("sans-serif", 16))
                .margin(12)
                .x_label_area_size(42)
                .y_label_area_size(58)
                .build_cartesian_2d(
                    (k_span.0..k_span.1).log_scale(),
                    (h_span.0..h_span.1).log_scale(),
                )?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc(k_label)
                .y_desc("step h (s)")
                .x_label_formatter(&|v| format!("{v:.0e}"))
                .y_label_formatter(&|v| format!("{v:.0e}"))
                .draw()?;
            let n_h = hs.len();
            chart.draw_series(cells.iter().enumerate().map(|(idx, cell)| {
                let (i, j) = (idx / n_h, idx % n_h);
                Rectangle::new(
                    [(ke[i], he[j]), (ke[i + 1], he[j + 1])],
                    colour(cell.class).filled(),
                )
            }))?;
            let mut labelled = false;
            if let Limit::At(c) = theoretical_limit(*method, mode) {
                let line = limit_line(mode, c, k_span, h_span);
                chart
                    .draw_series(LineSeries::new(line, BLACK.stroke_width(2)))?
                    .label(format!("h w = {c}"))
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK));
                labelled = true;
            }
            if let Some(c) = theoretical_onset(*method, mode) {
                let line = limit_line(mode, c, k_span, h_span);
                let grey = RGBColor(90, 90, 90);
                chart
                    .draw_series(LineSeries::new(line, grey.stroke_width(1)))?
                    .label(format!("h w = {c}"))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], grey));
            }
            if labelled {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .position(SeriesLabelPosition::UpperRight)
                    .draw()?;
            }
        }
        root.present()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn class_at(method: Method, mode: Mode, hw: f64) -> Class {
        let w = 50.0;
        classify(method, mode, mode.stiffness(w), hw / w).class
    }

    #[test]
    fn euler_on_the_decay_is_stable_oscillating_then_exploding() {
        assert_eq!(class_at(Method::Euler, Mode::Decay, 0.5), Class::Stable);
        assert_eq!(
            class_at(Method::Euler, Mode::Decay, 1.5),
            Class::Oscillating
        );
        assert_eq!(class_at(Method::Euler, Mode::Decay, 2.5), Class::Exploding);
    }

    #[test]
    fn rk4_on_the_oscillator_is_stable_at_2_8_and_exploding_at_2_9() {
        assert_eq!(class_at(Method::Rk4, Mode::Oscillator, 2.8), Class::Stable);
        assert_eq!(
            class_at(Method::Rk4, Mode::Oscillator, 2.9),
            Class::Exploding
        );
    }

    #[test]
    fn symplectic_euler_on_the_oscillator_is_bounded_below_2_and_explodes_above() {
        let below = class_at(Method::SymplecticEuler, Mode::Oscillator, 1.9);
        assert_ne!(below, Class::Exploding);
        assert_eq!(
            class_at(Method::SymplecticEuler, Mode::Oscillator, 1.0),
            Class::Stable
        );
        assert_eq!(
            class_at(Method::SymplecticEuler, Mode::Oscillator, 2.1),
            Class::Exploding
        );
    }

    #[test]
    fn euler_on_the_oscillator_explodes_at_moderate_h() {
        // Growth per step (1 + h^2 w^2)^(1/2): at h w = 0.1, about 5e-3 per step.
        assert_eq!(
            class_at(Method::Euler, Mode::Oscillator, 0.1),
            Class::Exploding
        );
    }

    #[test]
    fn implicit_euler_is_stable_far_past_every_explicit_limit() {
        for mode in Mode::ALL {
            assert_eq!(class_at(Method::ImplicitEuler, mode, 100.0), Class::Stable);
        }
    }

    #[test]
    fn bisection_finds_the_real_axis_limits() {
        for (method, c) in [(Method::Euler, 2.0), (Method::Rk4, 2.7853)] {
            match largest_bounded_hw(method, Mode::Decay, 100.0, 1e-4) {
                Bound::At(x) => assert!((x - c).abs() < 2e-3 * c, "{method}: {x} vs {c}"),
                other => panic!("{method}: {other:?}"),
            }
        }
    }

    #[test]
    fn bisection_finds_rk4s_imaginary_axis_limit() {
        match largest_bounded_hw(Method::Rk4, Mode::Oscillator, 100.0, 1e-4) {
            Bound::At(x) => assert!((x - 2.8284).abs() < 2e-3 * 2.8284, "{x}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn bisection_puts_eulers_imaginary_axis_bound_at_the_growth_threshold() {
        let predicted = ((2.0 * GROWTH_RATE).exp() - 1.0).sqrt();
        match largest_bounded_hw(Method::Euler, Mode::Oscillator, 100.0, 1e-4) {
            Bound::At(x) => assert!((x - predicted).abs() < 1e-2 * predicted, "{x}"),
            other => panic!("{other:?}"),
        }
    }
}
