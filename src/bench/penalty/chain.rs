//! A hanging chain of 20 particles held by 19 rods (config/scenes/rod_chain.toml) against the
//! same chain held by ks = 1e6 springs (config/bench/chain_1e6.toml, the bench's stiff
//! chain): released from horizontal, the largest link-length error over a few seconds of
//! swinging, and the cost of a simulated second, each at settings that hold.

use super::cost::{self, PerSecond, Wall, Work};
use crate::bench::measure::GUARD_FACTOR;
use crate::sim::guard::Guard;
use crate::sim::{Method, Scene, Simulation};
use std::fmt::Write as _;

const RODS: &str = include_str!("../../../config/scenes/rod_chain.toml");
const SPRINGS: &str = include_str!("../../../config/bench/chain_1e6.toml");
/// Both chains' rest length of a link (m): 0.95 m over 19 links.
const LINK: f64 = 0.05;

/// What holds the links.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Links {
    Rods,
    Springs,
}

impl Links {
    pub fn name(self) -> &'static str {
        match self {
            Links::Rods => "rods",
            Links::Springs => "springs ks = 1e6",
        }
    }
}

/// The runs: the rod chain's own dopri5 at 60 Hz, rk4 at the 1 ms its whip needs, xpbd at
/// 60 Hz; the spring chain under implicit Euler at 60 Hz and rk4 below its explicit limit
/// (the fastest spring mode is near 2 sqrt(ks / m) = 8944 rad/s, so h < 2.83 / 8944 s).
pub const RUNS: [(Links, Method, f64, &str); 5] = [
    (Links::Rods, Method::Dopri5, 1.0 / 60.0, "1/60"),
    (Links::Rods, Method::Rk4, 1e-3, "1e-3"),
    (Links::Rods, Method::Xpbd, 1.0 / 60.0, "1/60"),
    (Links::Springs, Method::ImplicitEuler, 1.0 / 60.0, "1/60"),
    (Links::Springs, Method::Rk4, 2.5e-4, "2.5e-4"),
];

/// One chain, integrator and step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChainRun {
    pub links: Links,
    pub method: Method,
    pub h: f64,
    pub label: &'static str,
    /// Largest | |x_i - x_i+1| - rest | over the run (m).
    pub link_error: f64,
    /// The guard fired or a step failed.
    pub failed: bool,
    /// Steps reported unconverged (an implicit step's Newton, a constraint solve).
    pub unconverged: u64,
    pub work: PerSecond,
    pub wall: Option<Wall>,
}

/// The two chains, parsed once.
pub struct Chains {
    rods: Scene,
    springs: Scene,
    /// Simulated seconds of each run.
    pub seconds: f64,
}

impl Chains {
    pub fn new(quick: bool) -> anyhow::Result<Self> {
        Ok(Chains {
            rods: Scene::parse(RODS, "rod_chain.toml")?,
            springs: Scene::parse(SPRINGS, "chain_1e6.toml")?,
            // The free end whips round near t = 1.5 s.
            seconds: if quick { 2.0 } else { 4.0 },
        })
    }

    fn simulation(&self, links: Links, method: Method, h: f64) -> Simulation {
        match links {
            Links::Rods => self.rods.build_with(Some(method), Some(h)),
            Links::Springs => self.springs.build_with(Some(method), Some(h)),
        }
    }

