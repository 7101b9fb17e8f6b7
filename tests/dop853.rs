//! DOP853 and the adaptive integrators' dense output, against the closed form of the
//! one-particle oscillator: the tolerance is met and the error follows it, eighth order at
//! fixed steps, the continuous extensions' orders (dopri5 4, dop853 7), ticks that
//! interpolate without changing the trajectory, restarts after edits, commands and
//! contacts, live switching, and failed steps that change nothing.

mod common;

use common::{damped_exact, log_log_slope, oscillator, simulation};
use particled::sim::integrate::{Dop853, Dopri5, Integrator};
use particled::sim::params::Value;
use particled::sim::{Method, ParticleSystem, Settings, StepError};

const W: f64 = 3.0;
const ZETA: f64 = 0.05;
const X0: f64 = 1.0;
const V0: f64 = 0.5;

fn settings(tol: f64) -> Settings {
    Settings {
        rtol: tol,
        atol: tol,
        ..Settings::default()
    }
}

fn sci(xs: &[f64]) -> String {
    let shown: Vec<String> = xs.iter().map(|x| format!("{x:.3e}")).collect();
    shown.join(", ")
}

/// Tolerances so loose that every substep is accepted.
fn accept_all() -> Settings {
    settings(1e10)
}

/// The distance of the particle's (x, v / w) from the closed form started at (x0, v0) after t.
fn error_from(sys: &ParticleSystem, x0: f64, v0: f64, t: f64) -> f64 {
    let (xe, ve) = damped_exact(W, ZETA, x0, v0, t);
    let p = &sys.particles;
    (p.x[0].x - xe).abs().max((p.v[0].x - ve).abs() / W)
}

/// `method` on the oscillator at rtol = atol = tol with ticks of `dt` up to `t_end`: the
/// final error and the derivative evaluations.
fn run(method: Method, tol: f64, dt: f64, t_end: f64) -> (f64, u64) {
    let mut sim = simulation(oscillator(W, ZETA, X0, V0), method, dt);
    sim.settings = settings(tol);
    let steps = (t_end / dt).round() as usize;
    let mut evals = 0;
    for _ in 0..steps {
        evals += sim.step().unwrap().deriv_evals as u64;
    }
    (error_from(&sim.system, X0, V0, sim.time()), evals)
}

/// At rtol = atol = 1e-4 .. 1e-12 (ticks of 0.1 s over 10 s, about 5 periods) dop853's
/// global error stays below 10 tol, falls with every decade, with more work at every decade, and falls like
/// tol: the log-log slope of error against tol is 1 within 0.25.
#[test]
fn dop853_meets_its_tolerance_and_its_error_follows_it() {
    let tols: Vec<f64> = (4..=12).map(|e| 10f64.powi(-e)).collect();
    let (mut errors, mut work) = (Vec::new(), Vec::new());
    for &tol in &tols {
        let (err, evals) = run(Method::Dop853, tol, 0.1, 10.0);
        println!("dop853 tol {tol:.0e}: error {err:.3e}, {evals} derivative evaluations");
        assert!(err <= 10.0 * tol, "tol {tol:e}: error {err:e}");
        errors.push(err);
        work.push(evals);
    }
    assert!(errors.windows(2).all(|w| w[1] < w[0]), "{errors:?}");
    assert!(work.windows(2).all(|w| w[1] > w[0]), "{work:?}");
    let slope = log_log_slope(&tols, &errors);
    println!("dop853: error against tol, slope {slope:.3}");
    assert!((slope - 1.0).abs() <= 0.25, "slope {slope}");
}

/// At a tight tolerance the eighth-order method needs fewer derivative evaluations than
/// dopri5, for a global error within 10 tol (1e-10 on the same ticks).
#[test]
fn dop853_beats_dopri5_at_a_tight_tolerance() {
    let (e8, w8) = run(Method::Dop853, 1e-10, 0.1, 10.0);
    let (e5, w5) = run(Method::Dopri5, 1e-10, 0.1, 10.0);
    println!("tol 1e-10: dop853 {e8:.2e} in {w8} evaluations, dopri5 {e5:.2e} in {w5}");
    assert!(w8 < w5, "dop853 {w8} evaluations, dopri5 {w5}");
    assert!(e8 <= 1e-9 && e5 <= 1e-9, "{e8:e}, {e5:e}");
}

