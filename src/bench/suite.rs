//! The benchmark suite: the scenes (config/bench/*.toml, built into the binary), how long
//! each runs, and the step sizes and tolerances each integrator sweeps.

use crate::sim::{Method, Scene, Vec3};

/// What a run's error is measured against.
#[derive(Clone, Copy, Debug)]
pub enum ReferenceKind {
    /// A closed form: the free particles' positions at time t.
    Analytic(fn(f64, &mut [Vec3])),
    /// Dormand-Prince at rtol = atol = `tol` with ticks of `T / ticks`, cross-checked by a
    /// second solve (ode_solvers' Dop853 at `check_tol`; for scenes with planes, the same
    /// solve with ticks half as long).
    Adaptive {
        ticks: u64,
        tol: f64,
        check_tol: f64,
    },
}

/// One scene of the suite and its sweeps.
#[derive(Clone, Debug)]
pub struct BenchScene {
    pub name: &'static str,
    pub scene: Scene,
    /// Simulated time of every run (s).
    pub duration: f64,
    /// Sample times for the time-series error: `samples` equal intervals of the duration.
    pub samples: u64,
    /// Fixed-step methods take `duration / n` for each n here (multiples of `samples`),
    /// coarse to fine.
    pub steps: Vec<u64>,
    /// The adaptive method's tolerances (rtol = atol), loose to tight.
    pub tolerances: Vec<f64>,
    /// The adaptive method's tick count over the duration: the step between the contact
    /// passes and commands, inside which it chooses its own substeps.
    pub adaptive_ticks: u64,
    pub reference: ReferenceKind,
    /// Run ode_solvers' solvers here too.
    pub peer: bool,
    /// Whether the report looks for the error level at which implicit integrators overtake
    /// explicit ones.
    pub stiff: bool,
    /// What the reference means here, for the report.
    pub note: &'static str,
    /// The step at which particled's rk4 and symplectic Euler are timed against the baseline
    /// (`bench::tax`): inside both methods' stability limits, so that their states stay
    /// finite however long they run (a fixed-step method's cost does not depend on h).
    pub cost_dt: f64,
}

impl BenchScene {
    /// Fixed steps or tolerances for one method, in sweep order.
    pub fn sweep(&self, method: Method) -> Vec<f64> {
        if method.is_adaptive() {
            self.tolerances.clone()
        } else {
            self.steps
                .iter()
                .map(|&n| self.duration / n as f64)
                .collect()
        }
    }

    /// Configured points for particled's integrators (every method in `Method::ALL`).
    pub fn particled_points(&self) -> usize {
        Method::ALL.iter().map(|&m| self.sweep(m).len()).sum()
    }

    /// Configured points for the peer solvers (0 where they do not run).
    pub fn peer_points(&self) -> usize {
        if self.peer && cfg!(feature = "peer") {
            // Rk4 sweeps the steps, Dopri5 and Dop853 the tolerances.
            self.steps.len() + 2 * self.tolerances.len()
        } else {
            0
        }
    }

    /// Configured points for the baseline (`bench::baseline`): its RK4 and symplectic Euler over
    /// the same steps as particled's.
    pub fn baseline_points(&self) -> usize {
        2 * self.steps.len()
    }

    pub fn points(&self) -> usize {
        self.particled_points() + self.peer_points() + self.baseline_points()
    }
}

/// The oscillator's particle: x(t) = 1 + 0.5 cos(10 t) along x (w = sqrt(100 / 1)),
/// released at rest from 0.5 beyond the rest length; the anchor is pinned at the origin.
fn oscillator_exact(t: f64, x: &mut [Vec3]) {
    x[0] = Vec3::zeros();
    x[1] = Vec3::new(1.0 + 0.5 * (10.0 * t).cos(), 0.0, 0.0);
}

fn scene(text: &str, file: &str) -> Scene {
    // The suite's scenes are part of the program; one that does not parse is a bug here.
    Scene::parse(text, file).unwrap_or_else(|e| panic!("bench scene {file}: {e}"))
}

/// n = base * 2^k for k in 0..count.
fn doubling(base: u64, count: u32) -> Vec<u64> {
    (0..count).map(|k| base << k).collect()
}

fn decades(from: i32, to: i32) -> Vec<f64> {
    (from..=to).map(|k| 10f64.powi(-k)).collect()
}

