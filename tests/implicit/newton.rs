//! Newton's iterates: an implicit Euler step solves backward Euler to `newton_tol`, the
//! residual falls quadratically, a chain at rest takes one iterate, Newton at its cap takes the
//! best iterate and marks the step, and a scene's [run] table sets the Newton settings.

use crate::common::named;
use crate::{hanging_chain, CHAIN, G};
use particled::sim::force::{Force, JacobianMode, Springs};
use particled::sim::params::Value;
use particled::sim::{Method, ParticleSystem, Particles, Scene, Settings, Simulation, Vec3};

/// Residual of backward Euler, R = M (v1 - v0) - h f(t + h, x1, v1), over the free particles
/// of `before` stepped to `after`; and the scale the step's acceptance test uses,
/// max(|b|, |h f(x_lin, v_lin)|) with b = h (f0 + h df/dx v0) and (x_lin, v_lin) the
/// linearized step's result.
fn backward_euler_residual(before: &Simulation, after: &Simulation, h: f64) -> f64 {
    let mut sys = before.system.clone();
    let n = sys.len();
    let mut a = vec![Vec3::zeros(); n];
    sys.derive(before.time() + h, after.x(), after.v(), &mut a);
    let p = &sys.particles;
    (0..n)
        .filter(|&i| !p.pinned[i])
        .map(|i| (p.mass[i] * (after.v()[i] - before.v()[i]) - h * p.f[i]).norm_squared())
        .sum::<f64>()
        .sqrt()
}

fn linearized_scale(before: &Simulation, linear: &Simulation, h: f64) -> f64 {
    let mut sys = before.system.clone();
    let n = sys.len();
    let (x0, v0) = (before.x().to_vec(), before.v().to_vec());
    let mut a = vec![Vec3::zeros(); n];
    let (mut jx, mut jv) = (sys.jacobian_pattern(), sys.jacobian_pattern());
    sys.jacobian(
        before.time(),
        &x0,
        &v0,
        JacobianMode::Solver,
        &mut jx,
        &mut jv,
    );
    sys.derive(before.time(), &x0, &v0, &mut a);
    let mut jxv = vec![Vec3::zeros(); n];
    jx.mul(&v0, &mut jxv);
    let free: Vec<usize> = (0..n).filter(|&i| !sys.particles.pinned[i]).collect();
    let b: f64 = free
        .iter()
        .map(|&i| (h * (sys.particles.f[i] + h * jxv[i])).norm_squared())
        .sum::<f64>()
        .sqrt();
    sys.derive(before.time() + h, linear.x(), linear.v(), &mut a);
    let hf: f64 = free
        .iter()
        .map(|&i| (h * sys.particles.f[i]).norm_squared())
        .sum::<f64>()
        .sqrt();
    b.max(hf)
}

/// What a step of `implicit_euler` is: backward Euler to `newton_tol`, checked from the
/// outside on the 60 Hz chain mid-swing. The linearized step alone leaves a residual as large
/// as the step's own impulse there; Newton's is below 1e-6 of it.
#[test]
fn implicit_euler_steps_solve_backward_euler_on_the_chain() {
    let (n, spacing, mass, ks) = CHAIN;
    let h = 1.0 / 60.0;
    let settings = Settings {
        newton_tol: 1e-6,
        ..Settings::default()
    };
    let linearized = Settings {
        newton_max_iter: 1,
        ..settings
    };
    let mut sim = Simulation::new(
        hanging_chain(n, spacing, mass, ks),
        Method::ImplicitEuler,
        h,
        settings,
    );
    let mut least_linear: f64 = f64::INFINITY;
    for step in 0..240 {
        let before = sim.clone();
        let r = sim.step().unwrap();
        if step % 20 != 0 {
            continue;
        }
        let mut linear = before.clone();
        linear.settings = linearized;
        let lr = linear.step().unwrap();
        assert_eq!((lr.newton_iters, lr.deriv_evals), (1, 1));
        // derivEval at the start, at the start iterate, and at every trial point.
        assert_eq!(
            r.deriv_evals,
            r.newton_iters + 2 + r.line_search_backtracks,
            "step {step}"
        );
        assert!(r.converged, "step {step}: {r:?}");
        let scale = linearized_scale(&before, &linear, h);
        let newton = backward_euler_residual(&before, &sim, h) / scale;
        let lin = backward_euler_residual(&before, &linear, h) / scale;
        println!(
            "step {step}: {} Newton iterates, residual {newton:.2e}; linearized {lin:.2e}",
            r.newton_iters
        );
        // (The acceptance test adds a rounding floor, here below 1e-9 of the scale.)
        assert!(
            newton <= settings.newton_tol + 1e-9,
            "step {step}: residual {newton:e}"
        );
        least_linear = least_linear.min(lin);
    }
    assert!(
        least_linear > 0.1,
        "linearized residual only {least_linear:e}"
    );
}

