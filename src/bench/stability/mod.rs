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
        markdown: report::markdown(&maps, n),
    })
}

mod plot;
mod report;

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
