//! Integrators against known answers: convergence orders, exact per-step energy factors,
//! stability of explicit Euler on a linear decay, adaptive tolerance, and stability
//! regions. (The course notes' rotation system is in tests/hard_cases/.)

mod common;

use common::{damped_exact, log_log_slope, named, oscillator, run, simulation};
use particled::sim::force::{Drag, Force, Targets};
use particled::sim::{Method, ParticleSystem, Particles, Settings, Simulation, Vec3};

// The damped test oscillator x'' + 2 zeta w x' + w^2 x = 0 (underdamped).
const W: f64 = 2.0;
const ZETA: f64 = 0.1;
const X0: f64 = 1.0;
const V0: f64 = 0.5;
const T_END: f64 = 4.0;

/// Phase-space error at the end of `steps` steps of size T_END / steps:
/// sqrt((x - x_exact)^2 + ((v - v_exact) / w)^2).
fn final_error(method: Method, steps: usize, settings: Settings) -> f64 {
    let h = T_END / steps as f64;
    let mut sim = Simulation::new(oscillator(W, ZETA, X0, V0), method, h, settings);
    run(&mut sim, steps);
    let (xe, ve) = damped_exact(W, ZETA, X0, V0, steps as f64 * h);
    let (x, v) = (sim.x()[0].x, sim.v()[0].x);
    ((x - xe).powi(2) + ((v - ve) / W).powi(2)).sqrt()
}

/// Fits the observed order over `steps` (each a step count over [0, T_END]) and checks it.
fn check_order(method: Method, steps: &[usize], settings: Settings, expect: f64, tol: f64) {
    let hs: Vec<f64> = steps.iter().map(|&n| T_END / n as f64).collect();
    let errs: Vec<f64> = steps
        .iter()
        .map(|&n| final_error(method, n, settings))
        .collect();
    let slope = log_log_slope(&hs, &errs);
    let shown: Vec<String> = hs
        .iter()
        .zip(&errs)
        .map(|(h, e)| format!("h {h:.3e}: {e:.3e}"))
        .collect();
    println!("{method}: slope {slope:.4}; {}", shown.join(", "));
    for w in errs.windows(2) {
        assert!(
            w[1] < w[0],
            "{method}: error did not fall with h: {shown:?}"
        );
    }
    assert!(
        (slope - expect).abs() <= tol,
        "{method}: fitted order {slope:.4}, expected {expect} +- {tol} ({shown:?})"
    );
}

#[test]
fn convergence_order_euler_is_1() {
    let steps = [2_000, 4_000, 8_000, 16_000, 32_000];
    check_order(Method::Euler, &steps, Settings::default(), 1.0, 0.1);
}

#[test]
fn convergence_order_symplectic_euler_is_1() {
    let steps = [2_000, 4_000, 8_000, 16_000, 32_000];
    check_order(
        Method::SymplecticEuler,
        &steps,
        Settings::default(),
        1.0,
        0.1,
    );
}

#[test]
fn convergence_order_midpoint_is_2() {
    let steps = [500, 1_000, 2_000, 4_000, 8_000];
    check_order(Method::Midpoint, &steps, Settings::default(), 2.0, 0.1);
}

#[test]
fn convergence_order_rk4_is_4() {
    // h w from 0.16 down to 0.02: errors from ~1e-5 to ~1e-9, far above round-off.
    let steps = [50, 100, 200, 400];
    check_order(Method::Rk4, &steps, Settings::default(), 4.0, 0.2);
}

#[test]
fn convergence_order_bdf2_is_2() {
    let settings = Settings {
        cg_tol: 1e-13,
        ..Settings::default()
    };
    let steps = [500, 1_000, 2_000, 4_000, 8_000];
    check_order(Method::Bdf2, &steps, settings, 2.0, 0.1);
}

#[test]
fn convergence_order_implicit_euler_is_1() {
    let settings = Settings {
        cg_tol: 1e-13,
        ..Settings::default()
    };
    let steps = [2_000, 4_000, 8_000, 16_000, 32_000];
    check_order(Method::ImplicitEuler, &steps, settings, 1.0, 0.1);
}

// ---------------------------------------------------------------------------------------
// Exact per-step energy facts on the undamped oscillator x'' = -w^2 x (unit mass).

const HO_W: f64 = 3.0;
const HO_H: f64 = 0.02;
const HO_STEPS: usize = 600;
const ENERGY_TOL: f64 = 1e-9;

