//! The scale section of `particled bench`: what a step costs as the system grows, from a
//! 10 x 10 to a 316 x 316 cloth (1e2 to 1e5 particles), and how many steps a second the
//! 100 x 100 and 320 x 320 cloths take at the interactive step h = 1/60.
//!
//! Every case steps config/scenes/cloth.toml resized to a side x side grid 0.01 apart
//! ([`cloth`]): structural and shear springs, gravity, gusting wind, two corners pinned.
//! The step each method is timed at ([`step_for`]): the implicit ones at the scene's h =
//! 1/60, the fixed-step explicit ones at h = 1e-4 (their cost per step does not depend on h,
//! and every one of them keeps a finite state there), dopri5 at h = 1e-3 with its default
//! tolerances. The implicit methods run at the default settings (Newton to its tolerance)
//! and linearized (`newton_max_iter = 1`), on 1 and 2 threads ([`Settings::threads`]: the
//! same bits on any number).
//!
//! Each case: a warm-up, then [`REPEATS`] timed repeats of the same number of consecutive
//! steps, chosen from the warm-up so that a repeat lasts about [`Options::repeat_seconds`]
//! (at least one step): a large cloth takes fewer steps per repeat, which bounds the run.
//! The run goes back to the scene's start every [`RESET`] ticks, outside the timed region.
//! A case on 2 threads takes the steps of its 1-thread case, so both time the same ticks.
//! Beside the wall times it records the machine-independent counts per step: derivative
//! evaluations, CG iterations, Newton iterates.
//!
//! - [`timing`]: one case timed.
//! - [`report`]: scale.csv, the slopes and the index section.
//! - [`plot`]: the plot, scale.svg.

mod plot;
mod report;
mod timing;

use crate::sim::integrate::Curvature;
use crate::sim::{Method, Scene, Settings};
use anyhow::Context;
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};

pub use report::{csv_text, markdown, slope, slopes, CSV_HEADER};
pub use timing::{time_case, Plan, Timing};

const CLOTH: &str = include_str!("../../../config/scenes/cloth.toml");
const CLOTH_XPBD: &str = include_str!("../../../config/scenes/cloth_xpbd.toml");

/// Grid spacing of every scale cloth (m).
pub const SPACING: f64 = 0.01;
/// Sides of the cost-against-N curve: 1e2, 1e3, 1e4 and 1e5 particles.
pub const SIDES: [usize; 4] = [10, 32, 100, 316];
/// The side of the real-time figure.
pub const REALTIME_SIDE: usize = 100;
/// The side of the large implicit figure.
pub const LARGE_SIDE: usize = 320;
/// Timed repeats per case after the warm-up.
pub const REPEATS: usize = 5;
/// Ticks between resets to the scene's start.
pub const RESET: u64 = 200;

/// config/scenes/cloth.toml with a `side` x `side` grid [`SPACING`] apart, pinned at its
/// first row's two ends: side^2 particles and [`spring_count`] springs (structural and
/// shear). Side 3 at least, so that no spring joins the two pinned corners (the scene drops
/// such a spring).
pub fn cloth(side: usize) -> Scene {
    resized(CLOTH, side)
}

/// config/scenes/cloth_xpbd.toml (the same cloth with compliant rods, stepped by xpbd)
/// resized as [`cloth`] is.
pub fn cloth_xpbd(side: usize) -> Scene {
    resized(CLOTH_XPBD, side)
}

fn resized(scene: &str, side: usize) -> Scene {
    assert!(side >= 3, "a scale cloth needs a side of at least 3");
    let mut table: toml::Table = toml::from_str(scene).expect("the cloth scene parses");
    let grid = table["grids"]
        .as_array_mut()
        .and_then(|g| g.first_mut())
        .and_then(|g| g.as_table_mut())
        .expect("cloth.toml has a grid");
    let side = side as i64;
    let step = |axis: usize| {
        let mut v = vec![toml::Value::from(0.0); 3];
        v[axis] = SPACING.into();
        toml::Value::Array(v)
    };
    grid.insert("rows".into(), side.into());
    grid.insert("cols".into(), side.into());
    grid.insert("row_step".into(), step(2));
    grid.insert("col_step".into(), step(0));
    let corner = |c: i64| toml::Value::Array(vec![0.into(), c.into()]);
    grid.insert(
        "pinned".into(),
        toml::Value::Array(vec![corner(0), corner(side - 1)]),
    );
    let text = toml::to_string(&table).expect("the table serializes");
    Scene::parse(&text, "cloth.toml").expect("the resized cloth is valid")
}