    /// One run with the guard watching, then its wall time.
    pub fn run(
        &self,
        (links, method, h, label): (Links, Method, f64, &'static str),
        repeats: usize,
    ) -> anyhow::Result<ChainRun> {
        let mut sim = self.simulation(links, method, h);
        let mut guard = Guard::new(&sim, GUARD_FACTOR);
        let steps = (self.seconds / h).round() as u64;
        let mut work = Work::default();
        let (mut worst, mut failed, mut unconverged) = (0.0f64, false, 0);
        for _ in 0..steps {
            match sim.step() {
                Ok(report) => {
                    unconverged += u64::from(!report.converged);
                    work.add(&report);
                }
                Err(_) => {
                    failed = true;
                    break;
                }
            }
            if guard.check(&sim, h).is_err() {
                failed = true;
                break;
            }
            for pair in sim.x().windows(2) {
                worst = worst.max(((pair[0] - pair[1]).norm() - LINK).abs());
            }
            if !worst.is_finite() {
                failed = true;
                break;
            }
        }
        let seconds = steps as f64 * h;
        let wall = if failed {
            None
        } else {
            Some(cost::wall_time(
                || Ok(self.simulation(links, method, h)),
                steps,
                seconds,
                repeats,
            )?)
        };
        Ok(ChainRun {
            links,
            method,
            h,
            label,
            link_error: worst,
            failed,
            unconverged,
            work: work.per_second(seconds),
            wall,
        })
    }
}

/// Every run of [`RUNS`].
pub fn measure(
    quick: bool,
    repeats: usize,
    mut tick: impl FnMut(&str),
) -> anyhow::Result<(Chains, Vec<ChainRun>)> {
    let chains = Chains::new(quick)?;
    let runs = RUNS
        .iter()
        .map(|&r| {
            tick(&format!("chain of {} {} h = {}", r.0.name(), r.1, r.3));
            chains.run(r, repeats)
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((chains, runs))
}

/// Progress increments of [`measure`].
pub fn runs() -> u64 {
    RUNS.len() as u64
}

/// The section of penalty.md.
pub(super) fn markdown(chains: &Chains, runs: &[ChainRun], repeats: usize) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## A chain of rods against a chain of stiff springs\n");
    let _ = writeln!(
        s,
        "20 particles of 0.05 kg, {LINK} m apart, top pinned, released from horizontal under \
         gravity: config/scenes/rod_chain.toml (19 rods, Witkin's constraint force; xpbd \
         projects them, default substeps) against config/bench/chain_1e6.toml (19 springs of \
         ks = 1e6 N/m, kd = 0.1). Link error: the largest | |x_i - x_i+1| - {LINK} m | after \
         any step over {} s (the free end whips round near t = 1.5 s); a run fails when the \
         blow-up guard fires (energy factor {GUARD_FACTOR}) or a step fails. Cost per simulated \
         second: steps / derivative evaluations / constraint CG iterations (/ Newton's CG \
         iterations) / wall time, the median of {repeats} runs (min-max) in us.\n",
        chains.seconds
    );
    let _ = writeln!(
        s,
        "| links | integrator | h (s) | largest link error (m) | unconverged steps | cost |\n\
         |---|---|---|---|---|---|"
    );
    for r in runs {
        let (error, cost) = match r.wall {
            Some(w) if !r.failed => (format!("{:.2e}", r.link_error), cost::show(r.work, w)),
            _ => ("fails".to_string(), "-".to_string()),
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {error} | {} | {cost} |",
            r.links.name(),
            r.method,
            r.label,
            r.unconverged
        );
    }
    let held = |links: Links| {
        runs.iter()
            .filter(move |r| r.links == links && !r.failed)
            .min_by(|a, b| a.link_error.total_cmp(&b.link_error))
    };
    if let (Some(rod), Some(spring)) = (held(Links::Rods), held(Links::Springs)) {
        let us = |r: &ChainRun| r.wall.map_or(f64::NAN, |w| w.median * 1e6);
        let _ = writeln!(
            s,
            "\nThe rods hold their length to {:.1e} m ({} at h = {}, {:.0} us a simulated \
             second); the best the springs do here is {:.1e} m ({} at h = {}, {:.0} us), {:.0} \
             times more.",
            rod.link_error,
            rod.method,
            rod.label,
            us(rod),
            spring.link_error,
            spring.method,
            spring.label,
            us(spring),
            spring.link_error / rod.link_error.max(f64::MIN_POSITIVE)
        );
    }
    s
}
