//! The peer: ode_solvers' Dopri5, Dop853 and Rk4 on the same scenes, through the same
//! `ParticleSystem::derive`, measured the same way as particled's integrators.

use super::measure::{Point, Reference, Samples};
use super::metrics;
use super::suite::BenchScene;
use crate::sim::{ParticleSystem, Vec3};
use ode_solvers::{DVector, Dop853, Dopri5, OutputType, Rk4, System};
use std::cell::{Cell, RefCell};
use std::rc::Rc;
use std::time::Instant;

/// The peer's solvers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Solver {
    Dopri5,
    Dop853,
    Rk4,
}

impl Solver {
    pub const ALL: [Solver; 3] = [Solver::Dopri5, Solver::Dop853, Solver::Rk4];

    pub fn name(self) -> &'static str {
        match self {
            Solver::Dopri5 => "ode_solvers::Dopri5",
            Solver::Dop853 => "ode_solvers::Dop853",
            Solver::Rk4 => "ode_solvers::Rk4",
        }
    }

    pub fn is_adaptive(self) -> bool {
        !matches!(self, Solver::Rk4)
    }
}

/// A particle system seen as ode_solvers' y' = f(t, y), y = [x_0 .. x_n, v_0 .. v_n].
struct Adapter {
    system: RefCell<ParticleSystem>,
    x: RefCell<Vec<Vec3>>,
    v: RefCell<Vec<Vec3>>,
    a: RefCell<Vec<Vec3>>,
    /// derivEval calls, shared with the caller (the solver owns the adapter).
    evals: Rc<Cell<u64>>,
}

impl Adapter {
    fn new(system: ParticleSystem, evals: Rc<Cell<u64>>) -> Self {
        let n = system.len();
        Adapter {
            system: RefCell::new(system),
            x: RefCell::new(vec![Vec3::zeros(); n]),
            v: RefCell::new(vec![Vec3::zeros(); n]),
            a: RefCell::new(vec![Vec3::zeros(); n]),
            evals,
        }
    }
}

impl System<f64, DVector<f64>> for Adapter {
    fn system(&self, t: f64, y: &DVector<f64>, dy: &mut DVector<f64>) {
        self.evals.set(self.evals.get() + 1);
        let (mut x, mut v, mut a) = (
            self.x.borrow_mut(),
            self.v.borrow_mut(),
            self.a.borrow_mut(),
        );
        let n = x.len();
        let y = y.as_slice();
        for i in 0..n {
            x[i] = Vec3::new(y[3 * i], y[3 * i + 1], y[3 * i + 2]);
            let j = 3 * (n + i);
            v[i] = Vec3::new(y[j], y[j + 1], y[j + 2]);
        }
        self.system.borrow_mut().derive(t, &x, &v, &mut a);
        let dy = dy.as_mut_slice();
        for i in 0..n {
            dy[3 * i..3 * i + 3].copy_from_slice(v[i].as_slice());
            let j = 3 * (n + i);
            dy[j..j + 3].copy_from_slice(a[i].as_slice());
        }
    }
}

fn initial_state(system: &ParticleSystem) -> DVector<f64> {
    let mut y = vec![0.0; system.particles.dim()];
    system.particles.get_state(&mut y);
    DVector::from_vec(y)
}

/// A solver set up for one run, ready to integrate.
enum Prepared {
    Dopri5(Box<Dopri5<f64, DVector<f64>, Adapter>>),
    Dop853(Box<Dop853<f64, DVector<f64>, Adapter>>),
    Rk4(Box<Rk4<f64, DVector<f64>, Adapter>>),
}

/// Builds `solver` for `bs` at step or tolerance `value` (dense output at the sample
/// times), with the counter its derivative evaluations go to.
fn prepare(bs: &BenchScene, solver: Solver, value: f64) -> (Prepared, Rc<Cell<u64>>) {
    let system = bs.scene.system().clone();
    let y0 = initial_state(&system);
    let evals = Rc::new(Cell::new(0));
    let f = Adapter::new(system, evals.clone());
    let t0 = 0.0;
    let dx = bs.duration / bs.samples as f64;
    // Dense output pushes the point at x_end from the step *before* the one that reaches it
    // (extrapolating) whenever the pending output time is within 1e-9 of x_end. Ending a
    // hair past the last sample time makes that sample an ordinary interpolated one, from
    // the step that spans it.
    let t1 = bs.duration * (1.0 + 1e-7);
    // The controller particled's Dopri5 uses (safety 0.9, beta 0.04, factor in [0.2, 10]);
    // no step-count cap and no stiffness abort, which particled does not have either.
    let prepared = match solver {
        Solver::Dopri5 => Prepared::Dopri5(Box::new(Dopri5::from_param(
            f,
            t0,
            t1,
            dx,
            y0,
            value,
            value,
            0.9,
            0.04,
            0.2,
            10.0,
            t1 - t0,
            0.0,
            u32::MAX,
            u32::MAX,
            OutputType::Dense,
        ))),
        Solver::Dop853 => Prepared::Dop853(Box::new(Dop853::from_param(
            f,
            t0,
            t1,
            dx,
            y0,
            value,
            value,
            // Its own defaults (Hairer's DOP853: safety 0.9, no PI term, factor in
            // [0.333, 6]).
            0.9,
            0.0,
            0.333,
            6.0,
            t1 - t0,
            0.0,
            u32::MAX,
            u32::MAX,
            OutputType::Dense,
        ))),
        Solver::Rk4 => Prepared::Rk4(Box::new(Rk4::new(f, t0, y0, bs.duration, value))),
    };
    (prepared, evals)
}