/// Steps the undamped oscillator and hands (x, v) before and after every step to `check`.
fn undamped_steps(method: Method, mut check: impl FnMut(usize, (f64, f64), (f64, f64))) {
    let settings = Settings {
        cg_tol: 1e-14,
        ..Settings::default()
    };
    let sys = oscillator(HO_W, 0.0, 0.7, -1.1);
    let mut sim = Simulation::new(sys, method, HO_H, settings);
    for n in 0..HO_STEPS {
        let before = (sim.x()[0].x, sim.v()[0].x);
        sim.step().unwrap();
        let after = (sim.x()[0].x, sim.v()[0].x);
        // The system's own energy is half of w^2 x^2 + v^2 for unit mass and k = w^2.
        let e = HO_W * HO_W * after.0 * after.0 + after.1 * after.1;
        let total = sim.energy().total;
        assert!(
            (total - 0.5 * e).abs() <= 1e-12 * e,
            "energy() = {total}, expected {}",
            0.5 * e
        );
        check(n, before, after);
    }
}

fn ho_energy((x, v): (f64, f64)) -> f64 {
    HO_W * HO_W * x * x + v * v
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn explicit_euler_multiplies_energy_by_1_plus_h2w2_every_step() {
    let factor = 1.0 + HO_H * HO_H * HO_W * HO_W;
    let mut e0 = None;
    undamped_steps(Method::Euler, |n, before, after| {
        let (eb, ea) = (ho_energy(before), ho_energy(after));
        let e0 = *e0.get_or_insert(eb);
        assert!(
            rel(ea, factor * eb) <= ENERGY_TOL,
            "step {n}: E {eb} -> {ea}"
        );
        let cumulative = e0 * factor.powi(n as i32 + 1);
        assert!(
            rel(ea, cumulative) <= ENERGY_TOL,
            "step {n}: E {ea} vs {cumulative}"
        );
    });
}

#[test]
fn implicit_euler_divides_energy_by_1_plus_h2w2_every_step() {
    let factor = 1.0 + HO_H * HO_H * HO_W * HO_W;
    let mut e0 = None;
    undamped_steps(Method::ImplicitEuler, |n, before, after| {
        let (eb, ea) = (ho_energy(before), ho_energy(after));
        let e0 = *e0.get_or_insert(eb);
        assert!(
            rel(ea, eb / factor) <= ENERGY_TOL,
            "step {n}: E {eb} -> {ea}"
        );
        let cumulative = e0 / factor.powi(n as i32 + 1);
        assert!(
            rel(ea, cumulative) <= ENERGY_TOL,
            "step {n}: E {ea} vs {cumulative}"
        );
    });
}

/// This code's symplectic Euler updates the velocity first:
///   v1 = v0 - h w^2 x0,  x1 = x0 + h v1 = (1 - h^2 w^2) x0 + h v0.
/// Writing I = w^2 x^2 + v^2 + b x v and expanding I(x1, v1), the x0^2 coefficient is
///   w^2 (1 - h^2 w^2 + h^4 w^4) - b h w^2 (1 - h^2 w^2),
/// which equals w^2 only for b = -h w^2; with that b the x0 v0 coefficient is
///   -2 h^3 w^4 + b (1 - 2 h^2 w^2) = -h w^2 = b and the v0^2 coefficient is
///   1 + h^2 w^2 + b h = 1. So the exact invariant of this ordering is
///   I = w^2 x^2 + v^2 - h w^2 x v
/// (the position-first ordering conserves the one with + h w^2 x v instead).
#[test]
fn symplectic_euler_conserves_its_modified_energy_every_step() {
    let invariant = |(x, v): (f64, f64)| ho_energy((x, v)) - HO_H * HO_W * HO_W * x * v;
    let wrong_sign = |(x, v): (f64, f64)| ho_energy((x, v)) + HO_H * HO_W * HO_W * x * v;
    let mut i0 = None;
    let mut wrong_drift: f64 = 0.0;
    let mut wrong0 = None;
    undamped_steps(Method::SymplecticEuler, |n, before, after| {
        let i0 = *i0.get_or_insert(invariant(before));
        let w0 = *wrong0.get_or_insert(wrong_sign(before));
        assert!(
            rel(invariant(after), invariant(before)) <= ENERGY_TOL,
            "step {n}: I {} -> {}",
            invariant(before),
            invariant(after)
        );
        assert!(
            rel(invariant(after), i0) <= ENERGY_TOL,
            "step {n}: I drifted"
        );
        wrong_drift = wrong_drift.max(rel(wrong_sign(after), w0));
    });
    // The other sign (and plain E) oscillate at O(h w) relative: the sign is not a detail.
    assert!(
        wrong_drift > 1e-2,
        "the + h w^2 x v form stayed within {wrong_drift:e}"
    );
}

// ---------------------------------------------------------------------------------------
// Explicit Euler on the first-order decay v' = -k v (free particle, viscous drag, m = 1).

fn drag_decay(k: f64, h: f64, steps: usize) -> Vec<f64> {
    let v0 = 2.5;
    let mut p = Particles::default();
    p.push(Vec3::zeros(), Vec3::new(v0, 0.0, 0.0), 1.0, false);
    let drag = Force::Drag(Drag {
        kd: k,
        targets: Targets::All,
    });
    let sys = ParticleSystem::new(p, vec![named("drag", drag)], vec![]);
    let mut sim = simulation(sys, Method::Euler, h);
    let r = 1.0 - h * k;
    let mut out = vec![v0];
    for n in 1..=steps {
        sim.step().unwrap();
        let v = sim.v()[0].x;
        let expect = v0 * r.powi(n as i32);
        assert!(
            (v - expect).abs() <= 1e-12 * expect.abs(),
            "h k = {}: step {n}: v = {v:e}, (1 - h k)^n v0 = {expect:e}",
            h * k
        );
        out.push(v);
    }
    out
}

const DECAY_K: f64 = 4.0;

#[test]
fn explicit_euler_decay_is_monotone_below_h_1_over_k() {
    let vs = drag_decay(DECAY_K, 0.5 / DECAY_K, 60);
    for w in vs.windows(2) {
        assert!(w[1] > 0.0 && w[1] < w[0], "not a monotone decay: {w:?}");
    }
}

#[test]
fn explicit_euler_decay_oscillates_between_h_1_and_2_over_k() {
    let vs = drag_decay(DECAY_K, 1.5 / DECAY_K, 60);
    for w in vs.windows(2) {
        assert!(w[0] * w[1] < 0.0, "sign did not alternate: {w:?}");
        assert!(w[1].abs() < w[0].abs(), "magnitude did not decay: {w:?}");
    }
}

#[test]
fn explicit_euler_decay_explodes_above_h_2_over_k() {
    let vs = drag_decay(DECAY_K, 2.1 / DECAY_K, 60);
    for w in vs.windows(2) {
        assert!(w[0] * w[1] < 0.0, "sign did not alternate: {w:?}");
        assert!(w[1].abs() > w[0].abs(), "magnitude did not grow: {w:?}");
    }
    assert!(vs[60].abs() > 100.0 * vs[0].abs());
}

// ---------------------------------------------------------------------------------------
// Adaptive Dormand-Prince 5(4).

fn dopri5_run(w: f64, zeta: f64, dt: f64, t_end: f64, tol: f64) -> (f64, u64, u64) {
    let (x0, v0) = (1.0, 0.5);
    let mut sim = simulation(oscillator(w, zeta, x0, v0), Method::Dopri5, dt);
    sim.settings.rtol = tol;
    sim.settings.atol = tol;
    let steps = (t_end / dt).round() as usize;
    let (mut rejected, mut accepted) = (0, 0);
    for _ in 0..steps {
        let r = sim.step().unwrap();
        rejected += r.rejected as u64;
        accepted += r.substeps as u64;
    }
    let (xe, ve) = damped_exact(w, zeta, x0, v0, steps as f64 * dt);
    // Velocities are w times larger than positions: compare like with like.
    let err = (sim.x()[0].x - xe).abs().max((sim.v()[0].x - ve).abs() / w);
    (err, accepted, rejected)
}

#[test]
fn dopri5_meets_its_tolerance() {
    let mut last_err = f64::INFINITY;
    let mut last_work = 0;
    for e in 4..=10 {
        let tol = 10f64.powi(-e);
        let (err, accepted, rejected) = dopri5_run(W, ZETA, 0.5, 10.0, tol);
        println!("dopri5 tol {tol:.0e}: error {err:.3e}, substeps {accepted}, rejected {rejected}");
        assert!(err <= 10.0 * tol, "tol {tol:e}: error {err:e}");
        assert!(
            err < last_err,
            "tol {tol:e}: error {err:e} not below {last_err:e}"
        );
        assert!(
            accepted > last_work,
            "tol {tol:e}: no more substeps than a looser tol"
        );
        last_err = err;
        last_work = accepted;
    }
}

#[test]
fn dopri5_rejects_steps_on_a_stiff_oscillator_and_still_meets_tolerance() {
    let tol = 1e-6;
    let (err, accepted, rejected) = dopri5_run(40.0, 0.05, 1.0, 5.0, tol);
    println!("dopri5 stiff: error {err:.3e}, substeps {accepted}, rejected {rejected}");
    assert!(rejected > 0, "no rejections in {accepted} substeps");
    assert!(err <= 10.0 * tol, "error {err:e}");
}

// ---------------------------------------------------------------------------------------
// Stability regions. On a linear system a Runge-Kutta step multiplies the state by its
// stability polynomial R(z): on the decay v' = -k v by R(-h k), and on the oscillator (in
// the scaled coordinates (w x, v), where it is a complex multiplication) the energy
// w^2 x^2 + v^2 by |R(i h w)|^2.

fn stability_polynomial(method: Method, z: nalgebra::Complex<f64>) -> nalgebra::Complex<f64> {
    let one = nalgebra::Complex::new(1.0, 0.0);
    match method {
        Method::Euler => one + z,
        Method::Midpoint => one + z + z * z / 2.0,
        Method::Rk4 => one + z + z * z / 2.0 + z * z * z / 6.0 + z * z * z * z / 24.0,
        _ => unreachable!("not an explicit Runge-Kutta method"),
    }
}

/// One drag step at h k = `hk` multiplies v by exactly R(-h k).
fn decay_factor(method: Method, hk: f64) -> f64 {
    let k = 2.0;
    let mut p = Particles::default();
    p.push(Vec3::zeros(), Vec3::new(1.0, 0.0, 0.0), 1.0, false);
    let drag = Force::Drag(Drag {
        kd: k,
        targets: Targets::All,
    });
    let sys = ParticleSystem::new(p, vec![named("drag", drag)], vec![]);
    let mut sim = simulation(sys, method, hk / k);
    sim.step().unwrap();
    sim.v()[0].x
}

#[test]
fn real_axis_stability_limits_match_the_stability_polynomials() {
    // Euler and midpoint 2, RK4 2.7853 (docs/design.md, "Integrators: facts to test against").
    for (method, limit) in [
        (Method::Euler, 2.0),
        (Method::Midpoint, 2.0),
        (Method::Rk4, 2.7853),
    ] {
        for hk in [0.3, 1.0, 1.7, 0.99 * limit, 1.01 * limit, 3.5] {
            let r = decay_factor(method, hk);
            let expect = stability_polynomial(method, nalgebra::Complex::new(-hk, 0.0)).re;
            assert!(
                (r - expect).abs() <= 1e-12 * expect.abs().max(1e-3),
                "{method} at h k = {hk}: factor {r}, R(-hk) = {expect}"
            );
            let stable = hk < limit;
            assert_eq!(r.abs() < 1.0, stable, "{method} at h k = {hk}: factor {r}");
        }
    }
}

#[test]
fn imaginary_axis_energy_factor_is_the_stability_polynomial_modulus() {
    let w = 5.0;
    for (method, hws) in [
        // Euler and midpoint unstable for every h; RK4 stable up to 2 sqrt 2 (docs/design.md,
        // the same section).
        (Method::Euler, vec![0.01, 0.3, 1.0]),
        (Method::Midpoint, vec![0.01, 0.3, 1.0]),
        (
            Method::Rk4,
            vec![0.3, 1.0, 0.99 * 8f64.sqrt(), 1.01 * 8f64.sqrt()],
        ),
    ] {
        for hw in hws {
            let factor = stability_polynomial(method, nalgebra::Complex::new(0.0, hw)).norm_sqr();
            let mut sim = simulation(oscillator(w, 0.0, 0.3, -0.4), method, hw / w);
            let energy = |s: &Simulation| (w * s.x()[0].x).powi(2) + s.v()[0].x.powi(2);
            for step in 0..200 {
                let before = energy(&sim);
                sim.step().unwrap();
                let after = energy(&sim);
                assert!(
                    rel(after, factor * before) <= 1e-9,
                    "{method} at h w = {hw}, step {step}: E {before} -> {after}, |R|^2 = {factor}"
                );
            }
            let stable = method == Method::Rk4 && hw <= 8f64.sqrt();
            assert_eq!(
                factor <= 1.0,
                stable,
                "{method} at h w = {hw}: |R|^2 = {factor}"
            );
        }
    }
}

#[test]
fn symplectic_euler_is_stable_below_h_w_2_and_unstable_above() {
    let w = 5.0;
    for (hw, stable) in [(1.98, true), (2.02, false)] {
        let mut sim = simulation(
            oscillator(w, 0.0, 1.0, 0.0),
            Method::SymplecticEuler,
            hw / w,
        );
        let mut peak: f64 = 0.0;
        for _ in 0..2_000 {
            sim.step().unwrap();
            peak = peak.max(sim.x()[0].x.abs());
        }
        // Below the limit the orbit is an ellipse whose extent is bounded by 1 / sqrt(1 - (hw/2)^2).
        let bound = 1.0 / (1.0 - (hw / 2.0f64).powi(2)).sqrt();
        if stable {
            assert!(
                peak <= bound * (1.0 + 1e-9),
                "h w = {hw}: |x| reached {peak}, bound {bound}"
            );
        } else {
            assert!(peak > 1e6, "h w = {hw}: |x| only reached {peak}");
        }
    }
}
