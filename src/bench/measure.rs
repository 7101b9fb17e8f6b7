//! What a bench measurement is made of, shared by particled's runs and the peer's: the
//! guard factor every run uses (and the guard run over sampled states, for the runs it
//! cannot watch step by step), sampled positions, the reference they are compared with, and
//! the measured point.

use super::metrics::{self, Spread};
use super::suite::BenchScene;
use crate::sim::guard::Guard;
use crate::sim::Vec3;

/// The blow-up guard's energy factor in every bench run: the daemon's default
/// `guard.energy_factor`, so that "blew up" means what it means for a running daemon.
pub const GUARD_FACTOR: f64 = 100.0;

/// Positions at the sample times t_k = k T / S, k = 0..=S, flattened (S + 1) x n.
#[derive(Clone, Debug)]
pub struct Samples {
    pub particles: usize,
    pub x: Vec<Vec3>,
}

impl Samples {
    pub fn zeros(samples: u64, particles: usize) -> Self {
        Samples {
            particles,
            x: vec![Vec3::zeros(); (samples as usize + 1) * particles],
        }
    }

    pub fn at(&self, k: usize) -> &[Vec3] {
        &self.x[k * self.particles..(k + 1) * self.particles]
    }

    pub fn at_mut(&mut self, k: usize) -> &mut [Vec3] {
        &mut self.x[k * self.particles..(k + 1) * self.particles]
    }

    pub fn count(&self) -> usize {
        self.x.len() / self.particles.max(1)
    }

    /// (final error, time-series error) against `reference`: RMS over free particles at
    /// the last sample, and the RMS over samples 1..=S of that.
    pub fn errors(&self, reference: &Samples, pinned: &[bool]) -> (f64, f64) {
        let s = self.count().min(reference.count());
        let per: Vec<f64> = (1..s)
            .map(|k| metrics::rms_error(self.at(k), reference.at(k), pinned))
            .collect();
        (per.last().copied().unwrap_or(f64::NAN), metrics::rms(&per))
    }
}

/// The trajectory errors are measured against, with its own estimated error.
#[derive(Clone, Debug)]
pub struct Reference {
    pub samples: Samples,
    /// How it was computed.
    pub method: String,
    /// How it was checked, and the estimated (final, time-series) error of the reference.
    pub check: String,
    pub error: (f64, f64),
    /// Seconds spent computing and checking it.
    pub wall: f64,
}

/// A measured work-precision point, one CSV row.
#[derive(Clone, Debug)]
pub struct Point {
    pub scene: String,
    pub solver: String,
    pub library: &'static str,
    pub implicit: bool,
    /// "dt" or "tol".
    pub param: &'static str,
    pub value: f64,
    pub final_error: f64,
    pub series_error: f64,
    /// None when the run blew up, failed or was skipped.
    pub wall: Option<Spread>,
    pub repeats: usize,
    pub deriv_evals: u64,
    pub cg_iters: u64,
    pub blew_up: bool,
    /// ok, blowup, failed: reason, or skipped: reason.
    pub status: String,
    /// Seconds the warm-up took (guard included): what the sweep's budget looks at.
    pub warmup: f64,
}

impl Point {
    pub fn skipped(
        bs: &BenchScene,
        solver: &str,
        library: &'static str,
        implicit: bool,
        param: &'static str,
        value: f64,
        why: &str,
    ) -> Point {
        Point {
            scene: bs.name.to_string(),
            solver: solver.to_string(),
            library,
            implicit,
            param,
            value,
            final_error: f64::NAN,
            series_error: f64::NAN,
            wall: None,
            repeats: 0,
            deriv_evals: 0,
            cg_iters: 0,
            blew_up: false,
            status: format!("skipped: {why}"),
            warmup: 0.0,
        }
    }

    pub fn is_ok(&self) -> bool {
        self.status == "ok"
    }
}

/// Runs particled's guard over sampled positions `x` and velocities `v` (the peer's and the
/// baseline's runs, which particled's guard cannot watch step by step).
pub fn blowup(bs: &BenchScene, x: &Samples, v: &Samples) -> Option<String> {
    let mut sim = bs.scene.build();
    let mut guard = Guard::new(&sim, GUARD_FACTOR);
    let dx = bs.duration / bs.samples as f64;
    let arrays = |s: &[Vec3]| s.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>();
    for k in 1..x.count() {
        sim.restore(k as u64, k as f64 * dx, &arrays(x.at(k)), &arrays(v.at(k)));
        if let Err(b) = guard.check(&sim, dx) {
            return Some(b.to_string());
        }
    }
    None
}