/// Eighth order at fixed steps (`Dop853::fixed_substep`, controller off): the global error at
/// t = 4 s after steps of h w = 0.75, 0.375, 0.1875 falls by 2^8 per halving (ratios within
/// [180, 360], fitted slope 8 within 0.3), well above rounding.
#[test]
fn dop853_is_eighth_order_at_fixed_steps() {
    let t_end = 4.0;
    let hs: [f64; 3] = [0.25, 0.125, 0.0625];
    let mut errors = Vec::new();
    for h in hs {
        let mut sys = oscillator(W, ZETA, X0, V0);
        let mut dp = Dop853::new(1);
        let n = (t_end / h).round() as usize;
        for _ in 0..n {
            let r = dp.fixed_substep(&mut sys, h);
            assert_eq!((r.substeps, r.deriv_evals), (1, 12));
            sys.t += h;
        }
        errors.push(error_from(&sys, X0, V0, sys.t));
    }
    let ratios: Vec<f64> = errors.windows(2).map(|w| w[0] / w[1]).collect();
    let slope = log_log_slope(&hs, &errors);
    println!(
        "dop853 fixed steps: errors [{}], ratios {ratios:.1?}, slope {slope:.3}",
        sci(&errors)
    );
    assert!(errors[2] > 1e-13, "rounding dominates: {errors:?}");
    assert!(
        ratios.iter().all(|r| (180.0..=360.0).contains(r)),
        "{ratios:?}"
    );
    assert!((slope - 8.0).abs() <= 0.3, "slope {slope}");
}

/// One adaptive integrator under test, stepped directly.
enum Adaptive {
    Dopri5(Dopri5),
    Dop853(Dop853),
}

impl Adaptive {
    fn new(method: Method) -> Self {
        match method {
            Method::Dopri5 => Adaptive::Dopri5(Dopri5::new(1)),
            _ => Adaptive::Dop853(Dop853::new(1)),
        }
    }

    fn step(&mut self, sys: &mut ParticleSystem, h: f64, s: &Settings) -> u32 {
        let r = match self {
            Adaptive::Dopri5(i) => i.step(sys, h, s),
            Adaptive::Dop853(i) => i.step(sys, h, s),
        };
        sys.t += h;
        r.unwrap().deriv_evals
    }

    fn proposed(&self) -> f64 {
        match self {
            Adaptive::Dopri5(i) => i.proposed_step(),
            Adaptive::Dop853(i) => i.proposed_step(),
        }
        .unwrap()
    }
}

/// The interpolant's error at fraction `theta` of one whole substep of length about `l` (the
/// controller off): a first tick of l/f lands on one substep, whose end the system then
/// holds; the next substep is the controller's fastest growth of it, and a tick of theta of
/// that length falls inside it. Measured against the closed form from the state the
/// substep starts at, so that only the interpolant's own error is left. Returns the length
/// of the interpolated substep and the error.
fn dense_error(method: Method, l: f64, theta: f64) -> (f64, f64) {
    let mut sys = oscillator(W, ZETA, X0, V0);
    let mut dp = Adaptive::new(method);
    // Warm-up: a proposal longer than l, then back to the start (a restart: the next step's
    // first substep is that whole step).
    dp.step(&mut sys, 1.0, &accept_all());
    let mut sys = oscillator(W, ZETA, X0, V0);
    dp.step(&mut sys, l, &accept_all());
    let (x1, v1) = (sys.particles.x[0].x, sys.particles.v[0].x);
    let next = dp.proposed();
    let evals = dp.step(&mut sys, theta * next, &accept_all());
    assert!(evals > 0, "the tick took a new substep");
    (next, error_from(&sys, x1, v1, theta * next))
}

