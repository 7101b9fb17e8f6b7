//! The hard cases: stability limits met to the second decimal, stiff systems at interactive
//! step sizes, explosions caught by the run's own blow-up check, long-run energy behaviour,
//! and work against precision. One test per case; each prints what it measured.

#[path = "../common/mod.rs"]
mod common;
mod contact;
mod never_give_up;

use common::{damped_exact, log_log_slope, named, oscillator, penalty_oscillator, simulation};
use particled::headless::load_scene;
use particled::sim::force::{Drag, Force, Targets};
use particled::sim::guard::{Blowup, Guard};
use particled::sim::params::Value;
use particled::sim::{Method, ParticleSystem, Particles, Scene, Settings, Simulation, Vec3};
use std::path::Path;

/// The guard's allowed energy excess, in multiples of the scene's energy scale (the
/// daemon's default).
const FACTOR: f64 = 100.0;

fn scene(name: &str) -> Scene {
    load_scene(&Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenes/{name}.toml")))
        .unwrap()
}

/// Steps `sim` `steps` times under a guard; the first blow-up it flags, if any, with the
/// number of steps taken.
fn guarded_run(sim: &mut Simulation, steps: usize) -> Option<(usize, Blowup)> {
    let mut guard = Guard::new(sim, FACTOR);
    for n in 1..=steps {
        sim.step()
            .unwrap_or_else(|e| panic!("{}: step {n} failed: {e}", sim.method()));
        if let Err(b) = guard.check(sim, sim.dt()) {
            return Some((n, b));
        }
    }
    None
}

/// Asserts that the guard flagged a run by its energy growth, with a finite state.
fn assert_caught(what: &str, sim: &Simulation, caught: Option<(usize, Blowup)>) -> usize {
    match caught {
        Some((n, Blowup::EnergyGrowth { energy, .. })) => {
            assert!(energy.is_finite(), "{what}: energy {energy} at step {n}");
            let finite = sim
                .x()
                .iter()
                .chain(sim.v())
                .all(|p| p.iter().all(|c| c.is_finite()));
            assert!(
                finite,
                "{what}: the state was already non-finite at step {n}"
            );
            n
        }
        other => panic!("{what}: expected the guard to flag energy growth, got {other:?}"),
    }
}

const RELEASE: &str = "released from horizontal";

/// Builds a simulation of one system with the given integrator.
type Build<'a> = dyn Fn(Method) -> Simulation + 'a;

/// The 20-particle chain scene (released from horizontal, kd 0.1) with spring stiffness `ks`.
fn chain(method: Method, h: f64, ks: f64) -> Simulation {
    let mut sim = scene("chain").build_with(Some(method), Some(h));
    sim.set_params(&[("chain.ks".into(), Value::Float(ks))])
        .unwrap();
    sim
}

/// Mass per chain particle and the smallest energy scale of the chain: m g times its length.
const CHAIN_MASS: f64 = 0.05;
const CHAIN_SCALE: f64 = 20.0 * CHAIN_MASS * 9.81 * 0.95;

// ---------------------------------------------------------------------------------------

/// On x' = -k x one RK4 step multiplies x by R(-h k) = 1 - z + z^2/2 - z^3/6 + z^4/24 with
/// z = h k; the real-axis limit is h k = 2.7853. 1000 steps: at h k = 2.78, R = 0.99209 and
/// x falls to R^1000 = 3.6e-4 of its start; at h k = 2.79, R = 1.00712 and x grows by
/// R^1000 = 1.2e3. Checked against R^n to 1e-9 relative at every step.
#[test]
fn rk4_on_decay_decays_at_hk_2_78_and_grows_past_1e3_at_hk_2_79() {
    let k = 4.0;
    for (hk, decays) in [(2.78, true), (2.79, false)] {
        let mut p = Particles::default();
        p.push(Vec3::zeros(), Vec3::new(1.0, 0.0, 0.0), 1.0, false);
        let drag = Force::Drag(Drag {
            kd: k,
            targets: Targets::All,
        });
        let sys = ParticleSystem::new(p, vec![named("drag", drag)], vec![]);
        let mut sim = simulation(sys, Method::Rk4, hk / k);
        let z: f64 = hk;
        let r = 1.0 - z + z * z / 2.0 - z.powi(3) / 6.0 + z.powi(4) / 24.0;
        for n in 1..=1000 {
            sim.step().unwrap();
            let expect = r.powi(n);
            let x = sim.v()[0].x;
            assert!(
                (x - expect).abs() <= 1e-9 * expect,
                "h k = {hk}, step {n}: {x:e} vs R^n = {expect:e} (tolerance 1e-9 relative)"
            );
        }
        let end = sim.v()[0].x;
        println!("rk4 decay at h k = {hk}: R = {r:.6}, x(1000) / x(0) = {end:.4e}");
        if decays {
            assert!(
                end < 1e-3,
                "h k = {hk}: x(1000) = {end:e}, expected below 1e-3"
            );
        } else {
            assert!(
                end > 1e3,
                "h k = {hk}: x(1000) = {end:e}, expected past 1e3"
            );
        }
    }
}

/// A stiff undamped spring, m = 1, k = 1e4 (w = 100 rad/s), x0 = 1, for 10 s.
/// Symplectic Euler is stable for h w < 2: at h = 0.019 its orbit is an ellipse with
/// |x| <= 1 / sqrt(1 - (h w / 2)^2) = 3.20 (checked to 1e-9); at h = 0.021 the guard flags it.
/// RK4 is stable on the imaginary axis for h w <= 2 sqrt 2 = 2.83: at h = 0.028,
/// |R(i h w)|^2 = 0.866 and the energy never rises (to 1e-9 relative); at h = 0.029,
/// |R|^2 = 1.42 and the guard flags it. Explicit Euler multiplies w^2 x^2 + v^2 by exactly
/// 1 + h^2 w^2 every step (to 1e-9 relative) at every h tried, from 1e-4 (a growth of 1e-4 a
/// step) to 0.021.
#[test]
fn stiff_spring_symplectic_euler_and_rk4_limits_and_explicit_euler_growth() {
    let (m, k): (f64, f64) = (1.0, 1e4);
    let w = (k / m).sqrt();
    let energy = |s: &Simulation| (w * s.x()[0].x).powi(2) + s.v()[0].x.powi(2);
    let spring = || penalty_oscillator(m, k, 0.0, 1.0, 0.0);
    let steps = |h: f64| (10.0 / h).round() as usize;

    // Symplectic Euler.
    let h = 0.019;
    let mut sim = simulation(spring(), Method::SymplecticEuler, h);
    let bound = 1.0 / (1.0 - (h * w / 2.0).powi(2)).sqrt();
    let mut peak: f64 = 0.0;
    for _ in 0..steps(h) {
        sim.step().unwrap();
        peak = peak.max(sim.x()[0].x.abs());
    }
    println!("symplectic euler h = {h}: |x| peak {peak:.4}, bound {bound:.4}");
    assert!(
        peak <= bound * (1.0 + 1e-9),
        "h = {h}: |x| reached {peak}, bound {bound} (tolerance 1e-9 relative)"
    );
    let mut sim = simulation(spring(), Method::SymplecticEuler, 0.019);
    assert_eq!(
        guarded_run(&mut sim, steps(0.019)),
        None,
        "h = 0.019 flagged"
    );
    let mut sim = simulation(spring(), Method::SymplecticEuler, 0.021);
    let caught = guarded_run(&mut sim, steps(0.021));
    let n = assert_caught("symplectic euler h = 0.021", &sim, caught);
    println!(
        "symplectic euler h = 0.021: flagged at step {n} of {}",
        steps(0.021)
    );

    // RK4.
    let h = 0.028;
    let mut sim = simulation(spring(), Method::Rk4, h);
    let e0 = energy(&sim);
    let mut prev = e0;
    for n in 0..steps(h) {
        sim.step().unwrap();
        let e = energy(&sim);
        assert!(
            e <= prev * (1.0 + 1e-9),
            "rk4 h = {h}, step {n}: energy rose {prev} -> {e} (tolerance 1e-9 relative)"
        );
        prev = e;
    }
    println!("rk4 h = {h}: E(10 s) / E0 = {:.3e}", prev / e0);
    let mut sim = simulation(spring(), Method::Rk4, 0.028);
    assert_eq!(
        guarded_run(&mut sim, steps(0.028)),
        None,
        "h = 0.028 flagged"
    );
    let mut sim = simulation(spring(), Method::Rk4, 0.029);
    let caught = guarded_run(&mut sim, steps(0.029));
    let n = assert_caught("rk4 h = 0.029", &sim, caught);
    println!("rk4 h = 0.029: flagged at step {n} of {}", steps(0.029));

    // Explicit Euler: (1 + h^2 w^2) a step, at any h.
    for h in [1e-4, 1e-3, 0.01, 0.021] {
        let factor = 1.0 + h * h * w * w;
        let mut sim = simulation(spring(), Method::Euler, h);
        let e0 = energy(&sim);
        let n = steps(h).min(200);
        for step in 0..n {
            let before = energy(&sim);
            sim.step().unwrap();
            let after = energy(&sim);
            assert!(
                (after - factor * before).abs() <= 1e-9 * factor * before,
                "euler h = {h}, step {step}: E {before} -> {after}, factor {factor} \
                 (tolerance 1e-9 relative)"
            );
        }
        println!(
            "euler h = {h}: factor {factor}, E({n}) / E0 = {:.4e} = factor^{n}",
            energy(&sim) / e0
        );
    }
}

/// Implicit Euler on the chain with ks = 1e6 (fastest spring mode near
/// 2 sqrt(ks / m) = 8.9e3 rad/s), 2 s at each h: no step fails, the state stays finite,
/// and the mechanical energy (kinetic + spring + gravity potential, so gravity's work is
/// counted in it) never exceeds its start by more than 1e-9 of the chain's m g L. The
/// Newton cap is raised to 40 iterates: the first step at h = 0.1 (h w = 900) needs more
/// than the default 10.
#[test]
fn implicit_euler_on_the_very_stiff_chain_never_gains_energy_at_large_steps() {
    for h in [1e-3, 1e-2, 1.0 / 30.0, 0.1] {
        let mut sim = chain(Method::ImplicitEuler, h, 1e6);
        sim.settings.newton_max_iter = 40;
        let e0 = sim.energy().total;
        let mut highest = f64::NEG_INFINITY;
        let mut most_newton = 0;
        let steps = (2.0 / h).round() as usize;
        for n in 1..=steps {
            let r = sim
                .step()
                .unwrap_or_else(|e| panic!("h = {h}, step {n} failed: {e}"));
            most_newton = most_newton.max(r.newton_iters);
            let finite = sim
                .x()
                .iter()
                .chain(sim.v())
                .all(|p| p.iter().all(|c| c.is_finite()));
            assert!(finite, "h = {h}, step {n}: non-finite state");
            let e = sim.energy().total;
            assert!(
                e <= e0 + 1e-9 * CHAIN_SCALE,
                "h = {h}, step {n}: energy {e} above the start {e0} (tolerance 1e-9 m g L)"
            );
            highest = highest.max(e);
        }
        println!(
            "implicit euler chain ks 1e6 {RELEASE}, h = {h:.4}: E0 {e0:.4}, highest {highest:.4}, \
             E(2 s) {:.4} J; at most {most_newton} Newton iterates a step",
            sim.energy().total
        );
    }
}

/// particle_on_line with k = 1e6 (w = 1000 rad/s) and a pull of 1e3 N off the line: the
/// particle should settle at y = f / k = 1 mm. Both implicit integrators at h = 1/60
/// (h w = 16.7) keep |y| within f / k plus 10 % for 10 s and never trip the guard; every
/// fixed-step explicit integrator at the same h is far past its limit (h w = 16.7 against
/// at most 2.83) and the guard flags it by its energy growth within 100 steps, while its
/// state is still finite.
#[test]
fn particle_on_line_stiff_penalty_implicit_holds_and_explicit_is_caught() {
    let (k, f) = (1e6, 1e3);
    let setup = |method: Method| {
        let mut sim = scene("particle_on_line").build_with(Some(method), Some(1.0 / 60.0));
        sim.set_params(&[
            ("penalty.k".into(), Value::Float(k)),
            ("pull.force".into(), Value::Vec3([0.0, f, 0.0])),
        ])
        .unwrap();
        sim
    };
    for method in [Method::ImplicitEuler, Method::Bdf2] {
        let mut sim = setup(method);
        let mut guard = Guard::new(&sim, FACTOR);
        let mut farthest: f64 = 0.0;
        for n in 1..=600 {
            sim.step().unwrap();
            if let Err(b) = guard.check(&sim, sim.dt()) {
                panic!("{method}: flagged at step {n}: {b}");
            }
            let y = sim.x()[0].y.abs();
            farthest = farthest.max(y);
            assert!(
                y <= 1.1 * f / k,
                "{method}, step {n}: |y| = {y:e} beyond f / k + 10 % = {:e}",
                1.1 * f / k
            );
        }
        println!(
            "{method}: |y| at most {farthest:.4e} m (f / k = {:.1e} m)",
            f / k
        );
    }
    for method in [
        Method::Euler,
        Method::SymplecticEuler,
        Method::Midpoint,
        Method::Rk4,
    ] {
        let mut sim = setup(method);
        let caught = guarded_run(&mut sim, 10_000);
        let n = assert_caught(&format!("{method} on particle_on_line"), &sim, caught);
        println!("{method}: flagged at step {n}");
        assert!(
            n < 100,
            "{method}: flagged only at step {n} (expected within 100)"
        );
    }
}

/// The rotation scene (x'' = -x, unit mass and penalty) at h = 0.1, with E = x^2 + v^2
/// (twice the mechanical energy). Symplectic Euler conserves I = x^2 + v^2 - h x v, so over
/// 1e5 steps E stays in [I / (1 + h/2), I / (1 - h/2)] (to 1e-9), and the extremes of E over
/// the last tenth of the run match those over the first tenth to 1e-4 (no secular trend).
/// Explicit Euler multiplies E by 1 + h^2 = 1.01 every step: it rises at every step and
/// passes 1e8 E0 in 2000 steps. Implicit Euler divides it by 1.01: it falls at every step
/// and drops below 1e-8 E0.
#[test]
fn rotation_symplectic_euler_bounded_explicit_spirals_out_implicit_spirals_in() {
    let h = 0.1;
    let energies = |method: Method, steps: usize| {
        let mut sim = scene("rotation").build_with(Some(method), Some(h));
        let e = |s: &Simulation| 2.0 * s.energy().total;
        let mut out = vec![e(&sim)];
        for _ in 0..steps {
            sim.step().unwrap();
            out.push(e(&sim));
        }
        out
    };
    let steps = 100_000;
    let e = energies(Method::SymplecticEuler, steps);
    let tenth = steps / 10;
    let max_of = |s: &[f64]| s.iter().copied().fold(f64::MIN, f64::max);
    let min_of = |s: &[f64]| s.iter().copied().fold(f64::MAX, f64::min);
    let (first, last) = (&e[..tenth], &e[steps - tenth..]);
    let drift_max = (max_of(last) - max_of(first)).abs() / max_of(first);
    let drift_min = (min_of(last) - min_of(first)).abs() / min_of(first);
    println!(
        "rotation symplectic euler: E in [{:.6}, {:.6}] over {steps} steps, drift of max {drift_max:.2e}, of min {drift_min:.2e}",
        min_of(&e),
        max_of(&e)
    );
    assert!(
        drift_max < 1e-4 && drift_min < 1e-4,
        "secular trend: drift of max {drift_max:e}, of min {drift_min:e} (tolerance 1e-4)"
    );
    let i0 = e[0]; // x v = 0 at the start
    assert!(max_of(&e) <= i0 / (1.0 - h / 2.0) * (1.0 + 1e-9));
    assert!(min_of(&e) >= i0 / (1.0 + h / 2.0) * (1.0 - 1e-9));

    let out = energies(Method::Euler, 2_000);
    for w in out.windows(2) {
        assert!(w[1] > w[0], "explicit euler: energy did not grow: {w:?}");
    }
    println!(
        "rotation explicit euler: E(2000) / E0 = {:.3e}",
        out[2_000] / out[0]
    );
    assert!(out[2_000] > 1e8 * out[0], "1.01^2000 = 4.4e8 expected");

    let inward = energies(Method::ImplicitEuler, 2_000);
    for w in inward.windows(2) {
        assert!(w[1] < w[0], "implicit euler: energy did not fall: {w:?}");
    }
    println!(
        "rotation implicit euler: E(2000) / E0 = {:.3e}",
        inward[2_000] / inward[0]
    );
    assert!(
        inward[2_000] < 1e-8 * inward[0],
        "1.01^-2000 = 2.3e-9 expected"
    );
}

/// Work against precision on the damped oscillator (w = 2, zeta = 0.1, 4 s, analytic
/// answer): for every integrator, over a range of step sizes (tolerances for dopri5 and
/// dop853) in its
/// asymptotic range, the phase-space error falls at every increase of work (derivative
/// evaluations), and the fitted slope of log error against log work is minus the method's
/// order within 0.15 (0.6 for the adaptive dopri5 and dop853, whose work is not a fixed
/// power of their tolerance; dop853's may be up to 2.5 steeper: measured -9.9).
#[test]
fn work_precision_error_falls_with_work_at_each_methods_order() {
    let (w, zeta, x0, v0, t_end) = (2.0, 0.1, 1.0, 0.5, 4.0);
    let run = |method: Method, steps: usize, tol: f64| {
        let h = t_end / steps as f64;
        let settings = Settings {
            rtol: tol,
            atol: tol,
            cg_tol: 1e-14,
            ..Settings::default()
        };
        let mut sim = Simulation::new(oscillator(w, zeta, x0, v0), method, h, settings);
        let mut work = 0u64;
        for _ in 0..steps {
            work += sim.step().unwrap().deriv_evals as u64;
        }
        let (xe, ve) = damped_exact(w, zeta, x0, v0, steps as f64 * h);
        let err = ((sim.x()[0].x - xe).powi(2) + ((sim.v()[0].x - ve) / w).powi(2)).sqrt();
        (work as f64, err)
    };
    for method in Method::ALL {
        let points: Vec<(f64, f64)> = match method {
            Method::Dopri5 => (4..=9).map(|e| run(method, 4, 10f64.powi(-e))).collect(),
            Method::Dop853 => (4..=11).map(|e| run(method, 4, 10f64.powi(-e))).collect(),
            Method::Rk4 => [50, 100, 200, 400]
                .iter()
                .map(|&n| run(method, n, 1e-6))
                .collect(),
            Method::Midpoint | Method::Bdf2 => [500, 1_000, 2_000, 4_000]
                .iter()
                .map(|&n| run(method, n, 1e-6))
                .collect(),
            _ => [2_000, 4_000, 8_000, 16_000]
                .iter()
                .map(|&n| run(method, n, 1e-6))
                .collect(),
        };
        let (work, err): (Vec<f64>, Vec<f64>) = points.iter().copied().unzip();
        let slope = log_log_slope(&work, &err);
        let shown: Vec<String> = points
            .iter()
            .map(|(c, e)| format!("{c:.0} evals: {e:.3e}"))
            .collect();
        println!("{method}: slope {slope:.3}; {}", shown.join(", "));
        for p in points.windows(2) {
            assert!(
                p[1].0 > p[0].0 && p[1].1 < p[0].1,
                "{method}: error did not fall as work rose: {shown:?}"
            );
        }
        let order = method.order() as f64;
        let tol = if method.is_adaptive() { 0.6 } else { 0.15 };
        // dop853's error falls faster than its order here (measured -9.9 from 1e-4 to
        // 1e-11: its work grows as tol^-0.11 while its error follows tol), so only its
        // shallow side is held to the order.
        let steeper = if method == Method::Dop853 { 2.5 } else { tol };
        assert!(
            slope <= -order + tol && slope >= -order - steeper,
            "{method}: slope {slope:.3}, expected -{order} (-{steeper}, +{tol}) ({shown:?})"
        );
    }
}

/// The step of a 60 Hz interactive loop, h = 1/60, on two systems where it is beyond every
/// fixed-step explicit limit (the largest, RK4's, is h w = 2.83 on the imaginary axis and
/// 2.79 on the real one):
/// - the chain with ks = 1e6 (m = 0.05): a spring between two particles moving apart is a
///   Rayleigh quotient of M^-1 K of 2 ks / m, so w_max >= sqrt(2 ks / m) = 6.3e3 rad/s and
///   h w_max >= 105;
/// - the cloth scene with ks = 1e4 (m = 0.01, kd 0.2, wind): likewise
///   w_max >= sqrt(2 ks / m) = 1.4e3 rad/s, h w_max >= 23.6.
///
/// Both implicit integrators run 10 s of each without a failed step, with the pinned
/// particles fixed to the bit, and the guard never flags them. The cloth's Newton cap is
/// raised to 30 iterates: BDF2 takes up to 17 there, and at the default 10 its step 48 fails.
/// Every fixed-step
/// explicit integrator is flagged by the guard, by its energy growth with a finite state,
/// within 60 steps.
#[test]
fn sixty_hz_implicit_bounded_on_stiff_chain_and_cloth_explicit_caught() {
    let h = 1.0 / 60.0;
    let cloth = |method: Method| {
        let mut sim = scene("cloth").build_with(Some(method), Some(h));
        sim.set_params(&[("cloth.ks".into(), Value::Float(1e4))])
            .unwrap();
        sim.settings.newton_max_iter = 30;
        sim
    };
    let cases: [(&str, &Build<'_>, &str); 2] = [
        ("chain ks 1e6", &|m| chain(m, h, 1e6), "chain.ks"),
        ("cloth ks 1e4", &cloth, "cloth.ks"),
    ];
    for (name, build, ks_param) in cases {
        // The stiffness and the heaviest free particle of the system as built.
        let built = build(Method::ImplicitEuler);
        let ks = match built.get_param(ks_param) {
            Ok(Value::Float(ks)) => ks,
            other => panic!("{name}: {ks_param} is {other:?}"),
        };
        let p = &built.system.particles;
        let mass = (0..p.len())
            .filter(|&i| !p.pinned[i])
            .map(|i| p.mass[i])
            .fold(0.0, f64::max);
        let w_lower = (2.0 * ks / mass).sqrt();
        assert!(
            h * w_lower > 2.83,
            "{name}: h w_max >= {} only",
            h * w_lower
        );
        for method in [Method::ImplicitEuler, Method::Bdf2] {
            let mut sim = build(method);
            let pinned: Vec<(usize, Vec3)> = (0..sim.system.len())
                .filter(|&i| sim.system.particles.pinned[i])
                .map(|i| (i, sim.x()[i]))
                .collect();
            assert!(!pinned.is_empty());
            let mut guard = Guard::new(&sim, FACTOR);
            let e0 = sim.energy().total;
            let (mut most_newton, mut most_cg, mut highest) = (0, 0, f64::NEG_INFINITY);
            for n in 1..=600 {
                let r = sim
                    .step()
                    .unwrap_or_else(|e| panic!("{name} {method}: step {n} failed: {e}"));
                if let Err(b) = guard.check(&sim, sim.dt()) {
                    panic!("{name} {method}: flagged at step {n}: {b}");
                }
                for &(i, x) in &pinned {
                    assert_eq!(sim.x()[i], x, "{name} {method}: pinned particle {i} moved");
                }
                most_newton = most_newton.max(r.newton_iters);
                most_cg = most_cg.max(r.cg_iters);
                highest = highest.max(sim.energy().total);
            }
            println!(
                "{name} {method} at 60 Hz (h w_max >= {:.1}): E0 {e0:.4}, highest {highest:.4}, \
                 E(10 s) {:.4} J; at most {most_newton} Newton iterates, {most_cg} CG iterations a step",
                h * w_lower,
                sim.energy().total
            );
        }
        for method in [
            Method::Euler,
            Method::SymplecticEuler,
            Method::Midpoint,
            Method::Rk4,
        ] {
            let mut sim = build(method);
            let caught = guarded_run(&mut sim, 600);
            let n = assert_caught(&format!("{name} {method}"), &sim, caught);
            println!("{name} {method} at 60 Hz: flagged at step {n}");
            assert!(n <= 60, "{name} {method}: flagged only at step {n}");
        }
    }
}

/// The very stiff chain (ks = 1e6) released from horizontal, final positions at T = 1 s
/// against dopri5 at rtol = atol = 1e-12 (which agrees with dopri5 at 1e-11 to 1e-11 m RMS):
/// the second-order implicit integrator's RMS position error is at least 4 times below
/// implicit Euler's at h = 1e-4, 3e-4 and 1e-3.
#[test]
fn second_order_implicit_error_at_least_4x_below_implicit_euler_on_the_very_stiff_chain() {
    let t = 1.0;
    let reference = |tol: f64| {
        let mut sim = chain(Method::Dopri5, 1e-3, 1e6);
        sim.settings.rtol = tol;
        sim.settings.atol = tol;
        for _ in 0..(t / sim.dt()).round() as usize {
            sim.step().unwrap();
        }
        sim.x().to_vec()
    };
    let rms = |a: &[Vec3], b: &[Vec3]| {
        (a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).norm_squared())
            .sum::<f64>()
            / a.len() as f64)
            .sqrt()
    };
    let x_ref = reference(1e-12);
    let check = rms(&reference(1e-11), &x_ref);
    println!("reference: dopri5 1e-11 against 1e-12: {check:.2e} m RMS");
    assert!(check < 1e-11, "reference not converged: {check:e} m");
    for h in [1e-4, 3e-4, 1e-3] {
        let mut errors = [0.0; 2];
        for (e, method) in errors.iter_mut().zip([Method::ImplicitEuler, Method::Bdf2]) {
            let mut sim = chain(method, h, 1e6);
            // An accuracy study: Newton's tolerance well below the integrators' own error
            // (the interactive default, 1e-4 of the step's impulse, is not at h = 1e-4).
            sim.settings.newton_tol = 1e-7;
            let (mut cg, mut newton) = (0u64, 0u64);
            for _ in 0..(t / h).round() as usize {
                let r = sim.step().unwrap();
                cg += r.cg_iters as u64;
                newton += r.newton_iters as u64;
            }
            *e = rms(sim.x(), &x_ref);
            println!(
                "chain ks 1e6 h = {h:.0e} {method}: error {:.3e} m, {newton} Newton iterates, {cg} CG iterations",
                *e
            );
        }
        let ratio = errors[0] / errors[1];
        println!("h = {h:.0e}: implicit_euler / bdf2 = {ratio:.1}");
        assert!(
            ratio >= 4.0,
            "h = {h:e}: implicit euler {:.3e} m, bdf2 {:.3e} m: ratio {ratio:.2} below 4",
            errors[0],
            errors[1]
        );
    }
}
