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
//! h w = 0.168). The adaptive integrators are not mapped: their controller picks its
//! own substeps inside every step h, so a map over h would only show its tolerance.
//!
//! [`Guard`]: crate::sim::guard::Guard

mod map;
mod mode;
mod plot;
mod report;

use crate::sim::Method;
use anyhow::Context;
use indicatif::ProgressBar;
use map::Map;
use mode::H_RANGE;
use std::path::{Path, PathBuf};

pub use map::{
    classify, largest_bounded_hw, Bound, Cell, Class, EXCESS_FLIPS, GROWTH_RATE, SEARCH, STEPS,
};
pub use mode::{theoretical_limit, theoretical_onset, Limit, Mode};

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

pub use super::measure::GUARD_FACTOR;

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