/// The suite; `quick` keeps every scene but fewer, coarser points.
pub fn suite(quick: bool) -> Vec<BenchScene> {
    let tol_tight = if quick { 8 } else { 12 };
    // Points per fixed-step sweep: quick drops the finest ones.
    let count = |full: u32, quick_count: u32| if quick { quick_count } else { full };
    vec![
        BenchScene {
            name: "oscillator",
            scene: scene(
                include_str!("../../config/bench/oscillator.toml"),
                "config/bench/oscillator.toml",
            ),
            duration: 2.0,
            samples: 20,
            steps: doubling(20, count(15, 7)),
            tolerances: decades(2, tol_tight),
            adaptive_ticks: 20,
            reference: ReferenceKind::Analytic(oscillator_exact),
            peer: true,
            stiff: false,
            note: "analytic: x(t) = 1 + 0.5 cos(10 t)",
            cost_dt: 1e-3,
        },
        BenchScene {
            name: "particle_on_line",
            scene: scene(
                include_str!("../../config/bench/particle_on_line.toml"),
                "config/bench/particle_on_line.toml",
            ),
            duration: 2.0,
            samples: 20,
            steps: doubling(20, count(14, 7)),
            tolerances: decades(2, tol_tight),
            adaptive_ticks: 20,
            reference: ReferenceKind::Adaptive {
                ticks: 20,
                tol: 1e-12,
                check_tol: 1e-13,
            },
            peer: false,
            stiff: false,
            note: "dopri5 at 1e-12, cross-checked by ode_solvers Dop853 at 1e-13",
            cost_dt: 1e-3,
        },
        BenchScene {
            name: "chain_1e4",
            scene: scene(
                include_str!("../../config/bench/chain_1e4.toml"),
                "config/bench/chain_1e4.toml",
            ),
            duration: 1.0,
            samples: 20,
            steps: doubling(20, count(14, 7)),
            tolerances: decades(2, tol_tight),
            adaptive_ticks: 20,
            reference: ReferenceKind::Adaptive {
                ticks: 20,
                tol: 1e-12,
                check_tol: 1e-13,
            },
            peer: true,
            stiff: true,
            note: "dopri5 at 1e-12, cross-checked by ode_solvers Dop853 at 1e-13",
            cost_dt: 1e-4,
        },
        BenchScene {
            name: "chain_1e6",
            scene: scene(
                include_str!("../../config/bench/chain_1e6.toml"),
                "config/bench/chain_1e6.toml",
            ),
            duration: 1.0,
            samples: 20,
            steps: doubling(20, count(16, 8)),
            tolerances: decades(2, tol_tight),
            adaptive_ticks: 20,
            reference: ReferenceKind::Adaptive {
                ticks: 20,
                tol: 1e-12,
                check_tol: 1e-13,
            },
            peer: true,
            stiff: true,
            note: "dopri5 at 1e-12, cross-checked by ode_solvers Dop853 at 1e-13",
            cost_dt: 1e-5,
        },
        BenchScene {
            name: "cloth",
            scene: scene(
                include_str!("../../config/bench/cloth.toml"),
                "config/bench/cloth.toml",
            ),
            duration: 0.5,
            samples: 5,
            steps: doubling(15, count(10, 5)),
            tolerances: decades(2, if quick { 6 } else { 10 }),
            adaptive_ticks: 10,
            // Dop853 needs far more evaluations than dopri5 here at tight tolerances
            // (1.2e5 at 1e-11 against 2.7e4 for dopri5 at 1e-12): check it at a looser one,
            // whose difference from the reference is then an upper bound on its error.
            reference: ReferenceKind::Adaptive {
                ticks: 10,
                tol: if quick { 1e-10 } else { 1e-12 },
                check_tol: if quick { 1e-8 } else { 1e-10 },
            },
            peer: false,
            stiff: true,
            note: "dopri5 at 1e-12 (1e-10 with --quick), cross-checked by ode_solvers Dop853 at \
                   1e-10 (1e-8 with --quick)",
            cost_dt: 1e-4,
        },
        BenchScene {
            name: "bouncing",
            scene: scene(
                include_str!("../../config/bench/bouncing.toml"),
                "config/bench/bouncing.toml",
            ),
            duration: 2.0,
            samples: 20,
            steps: doubling(20, count(13, 7)),
            tolerances: decades(2, tol_tight),
            adaptive_ticks: 2000,
            reference: ReferenceKind::Adaptive {
                ticks: 200_000,
                tol: 1e-12,
                check_tol: 1e-12,
            },
            peer: false,
            stiff: false,
            note: "contacts are resolved at tick ends, so the reference (dopri5 at 1e-12 with \
                   ticks of 1e-5 s) carries a contact-timing error of order speed x tick; it is \
                   estimated against the same solve with ticks of 5e-6 s",
            cost_dt: 1e-3,
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn oscillator_closed_form_matches_the_scene() {
        let s = &suite(true)[0];
        let sys = s.scene.system();
        let mut x = vec![Vec3::zeros(); 2];
        oscillator_exact(0.0, &mut x);
        assert_eq!(x, sys.particles.x);
        assert!(sys.particles.pinned[0] && !sys.particles.pinned[1]);
    }

    #[test]
    fn fixed_steps_divide_the_sample_interval() {
        for s in suite(false) {
            assert!(s.steps.iter().all(|n| n % s.samples == 0), "{}", s.name);
            assert_eq!(s.adaptive_ticks % s.samples, 0, "{}", s.name);
            if let ReferenceKind::Adaptive { ticks, .. } = s.reference {
                assert_eq!(ticks % s.samples, 0, "{}", s.name);
            }
        }
    }

    #[test]
    fn the_cloth_is_at_least_32_by_32_and_the_chains_have_20_particles() {
        let all = suite(false);
        let find = |n: &str| all.iter().find(|s| s.name == n).unwrap();
        assert!(find("cloth").scene.system().len() >= 32 * 32);
        assert_eq!(find("chain_1e4").scene.system().len(), 20);
        assert_eq!(find("chain_1e6").scene.system().len(), 20);
    }
}
