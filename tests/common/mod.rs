//! Shared builders and reference answers for the integration tests.
#![allow(dead_code)] // each test crate uses a different subset

use nalgebra::DMatrix;
use particled::sim::collide::Plane;
use particled::sim::force::{Force, Penalty, PenaltyShape, Targets};
use particled::sim::sparse::BlockSparse;
use particled::sim::system::{NamedForce, NamedPlane};
use particled::sim::{Method, ParticleSystem, Particles, Settings, Simulation, Vec3};

/// A named force, for brevity.
pub fn named(name: &str, force: Force) -> NamedForce {
    NamedForce {
        name: name.to_string(),
        force,
    }
}

/// A floor at y = 0 facing up.
pub fn floor(restitution: f64, rest_speed: f64) -> NamedPlane {
    NamedPlane {
        name: "floor".to_string(),
        plane: Plane {
            point: Vec3::zeros(),
            normal: Vec3::y(),
            restitution,
            friction: 0.0,
            rest_speed,
        },
    }
}

/// One free particle of mass `m` at (x0, 0, 0) with velocity (v0, 0, 0), held to the plane
/// x = 0 by a penalty force f = -k x - kd v (along x). Its x coordinate obeys exactly
/// x'' = -(k/m) x - (kd/m) x'; the other coordinates stay zero.
pub fn penalty_oscillator(m: f64, k: f64, kd: f64, x0: f64, v0: f64) -> ParticleSystem {
    let mut p = Particles::default();
    p.push(Vec3::new(x0, 0.0, 0.0), Vec3::new(v0, 0.0, 0.0), m, false);
    let force = Force::Penalty(Penalty {
        k,
        kd,
        shape: PenaltyShape::Plane {
            point: Vec3::zeros(),
            normal: Vec3::x(),
        },
        targets: Targets::All,
    });
    ParticleSystem::new(p, vec![named("hold", force)], vec![])
}

/// The unit-mass oscillator x'' + 2 zeta w x' + w^2 x = 0 with x(0) = x0, x'(0) = v0.
pub fn oscillator(w: f64, zeta: f64, x0: f64, v0: f64) -> ParticleSystem {
    penalty_oscillator(1.0, w * w, 2.0 * zeta * w, x0, v0)
}

/// Closed form of the underdamped oscillator (0 <= zeta < 1): (x(t), x'(t)).
pub fn damped_exact(w: f64, zeta: f64, x0: f64, v0: f64, t: f64) -> (f64, f64) {
    assert!((0.0..1.0).contains(&zeta), "underdamped only");
    let s = zeta * w; // decay rate
    let wd = w * (1.0 - zeta * zeta).sqrt(); // damped frequency
    let a = x0;
    let b = (v0 + s * x0) / wd;
    let (sin, cos) = (wd * t).sin_cos();
    let e = (-s * t).exp();
    let x = e * (a * cos + b * sin);
    let v = e * (-s * (a * cos + b * sin) + wd * (-a * sin + b * cos));
    (x, v)
}

/// A simulation with default settings.
pub fn simulation(system: ParticleSystem, method: Method, dt: f64) -> Simulation {
    Simulation::new(system, method, dt, Settings::default())
}

/// Steps `sim` `n` times, panicking with the step number on a failed step.
pub fn run(sim: &mut Simulation, n: usize) {
    for i in 0..n {
        if let Err(e) = sim.step() {
            panic!("step {i} of {} failed: {e}", sim.method());
        }
    }
}

/// A block-sparse matrix as a dense nalgebra matrix.
pub fn dense(m: &BlockSparse) -> DMatrix<f64> {
    let d = m.to_dense();
    DMatrix::from_fn(d.len(), d.len(), |r, c| d[r][c])
}

/// Least-squares slope of log(y) against log(x).
pub fn log_log_slope(xs: &[f64], ys: &[f64]) -> f64 {
    assert_eq!(xs.len(), ys.len());
    let lx: Vec<f64> = xs.iter().map(|x| x.ln()).collect();
    let ly: Vec<f64> = ys.iter().map(|y| y.ln()).collect();
    let n = lx.len() as f64;
    let mx = lx.iter().sum::<f64>() / n;
    let my = ly.iter().sum::<f64>() / n;
    let sxy: f64 = lx.iter().zip(&ly).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = lx.iter().map(|x| (x - mx) * (x - mx)).sum();
    sxy / sxx
}

/// SplitMix64: a small seeded generator for reproducible random configurations.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let u = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    }

    pub fn vec3(&mut self, lo: f64, hi: f64) -> Vec3 {
        Vec3::new(
            self.uniform(lo, hi),
            self.uniform(lo, hi),
            self.uniform(lo, hi),
        )
    }
}

/// The Python that runs the project's Python clients in the tests: `$PARTICLED_PYTHON` when
/// set (scripts/test sets it), else the checkout's `.venv/bin/python` (which scripts/test
/// makes). Fails the test, in one line, when there is neither.
pub fn python() -> std::path::PathBuf {
    if let Some(path) = std::env::var_os("PARTICLED_PYTHON").filter(|p| !p.is_empty()) {
        return path.into();
    }
    let venv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    if venv.exists() {
        return venv;
    }
    panic!("the Python test environment is missing: run scripts/test (it makes .venv)");
}
