//! One cell of a map (a run of one method on one mode at one stiffness and step, and its
//! class), the bisection for the largest bounded step, and one mode's map.

use super::mode::Mode;
use crate::bench::measure::GUARD_FACTOR;
use crate::sim::guard::Guard;
use crate::sim::{Method, Settings, Simulation};

/// Steps per cell.
pub const STEPS: usize = 2000;
/// Steps in each of the two windows whose amplitude maxima give the growth rate.
pub(super) const WINDOW: usize = STEPS / 10;
/// Growth per step (of ln A) above which a run is exploding.
pub const GROWTH_RATE: f64 = 1e-4;
/// Excess fraction of sign-changing steps above which a run is oscillating.
pub const EXCESS_FLIPS: f64 = 0.1;
/// Amplitude ratios past which a run stops early: exploded, or decayed to nothing.
const BLOWN: f64 = 1e6;
const VANISHED: f64 = 1e-100;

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

/// One mode's map: every method's cells, and its bisection.
pub(super) struct Map {
    pub(super) mode: Mode,
    pub(super) ks: Vec<f64>,
    pub(super) hs: Vec<f64>,
    pub(super) panels: Vec<(Method, Vec<Cell>, Bound)>,
}