/// Springs of a side x side cloth with structural and shear springs (side >= 3):
/// 2 side (side - 1) structural and 2 (side - 1)^2 shear, 2 (side - 1)(2 side - 1) in all.
pub fn spring_count(side: usize) -> usize {
    let s = side.saturating_sub(1);
    2 * side * s + 2 * s * s
}

/// The step `method` is timed at (see the module comment).
pub fn step_for(method: Method) -> f64 {
    if method.is_implicit() {
        1.0 / 60.0
    } else if method.is_adaptive() {
        1e-3
    } else {
        1e-4
    }
}

/// How an implicit step is solved: Newton to its tolerance, or one linear solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Solve {
    /// The default settings (Newton to `newton_tol`, at most `newton_max_iter` iterates).
    Newton,
    /// Newton with the exact curvature (`integrator.newton_curvature = "exact"`).
    Exact,
    /// `newton_max_iter = 1`: the linearized (Baraff-Witkin) step.
    Linearized,
}

/// Every solve, in table order.
pub const SOLVES: [Solve; 3] = [Solve::Newton, Solve::Exact, Solve::Linearized];

impl Solve {
    pub fn name(self) -> &'static str {
        match self {
            Solve::Newton => "newton",
            Solve::Exact => "exact",
            Solve::Linearized => "linearized",
        }
    }
}

/// One timed configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Case {
    pub method: Method,
    pub side: usize,
    /// None for the explicit methods.
    pub solve: Option<Solve>,
    pub threads: u32,
}

impl Case {
    pub fn h(&self) -> f64 {
        step_for(self.method)
    }

    pub fn particles(&self) -> usize {
        self.side * self.side
    }

    /// The integrator settings of the case.
    pub fn settings(&self) -> Settings {
        let mut s = Settings {
            threads: self.threads,
            ..Settings::default()
        };
        match self.solve {
            Some(Solve::Linearized) => s.newton_max_iter = 1,
            Some(Solve::Exact) => s.curvature = Curvature::Exact,
            _ => {}
        }
        s
    }

    /// A curve's name: the method, with ", linearized" for the one-solve implicit step.
    pub fn curve(&self) -> String {
        match self.solve {
            Some(Solve::Linearized) => format!("{} (linearized)", self.method),
            Some(Solve::Exact) => format!("{} (exact curvature)", self.method),
            _ => self.method.to_string(),
        }
    }
}

/// What the driver asks for.
#[derive(Clone, Debug)]
pub struct Options {
    /// The sides of the cost-against-N curve.
    pub sides: Vec<usize>,
    /// The side whose every case (the implicit ones on 1 and 2 threads) gets a table.
    pub realtime_side: usize,
    /// A side stepped implicitly only, on 1 and 2 threads, with its own table.
    pub large_side: Option<usize>,
    /// Seconds a timed repeat should last (it takes at least one step).
    pub repeat_seconds: f64,
}

impl Options {
    /// The full section, or (`quick`) sides up to 100 (1e4 particles), no 320 x 320 cloth,
    /// and short repeats.
    pub fn new(quick: bool) -> Self {
        Options {
            sides: SIDES
                .into_iter()
                .filter(|&s| !quick || s <= REALTIME_SIDE)
                .collect(),
            realtime_side: REALTIME_SIDE,
            large_side: (!quick).then_some(LARGE_SIDE),
            repeat_seconds: if quick { 0.01 } else { 0.2 },
        }
    }
}

/// The files written and the section for the index.
pub struct Summary {
    pub files: Vec<PathBuf>,
    pub markdown: String,
}