/// Integrates; returns the wall time of the integration alone.
fn integrate(p: &mut Prepared) -> Result<f64, String> {
    let started = Instant::now();
    let r = match p {
        Prepared::Dopri5(s) => s.integrate().map(|_| ()),
        Prepared::Dop853(s) => s.integrate().map(|_| ()),
        Prepared::Rk4(s) => s.integrate().map(|_| ()),
    };
    let wall = started.elapsed().as_secs_f64();
    r.map(|_| wall).map_err(|e| e.to_string())
}

/// Positions and velocities at the sample times.
fn collect(p: &Prepared, bs: &BenchScene) -> Result<(Samples, Samples), String> {
    let (ts, ys) = match p {
        Prepared::Dopri5(s) => (s.x_out(), s.y_out()),
        Prepared::Dop853(s) => (s.x_out(), s.y_out()),
        Prepared::Rk4(s) => (s.x_out(), s.y_out()),
    };
    let n = bs.scene.system().len();
    let mut x = Samples::zeros(bs.samples, n);
    let mut v = Samples::zeros(bs.samples, n);
    let dx = bs.duration / bs.samples as f64;
    for k in 0..=bs.samples as usize {
        let t = k as f64 * dx;
        // The output point nearest to the sample time (dense output lands on it; Rk4's
        // steps divide the sample interval).
        let j = ts
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - t).abs().total_cmp(&(b.1 - t).abs()))
            .map(|(j, _)| j)
            .ok_or("no output")?;
        if (ts[j] - t).abs() > 1e-9 * bs.duration.max(1.0) {
            return Err(format!("no output at t = {t} (nearest {})", ts[j]));
        }
        let y = ys[j].as_slice();
        for i in 0..n {
            x.at_mut(k)[i] = Vec3::new(y[3 * i], y[3 * i + 1], y[3 * i + 2]);
            let j = 3 * (n + i);
            v.at_mut(k)[i] = Vec3::new(y[j], y[j + 1], y[j + 2]);
        }
    }
    Ok((x, v))
}

/// One solve, untimed: the sampled positions and the derivative count.
pub fn solve(bs: &BenchScene, solver: Solver, value: f64) -> Result<(Samples, u64), String> {
    let (mut p, evals) = prepare(bs, solver, value);
    integrate(&mut p)?;
    collect(&p, bs).map(|(x, _)| (x, evals.get()))
}

/// Measures the peer's `solver` at one sweep value, as `run::particled_point` does.
pub fn point(
    bs: &BenchScene,
    reference: &Reference,
    solver: Solver,
    value: f64,
    repeats: usize,
) -> Point {
    let param = if solver.is_adaptive() { "tol" } else { "dt" };
    let mut point = Point::skipped(bs, solver.name(), "ode_solvers", false, param, value, "");
    let (mut p, evals) = prepare(bs, solver, value);
    let result = integrate(&mut p).and_then(|wall| collect(&p, bs).map(|r| (wall, r)));
    let (warm, (samples, velocities)) = match result {
        Ok(r) => r,
        Err(e) => {
            point.status = format!("failed: {e}");
            return point;
        }
    };
    point.warmup = warm;
    point.deriv_evals = evals.get();
    // The same blow-up check as particled's runs, at the sample times.
    if let Some(b) = super::measure::blowup(bs, &samples, &velocities) {
        point.blew_up = true;
        point.status = format!("blowup: {b}");
        return point;
    }
    let pinned = &bs.scene.system().particles.pinned;
    (point.final_error, point.series_error) = samples.errors(&reference.samples, pinned);
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let (mut p, _) = prepare(bs, solver, value);
        match integrate(&mut p) {
            Ok(t) => times.push(t),
            Err(e) => {
                point.status = format!("failed: {e}");
                return point;
            }
        }
    }
    point.wall = Some(metrics::spread(&times));
    point.repeats = repeats;
    point.status = "ok".into();
    point
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::suite::suite;

    #[test]
    fn peer_solvers_match_the_oscillator_closed_form() {
        let bs = suite(true)
            .into_iter()
            .find(|s| s.name == "oscillator")
            .unwrap();
        for (solver, value) in [
            (Solver::Dopri5, 1e-10),
            (Solver::Dop853, 1e-10),
            (Solver::Rk4, 1e-3),
        ] {
            let (x, evals) = solve(&bs, solver, value).unwrap();
            assert!(evals > 0);
            for k in 0..x.count() {
                let t = bs.duration * k as f64 / bs.samples as f64;
                let exact = 1.0 + 0.5 * (10.0 * t).cos();
                let err = (x.at(k)[1].x - exact).abs();
                assert!(err < 1e-7, "{solver:?} at t = {t}: error {err:e}");
            }
        }
    }
}