/// The continuous extensions' orders. The error of the interpolant inside one substep of
/// length L (at theta = 0.3, 0.5, 0.8) falls like L^5 for dopri5 (order 4) and L^8 for
/// dop853 (order 7): fitted slope within 0.4, over substeps halving from h w = 0.3 (dopri5)
/// and 2.4 (dop853).
#[test]
fn dense_output_has_the_expected_order() {
    let mut failures = Vec::new();
    for (method, l0, order) in [(Method::Dopri5, 0.01, 4.0), (Method::Dop853, 0.133, 7.0)] {
        for theta in [0.3, 0.5, 0.8] {
            let (mut ls, mut errors) = (Vec::new(), Vec::new());
            for k in 0..4 {
                let (l, e) = dense_error(method, l0 / 2f64.powi(k), theta);
                ls.push(l);
                errors.push(e);
            }
            let slope = log_log_slope(&ls, &errors);
            println!(
                "{method} dense output at theta {theta}: L [{}], errors [{}], \
                 slope {slope:.3}",
                sci(&ls),
                sci(&errors)
            );
            if errors[3] < 1e-14 || (slope - (order + 1.0)).abs() > 0.4 {
                failures.push(format!("{method} at theta {theta}: slope {slope}"));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

/// Ticks do not cut the substeps: a run with ticks of 0.01 s and the same run with one tick
/// of 1.99 s after the same first tick take the same substeps, so their states at t = 2 s
/// agree to rounding (1e-12), both within 10 tol of the closed form. The long tick takes many
/// substeps; most short ticks fall inside a substep taken before and cost no evaluation.
#[test]
fn ticks_interpolate_without_changing_the_trajectory() {
    for method in [Method::Dopri5, Method::Dop853] {
        let tol = 1e-9;
        let (mut fine, mut dp) = (oscillator(W, ZETA, X0, V0), Adaptive::new(method));
        let mut free_ticks = 0;
        for _ in 0..200 {
            if dp.step(&mut fine, 0.01, &settings(tol)) == 0 {
                free_ticks += 1;
            }
        }
        let (mut coarse, mut dp) = (oscillator(W, ZETA, X0, V0), Adaptive::new(method));
        dp.step(&mut coarse, 0.01, &settings(tol));
        let rest = 2.0 - coarse.t;
        assert!(dp.step(&mut coarse, rest, &settings(tol)) > 0);
        let (a, b) = (&fine.particles, &coarse.particles);
        let apart = (a.x[0] - b.x[0]).norm().max((a.v[0] - b.v[0]).norm() / W);
        let errors = (
            error_from(&fine, X0, V0, fine.t),
            error_from(&coarse, X0, V0, coarse.t),
        );
        println!(
            "{method}: ticks of 0.01 s against one of 1.99 s: {apart:.2e} apart, errors \
             {:.2e} and {:.2e}, {free_ticks} of 200 short ticks free",
            errors.0, errors.1
        );
        assert!((fine.t - coarse.t).abs() < 1e-12);
        assert!(apart <= 1e-12, "{method}: {apart:e} apart");
        assert!(
            errors.0 <= 10.0 * tol && errors.1 <= 10.0 * tol,
            "{errors:?}"
        );
        assert!(free_ticks > 50, "{method}: {free_ticks} free ticks");
    }
}

/// Deriv counts are honest: every tick's report matches the system's derivEval counter, for
/// ticks much shorter than a substep (most cost nothing) and much longer (many substeps).
#[test]
fn reported_derivative_evaluations_match_the_counter() {
    for method in [Method::Dopri5, Method::Dop853] {
        for dt in [0.002, 0.5] {
            let mut sim = simulation(oscillator(W, ZETA, X0, V0), method, dt);
            for n in 0..100 {
                let before = sim.system.counters.derive;
                let r = sim.step().unwrap();
                let used = sim.system.counters.derive - before;
                assert_eq!(
                    r.deriv_evals as u64, used,
                    "{method} dt {dt} tick {n}: {r:?}"
                );
            }
        }
    }
}

/// A state edited between steps is where the next step starts, whether the edit restarts the
/// integrator (a restore) or not (the state written straight into the system): after the
/// edit the run follows the closed form from the edited state, within 10 tol.
#[test]
fn an_edited_state_restarts_the_trajectory() {
    for method in [Method::Dopri5, Method::Dop853] {
        for restore in [false, true] {
            let tol = 1e-9;
            let mut sim = simulation(oscillator(W, ZETA, X0, V0), method, 0.01);
            sim.settings = settings(tol);
            for _ in 0..37 {
                sim.step().unwrap();
            }
            let (t, x1, v1) = (sim.time(), -0.3, 2.0);
            if restore {
                sim.restore(sim.tick(), t, &[[x1, 0.0, 0.0]], &[[v1, 0.0, 0.0]]);
            } else {
                sim.system.particles.x[0].x = x1;
                sim.system.particles.v[0].x = v1;
            }
            for _ in 0..100 {
                sim.step().unwrap();
            }
            let err = error_from(&sim.system, x1, v1, sim.time() - t);
            println!("{method}, edit by restore {restore}: error {err:.2e}");
            assert!(
                err <= 10.0 * tol,
                "{method} (restore {restore}): error {err:e}"
            );
        }
    }
}

/// A command restarts the trajectory: a constant force set mid-run takes effect from the tick
/// it was set at. With a force F on the unit mass the oscillator's rest point moves to
/// F / w^2; the run follows the closed form about it, within 10 tol.
#[test]
fn a_command_restarts_the_trajectory() {
    for method in [Method::Dopri5, Method::Dop853] {
        let tol = 1e-9;
        let mut sim = simulation(oscillator(W, ZETA, X0, V0), method, 0.01);
        sim.settings = settings(tol);
        for _ in 0..23 {
            sim.step().unwrap();
        }
        let (t, x1, v1) = (sim.time(), sim.x()[0].x, sim.v()[0].x);
        let f = 2.0;
        sim.set_constant_force("push", &[0], [f, 0.0, 0.0], None)
            .unwrap();
        for _ in 0..100 {
            sim.step().unwrap();
        }
        let rest = f / (W * W);
        let (xe, ve) = damped_exact(W, ZETA, x1 - rest, v1, sim.time() - t);
        let err = (sim.x()[0].x - rest - xe)
            .abs()
            .max((sim.v()[0].x - ve).abs() / W);
        println!("{method}: after the command, error {err:.2e}");
        assert!(err <= 10.0 * tol, "{method}: error {err:e}");
    }
}

/// Switching live to dop853 and away from it keeps the state, and the run goes on following
/// the closed form: rk4 (h = 0.01), then dop853 by the `integrator` parameter, then dopri5,
/// then dop853 again, 100 ticks each, within 1e-7 at every switch (rk4's own error is
/// 1.8e-8).
#[test]
fn switching_live_to_and_from_dop853() {
    let mut sim = simulation(oscillator(W, ZETA, X0, V0), Method::Rk4, 0.01);
    sim.settings = settings(1e-10);
    for name in ["rk4", "dop853", "dopri5", "dop853"] {
        let before = (sim.x().to_vec(), sim.v().to_vec());
        sim.set_params(&[("integrator".into(), Value::Str(name.into()))])
            .unwrap();
        assert_eq!(sim.method().name(), name);
        assert_eq!((sim.x().to_vec(), sim.v().to_vec()), before);
        for _ in 0..100 {
            sim.step().unwrap();
        }
        let err = error_from(&sim.system, X0, V0, sim.time());
        println!("after 100 ticks of {name}: error {err:.2e}");
        assert!(err <= 1e-7, "{name}: error {err:e}");
    }
    assert_eq!(
        Integrator::new(Method::Dop853, &sim.system).method(),
        Method::Dop853
    );
}

/// A failed step leaves the state as it was, including one that fails inside a trajectory
/// carried over from earlier ticks; the next step restarts from the system's state.
#[test]
fn a_failed_step_changes_nothing() {
    for method in [Method::Dopri5, Method::Dop853] {
        let mut sim = simulation(oscillator(W, ZETA, X0, V0), method, 0.05);
        sim.settings = settings(1e-6);
        for _ in 0..7 {
            sim.step().unwrap();
        }
        let (x, v, t, tick) = (sim.x().to_vec(), sim.v().to_vec(), sim.time(), sim.tick());
        sim.settings = Settings {
            max_substeps: 2,
            ..settings(1e-13)
        };
        sim.set_dt(0.5).unwrap();
        let err = sim.step().unwrap_err();
        assert_eq!(err, StepError::TooManySubsteps { limit: 2 }, "{method}");
        assert_eq!((sim.x(), sim.v()), (&x[..], &v[..]), "{method}");
        assert_eq!((sim.time(), sim.tick()), (t, tick));
        // Without a restart too: the failure drops the trajectory it carried.
        sim.settings = settings(1e-9);
        sim.set_dt(0.05).unwrap();
        for _ in 0..3 {
            sim.step().unwrap();
        }
        sim.settings = Settings {
            max_substeps: 1,
            ..settings(1e-14)
        };
        let mut failed = false;
        for _ in 0..50 {
            let (x, v) = (sim.x().to_vec(), sim.v().to_vec());
            if let Err(e) = sim.step() {
                assert_eq!(e, StepError::TooManySubsteps { limit: 1 });
                assert_eq!((sim.x(), sim.v()), (&x[..], &v[..]), "{method}");
                failed = true;
                break;
            }
        }
        assert!(failed, "{method}: no step failed");
        // A non-positive step is refused without touching the state.
        let mut sys = oscillator(W, ZETA, X0, V0);
        let before = sys.particles.clone();
        let r = match method {
            Method::Dopri5 => Dopri5::new(1).step(&mut sys, 0.0, &Settings::default()),
            _ => Dop853::new(1).step(&mut sys, 0.0, &Settings::default()),
        };
        assert!(matches!(r, Err(StepError::StepSizeUnderflow { .. })));
        assert_eq!(sys.particles.x, before.x);
        assert_eq!(sys.particles.v, before.v);
        // Back to sane settings, the run goes on from the system's state and is exact again.
        sim.settings = settings(1e-9);
        let (t, x1, v1) = (sim.time(), sim.x()[0].x, sim.v()[0].x);
        for _ in 0..40 {
            sim.step().unwrap();
        }
        let err = error_from(&sim.system, x1, v1, sim.time() - t);
        assert!(err <= 1e-8, "{method}: error {err:e} after the failures");
    }
}