/// The implicit variants: every solve on 1 and 2 threads.
fn implicit_variants(method: Method, side: usize) -> Vec<Case> {
    SOLVES
        .into_iter()
        .flat_map(|solve| {
            [1, 2].into_iter().map(move |threads| Case {
                method,
                side,
                solve: Some(solve),
                threads,
            })
        })
        .collect()
}

/// Every case timed, each once: the curve (every method at every side, the implicit ones in
/// every solve on one thread), every method on the real-time side with the implicit ones on
/// 2 threads too, and the large side's implicit cases.
pub fn cases(opts: &Options) -> Vec<Case> {
    let mut out = Vec::new();
    let mut push = |case: Case| {
        if !out.contains(&case) {
            out.push(case);
        }
    };
    for method in Method::ALL {
        for &side in opts.sides.iter().chain([&opts.realtime_side]) {
            if method.is_implicit() {
                for solve in SOLVES {
                    push(Case {
                        method,
                        side,
                        solve: Some(solve),
                        threads: 1,
                    });
                }
            } else {
                push(Case {
                    method,
                    side,
                    solve: None,
                    threads: 1,
                });
            }
        }
    }
    for side in std::iter::once(opts.realtime_side).chain(opts.large_side) {
        for method in Method::ALL.into_iter().filter(|m| m.is_implicit()) {
            implicit_variants(method, side)
                .into_iter()
                .for_each(&mut push);
        }
    }
    out
}

/// Progress increments [`write`] makes: one per case.
pub fn runs(opts: &Options) -> u64 {
    cases(opts).len() as u64
}

/// Times every case and writes `scale.csv` and `scale.svg` into `out`; returns the index
/// section.
pub fn write(out: &Path, opts: &Options, progress: &ProgressBar) -> anyhow::Result<Summary> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut timings = Vec::new();
    let mut scene: Option<(usize, Scene)> = None;
    for case in cases(opts) {
        progress.set_message(format!(
            "scale {0}x{0} {1}{2}, {3} thread(s)",
            case.side,
            case.method,
            case.solve
                .map(|s| format!(" {}", s.name()))
                .unwrap_or_default(),
            case.threads
        ));
        if scene.as_ref().map(|s| s.0) != Some(case.side) {
            scene = Some((case.side, cloth(case.side)));
        }
        let (_, sc) = scene.as_ref().expect("built above");
        // More threads step through the same ticks as one thread: the same counts.
        let plan = (case.threads > 1)
            .then(|| {
                let serial = Case { threads: 1, ..case };
                timings
                    .iter()
                    .find(|t: &&Timing| t.case == serial && t.is_ok())
            })
            .flatten()
            .map(Timing::plan);
        timings.push(time_case(sc, case, opts.repeat_seconds, plan));
        progress.inc(1);
    }
    let csv = out.join("scale.csv");
    std::fs::write(&csv, csv_text(&timings))
        .with_context(|| format!("writing {}", csv.display()))?;
    let svg = out.join("scale.svg");
    plot::draw(&svg, &timings, opts).with_context(|| format!("drawing {}", svg.display()))?;
    Ok(Summary {
        files: vec![csv, svg],
        markdown: markdown(&timings, opts),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spring_count_of_small_cloths() {
        // 3 x 3: twelve structural springs and eight shear ones.
        assert_eq!(spring_count(3), 20);
        // The 100 x 100 cloth.
        assert_eq!(spring_count(100), 39_402);
    }

    #[test]
    fn quick_cases_stop_at_1e4_particles() {
        let quick = cases(&Options::new(true));
        assert!(quick.iter().all(|c| c.particles() <= 10_000));
        // 6 explicit methods at 3 sides, the 2 implicit ones in 3 solves, and those 6
        // implicit cases on 2 threads.
        let explicit = Method::ALL.iter().filter(|m| !m.is_implicit()).count();
        assert_eq!(explicit, 6);
        assert_eq!(quick.len(), explicit * 3 + 2 * 3 * 3 + 2 * 3);
        let full = cases(&Options::new(false));
        assert!(full.iter().any(|c| c.side == LARGE_SIDE));
        // No case twice.
        for (i, c) in full.iter().enumerate() {
            assert!(!full[..i].contains(c), "{c:?}");
        }
    }
}