/// A particle whirling on a spring, half a radian per step (h sqrt(ks / m) = 1): the
/// linearized step stretches the spring by the rotation, and Newton then removes the residual
/// quadratically, each iterate's residual at most about the square of the last's. (On much
/// stiffer springs the residual norm can rise once, from stretch errors quadratic in the
/// rotation, before the quadratic phase; see the chain above.)
/// The residual after k iterates is read off the report of the step at
/// `newton_max_iter = k` with a zero tolerance (the step stops at the cap, marked).
#[test]
fn newton_residual_falls_quadratically_on_a_whirling_spring() {
    let (m, ks, r, w, h) = (1.0, 100.0, 1.0, 5.0, 0.1);
    // Stretched so that the spring supplies the centripetal force: ks (l - r) = m w^2 l.
    let l = ks * r / (ks - m * w * w);
    let mut p = Particles::default();
    p.push(Vec3::zeros(), Vec3::zeros(), 1.0, true);
    p.push(Vec3::new(l, 0.0, 0.0), Vec3::new(0.0, w * l, 0.0), m, false);
    let spring = Force::Springs(Springs {
        ks,
        kd: 0.0,
        pairs: vec![[0, 1]],
        rest: vec![r],
        edge_base: 0,
    });
    let sys = ParticleSystem::new(p, vec![named("spring", spring)], vec![]);
    let base = Settings {
        cg_tol: 1e-14,
        newton_tol: 0.0,
        ..Settings::default()
    };
    let mut residuals = Vec::new();
    let mut converged_at = None;
    for k in 2..=10 {
        let settings = Settings {
            newton_max_iter: k,
            ..base
        };
        let mut sim = Simulation::new(sys.clone(), Method::ImplicitEuler, h, settings);
        let report = sim.step().unwrap_or_else(|e| panic!("k = {k}: {e}"));
        assert_eq!(sim.tick(), 1);
        if report.converged {
            converged_at = Some(report.newton_iters);
            break;
        }
        assert_eq!(report.newton_iters, k);
        residuals.push(report.newton_residual);
    }
    println!(
        "relative residuals after 2, 3, ... iterates: {residuals:?}, converged at {converged_at:?}"
    );
    assert!(residuals.len() >= 2, "{residuals:?}");
    assert!(residuals[0] > 1e-4, "hardly nonlinear: {residuals:?}");
    assert!(converged_at.is_some_and(|k| k <= 6), "{residuals:?}");
    for pair in residuals.windows(2) {
        assert!(pair[1] < pair[0], "residual rose: {residuals:?}");
        assert!(
            pair[1] <= 10.0 * pair[0] * pair[0],
            "not quadratic: {residuals:?}"
        );
    }
}

/// A chain hanging at rest in its computed equilibrium: the residual is round-off from the
/// start, and Newton accepts the first iterate instead of chasing it (the rounding floor).
#[test]
fn a_chain_at_rest_in_equilibrium_takes_one_newton_iterate() {
    let (n, spacing, mass, ks) = CHAIN;
    let mut sys = hanging_chain(n, spacing, mass, ks);
    let mut y = 1.0;
    for i in 0..n {
        if i > 0 {
            y -= spacing + (n - i) as f64 * mass * G / ks;
        }
        sys.particles.x[i] = Vec3::new(0.0, y, 0.0);
    }
    let mut sim = Simulation::new(sys, Method::ImplicitEuler, 1.0 / 60.0, Settings::default());
    let e0 = sim.energy().total;
    for step in 0..600 {
        let r = sim
            .step()
            .unwrap_or_else(|e| panic!("step {step} failed: {e}"));
        // The start iterate x0 + h v0 = x0 is already within tolerance: one derivEval there
        // after the start's, and the linearized direction is never searched.
        assert_eq!(r.newton_iters, 1, "step {step}");
        assert_eq!(r.deriv_evals, 2, "step {step}");
        assert!(r.converged);
    }
    assert!((sim.energy().total - e0).abs() < 1e-12 * e0.abs());
}

/// Newton that cannot reach its tolerance within the cap does not fail the step: the step
/// is the best iterate found, marked unconverged with its residual, and the state moves on.
/// A larger cap from the same state converges, to a residual below the marked one.
#[test]
fn newton_at_its_cap_takes_the_best_iterate_and_marks_the_step() {
    let (n, spacing, mass, ks) = CHAIN;
    let mut sim = Simulation::new(
        hanging_chain(n, spacing, mass, ks),
        Method::ImplicitEuler,
        1.0 / 60.0,
        Settings::default(),
    );
    sim.step().unwrap();
    sim.set_params(&[
        ("integrator.newton_max_iter".into(), Value::Int(2)),
        ("integrator.newton_tol".into(), Value::Float(1e-12)),
    ])
    .unwrap();
    let before = sim.clone();
    let tick = sim.tick();
    let r = sim.step().unwrap();
    assert!(!r.converged, "{r:?}");
    assert_eq!(r.newton_iters, 2);
    assert!(r.newton_residual > 1e-12, "{r:?}");
    assert_eq!(sim.tick(), tick + 1);
    assert_ne!(sim.x(), before.x());
    for (name, value) in [
        ("integrator.newton_max_iter", Value::Int(0)),
        ("integrator.newton_tol", Value::Float(0.0)),
        ("integrator.newton_tol", Value::Float(0.5)),
    ] {
        assert!(sim.set_params(&[(name.into(), value)]).is_err(), "{name}");
    }
    let mut more = before.clone();
    more.set_params(&[("integrator.newton_max_iter".into(), Value::Int(50))])
        .unwrap();
    let r50 = more.step().unwrap();
    assert!(r50.newton_iters > 2 && r50.converged, "{r50:?}");
    assert!(
        r50.newton_residual < r.newton_residual,
        "{} vs {}",
        r50.newton_residual,
        r.newton_residual
    );
}

/// A scene's [run] table carries the Newton settings into the simulation.
#[test]
fn scene_run_table_sets_the_newton_settings() {
    let text = "name = \"n\"\n[run]\nintegrator = \"implicit_euler\"\nnewton_tol = 1e-8\nnewton_max_iter = 3\n[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\n";
    let sim = Scene::parse(text, "n.toml").unwrap().build();
    assert_eq!(sim.settings.newton_tol, 1e-8);
    assert_eq!(sim.settings.newton_max_iter, 3);
    assert_eq!(
        sim.get_param("integrator.newton_max_iter").unwrap(),
        Value::Int(3)
    );
}
