//! Implicit Euler on stiff systems: a hanging chain released from horizontal, and springs
//! started compressed (where the exact stiffness would make the solve indefinite). The step is
//! backward Euler solved by Newton; its first iterate, alone with `newton_max_iter = 1`, is the
//! linearized Baraff-Witkin step.

mod common;

use common::{dense, named};
use nalgebra::{DMatrix, DVector, SymmetricEigen};
use particled::sim::force::{Force, Gravity, JacobianMode, Springs};
use particled::sim::integrate::{Cg, Filter};
use particled::sim::params::Value;
use particled::sim::{Mat3, Method, ParticleSystem, Particles, Scene, Settings, Simulation, Vec3};

const G: f64 = 9.81;

/// `n` particles `spacing` apart along +x from (0, 1, 0), the first pinned, joined by
/// undamped springs at their rest length, under gravity.
fn hanging_chain(n: usize, spacing: f64, mass: f64, ks: f64) -> ParticleSystem {
    let mut p = Particles::default();
    for i in 0..n {
        let x = Vec3::new(i as f64 * spacing, 1.0, 0.0);
        p.push(x, Vec3::zeros(), mass, i == 0);
    }
    let pairs: Vec<[u32; 2]> = (0..n as u32 - 1).map(|i| [i, i + 1]).collect();
    let springs = Springs {
        ks,
        kd: 0.0,
        rest: vec![spacing; pairs.len()],
        pairs,
        edge_base: 0,
    };
    let forces = vec![
        named("gravity", Force::Gravity(Gravity { g: -G * Vec3::y() })),
        named("chain", Force::Springs(springs)),
    ];
    ParticleSystem::new(p, forces, vec![])
}

/// Energy of the chain hanging at rest straight down from its pin: spring k carries the
/// weight of the particles below it, T_k = (n - 1 - k) m g, and is stretched by T_k / ks.
fn hanging_equilibrium_energy(n: usize, spacing: f64, mass: f64, ks: f64) -> f64 {
    let mut y = 1.0;
    let mut e = mass * G * y; // the pin's (constant) share of the gravity potential
    for k in 0..n - 1 {
        let tension = (n - 1 - k) as f64 * mass * G;
        y -= spacing + tension / ks;
        e += mass * G * y + 0.5 * tension * tension / ks;
    }
    e
}

const CHAIN: (usize, f64, f64, f64) = (20, 0.05, 0.05, 1e6);

/// Steps `sim` `steps` times checking, every step: the step succeeds, the state is finite,
/// the pinned particle has not moved by a single bit. Hands each step's energy to `each`.
fn run_chain(sim: &mut Simulation, steps: usize, mut each: impl FnMut(usize, f64)) {
    let top = sim.x()[0];
    let bits = |v: Vec3| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
    for step in 0..steps {
        let r = sim
            .step()
            .unwrap_or_else(|e| panic!("step {step} failed: {e}"));
        assert!(r.cg_iters > 0, "step {step}: no CG iterations");
        assert_eq!(
            bits(sim.x()[0]),
            bits(top),
            "step {step}: pinned particle moved"
        );
        assert_eq!(
            sim.v()[0],
            Vec3::zeros(),
            "step {step}: pinned particle has velocity"
        );
        let finite = sim
            .x()
            .iter()
            .chain(sim.v())
            .all(|p| p.iter().all(|c| c.is_finite()));
        assert!(finite, "step {step}: non-finite state");
        each(step, sim.energy().total);
    }
}

/// Lowest angular frequency of the chain's small swings about hanging straight down: the
/// transverse stiffness of segment k is its tension over its length, T_k / spacing.
fn slowest_swing(n: usize, spacing: f64, mass: f64) -> f64 {
    let free = n - 1;
    let mut k = DMatrix::zeros(free, free);
    for seg in 0..n - 1 {
        let c = (n - 1 - seg) as f64 * mass * G / spacing;
        // Segment seg joins particle seg (free index seg - 1; 0 is the pin) and seg + 1.
        k[(seg, seg)] += c;
        if seg > 0 {
            k[(seg - 1, seg - 1)] += c;
            k[(seg - 1, seg)] -= c;
            k[(seg, seg - 1)] -= c;
        }
    }
    let eigen = SymmetricEigen::new(k / mass);
    eigen.eigenvalues.min().sqrt()
}

/// The project's requirement: released from horizontal at 60 Hz (h sqrt(ks / m) = 75, far
/// past every explicit limit), for 10 s every step succeeds, the state stays finite, the
/// pinned particle does not move by a single bit, and the mechanical energy (kinetic +
/// spring + gravity) never exceeds its start.
///
/// Settling. Backward Euler divides the energy of a linear mode of frequency w by
/// 1 + h^2 w^2 every step. The slowest swing (w1 = 3.81 rad/s here) keeps
/// (1 + h^2 w1^2)^-600 = 0.089 of its energy after 10 s, the faster modes far less, so the
/// energy above the hanging equilibrium must be below that fraction of the release's. (The
/// linearized step settled faster, to under 1 % in 10 s, from dissipating the energy it had
/// first pumped into the springs.) By 30 s the slowest swing keeps 7e-4: the chain hangs
/// straight down within 1 % of its length and swings a few degrees at most.
#[test]
fn implicit_euler_hanging_chain_at_60hz_never_gains_energy_and_settles() {
    let (n, spacing, mass, ks) = CHAIN;
    let h = 1.0 / 60.0;
    let sys = hanging_chain(n, spacing, mass, ks);
    let mut sim = Simulation::new(sys, Method::ImplicitEuler, h, Settings::default());
    let e0 = sim.energy().total;
    let e_eq = hanging_equilibrium_energy(n, spacing, mass, ks);
    let scale = e0 - e_eq;
    let mut last = e0;
    run_chain(&mut sim, 600, |step, e| {
        assert!(
            e <= e0 + 1e-9 * scale.abs(),
            "step {step}: energy {e} above the start {e0}"
        );
        last = e;
    });
    let w1 = slowest_swing(n, spacing, mass);
    assert!((w1 - 3.81).abs() < 0.01, "slowest swing {w1} rad/s");
    let kept = (1.0 + h * h * w1 * w1).powi(-600);
    println!("chain 60 Hz: E0 {e0:.5}, E(10 s) {last:.5}, hanging equilibrium {e_eq:.5}, slowest mode keeps {kept:.3}");
    assert!(last >= e_eq - 1e-9 * scale);
    assert!(
        (last - e_eq) / scale < kept,
        "10 s: (E - E_eq) / (E0 - E_eq) = {} above {kept}",
        (last - e_eq) / scale
    );
    run_chain(&mut sim, 1200, |step, e| {
        assert!(
            e <= e0 + 1e-9 * scale.abs(),
            "step {}: energy {e}",
            600 + step
        );
        last = e;
    });
    assert!(last >= e_eq - 1e-9 * scale);
    assert!(
        (last - e_eq) / scale < 0.01,
        "not settled at 30 s: E {last}, equilibrium {e_eq}"
    );
    let (top, end) = (sim.x()[0], sim.x()[n - 1]);
    let length = spacing * (n - 1) as f64;
    assert!(
        (top.y - end.y - length).abs() < 0.01 * length,
        "free end at {end:?}"
    );
    assert!((end.x - top.x).abs() < 0.1 * length, "free end at {end:?}");
}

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

/// The linearized Baraff-Witkin step written out from the public pieces: derivEval and the
/// solver Jacobians at the start, A = M - h Jv - h^2 Jx, b = h (f0 + h Jx v0), CG on the free
/// rows, v1 = v0 + dv, x1 = x0 + h v1.
fn linearized_step_by_hand(sys: &mut ParticleSystem, h: f64, settings: &Settings, cg: &mut Cg) {
    let n = sys.len();
    let mut accel = vec![Vec3::zeros(); n];
    sys.derive_current(&mut accel);
    let (mut jx, mut jv, mut a) = (
        sys.jacobian_pattern(),
        sys.jacobian_pattern(),
        sys.jacobian_pattern(),
    );
    sys.jacobian_current(JacobianMode::Solver, &mut jx, &mut jv);
    let h2 = h * h;
    for i in 0..n {
        a.diag[i] = Mat3::identity() * sys.particles.mass[i] - h * jv.diag[i] - h2 * jx.diag[i];
    }
    for e in 0..a.edges.len() {
        a.upper[e] = -h * jv.upper[e] - h2 * jx.upper[e];
        a.lower[e] = -h * jv.lower[e] - h2 * jx.lower[e];
    }
    let p = &mut sys.particles;
    let mut rhs = vec![Vec3::zeros(); n];
    jx.mul(&p.v, &mut rhs);
    for (r, f) in rhs.iter_mut().zip(&p.f) {
        *r = h * (f + h * *r);
    }
    let mut dv = vec![Vec3::zeros(); n];
    cg.solve(
        &a,
        &rhs,
        &mut dv,
        &Filter::pinned(&p.pinned),
        settings.cg_tol,
        settings.cg_max_iter,
    )
    .unwrap();
    for (((x, v), dv), &pinned) in p.x.iter_mut().zip(p.v.iter_mut()).zip(&dv).zip(&p.pinned) {
        if !pinned {
            *v += dv;
            *x += h * *v;
        }
    }
    sys.t += h;
}

/// `newton_max_iter = 1` is the linearized Baraff-Witkin step and nothing more: for 120 steps
/// of the 60 Hz chain every position and velocity equals, bit for bit, the step written out
/// by hand above, with one derivEval per step; each step solves
/// (M - h df/dv - h^2 df/dx) dv = h (f0 + h df/dx v0) on the free rows (a dense solve agrees
/// to 1e-9). It is also the method that gains energy in the first swing (more than the whole
/// swing's worth, E0 - E_eq, above the start), which Newton-iterated Euler does not.
#[test]
fn newton_max_iter_1_is_the_linearized_step_bit_for_bit() {
    let (n, spacing, mass, ks) = CHAIN;
    let h = 1.0 / 60.0;
    let mut sim = Simulation::new(
        hanging_chain(n, spacing, mass, ks),
        Method::ImplicitEuler,
        h,
        Settings::default(),
    );
    sim.set_params(&[("integrator.newton_max_iter".into(), Value::Int(1))])
        .unwrap();
    assert_eq!(sim.settings.newton_max_iter, 1);
    let mut by_hand = hanging_chain(n, spacing, mass, ks);
    let mut cg = Cg::new(n);
    let bits = |v: &[Vec3]| -> Vec<u64> {
        v.iter()
            .flat_map(|p| p.iter().map(|c| c.to_bits()))
            .collect()
    };
    for step in 0..120 {
        let r = sim.step().unwrap();
        assert_eq!((r.newton_iters, r.deriv_evals), (1, 1), "step {step}");
        linearized_step_by_hand(&mut by_hand, h, &sim.settings, &mut cg);
        assert_eq!(
            bits(sim.x()),
            bits(&by_hand.particles.x),
            "step {step}: positions"
        );
        assert_eq!(
            bits(sim.v()),
            bits(&by_hand.particles.v),
            "step {step}: velocities"
        );
    }

    // Each step against a dense solve of its linear system.
    let settings = Settings {
        cg_tol: 1e-14,
        newton_max_iter: 1,
        ..Settings::default()
    };
    let mut sim = Simulation::new(
        hanging_chain(n, spacing, mass, ks),
        Method::ImplicitEuler,
        h,
        settings,
    );
    let e0 = sim.energy().total;
    let scale = e0 - hanging_equilibrium_energy(n, spacing, mass, ks);
    let mut e_max = e0;
    for step in 0..120 {
        let (x0, v0) = (sim.x().to_vec(), sim.v().to_vec());
        let expect = (step % 10 == 0).then(|| {
            let mut sys = sim.system.clone();
            let mut a = vec![Vec3::zeros(); n];
            sys.derive(sim.time(), &x0, &v0, &mut a);
            let (mut jx, mut jv) = (sys.jacobian_pattern(), sys.jacobian_pattern());
            sys.jacobian(sim.time(), &x0, &v0, JacobianMode::Solver, &mut jx, &mut jv);
            let (jx, jv) = (dense(&jx), dense(&jv));
            let m = DMatrix::from_fn(3 * n, 3 * n, |r, c| if r == c { mass } else { 0.0 });
            let flat = |v: &[Vec3]| {
                DVector::from_iterator(3 * n, v.iter().flat_map(|p| p.iter().copied()))
            };
            let f0 = flat(&sys.particles.f);
            let rhs = h * (f0 + h * &jx * flat(&v0));
            let a = m - h * jv - (h * h) * jx;
            // Free rows and columns only: the pinned particle is the first.
            let free = 3..3 * n;
            let a = a.view((3, 3), (3 * n - 3, 3 * n - 3)).into_owned();
            let rhs = rhs.rows(free.start, free.len()).into_owned();
            a.cholesky().expect("solver matrix definite").solve(&rhs)
        });
        sim.step().unwrap();
        if let Some(dv) = expect {
            let got = DVector::from_iterator(
                3 * n - 3,
                sim.v()[1..].iter().zip(&v0[1..]).flat_map(|(v1, v0)| {
                    let d = v1 - v0;
                    [d.x, d.y, d.z]
                }),
            );
            let err = (&got - &dv).norm() / dv.norm();
            assert!(
                err < 1e-9,
                "step {step}: dv differs from the dense solve by {err:e}"
            );
            for ((x1, x0), v1) in sim.x().iter().zip(&x0).zip(sim.v()) {
                assert_eq!(*x1, x0 + h * v1, "step {step}: x1 = x0 + h v1");
            }
        }
        e_max = e_max.max(sim.energy().total);
    }
    println!("linearized: E0 {e0:.4}, largest E in the first 2 s {e_max:.4}");
    assert!(
        e_max > e0 + scale,
        "the linearized step no longer gains energy: E0 {e0}, max {e_max}"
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

/// The same release at 240 Hz: mechanical energy (kinetic + spring + gravity) never rises,
/// at any step, so it never exceeds its start.
#[test]
fn implicit_euler_hanging_chain_at_240hz_never_gains_energy() {
    let (n, spacing, mass, ks) = CHAIN;
    let h = 1.0 / 240.0;
    let sys = hanging_chain(n, spacing, mass, ks);
    let mut sim = Simulation::new(sys, Method::ImplicitEuler, h, Settings::default());
    let e0 = sim.energy().total;
    let scale = e0 - hanging_equilibrium_energy(n, spacing, mass, ks);
    let mut prev = e0;
    run_chain(&mut sim, 2_400, |step, e| {
        assert!(
            e <= prev + 1e-9 * scale,
            "step {step}: energy rose {prev} -> {e}"
        );
        assert!(
            e <= e0 + 1e-9 * scale,
            "step {step}: energy {e} above the start {e0}"
        );
        prev = e;
    });
    assert!(prev < e0 - 0.5 * scale, "hardly dissipated: {e0} -> {prev}");
}

/// Near equilibrium at 60 Hz (hanging straight, pushed sideways): every step dissipates.
#[test]
fn implicit_euler_hanging_chain_near_equilibrium_never_gains_energy() {
    let (n, spacing, mass, ks) = CHAIN;
    let h = 1.0 / 60.0;
    let mut sys = hanging_chain(n, spacing, mass, ks);
    let mut y = 1.0;
    for i in 0..n {
        if i > 0 {
            y -= spacing + (n - i) as f64 * mass * G / ks;
        }
        sys.particles.x[i] = Vec3::new(0.0, y, 0.0);
        if i > 0 {
            sys.particles.v[i] = Vec3::new(0.2 * i as f64 / n as f64, 0.0, 0.0);
        }
    }
    let mut sim = Simulation::new(sys, Method::ImplicitEuler, h, Settings::default());
    let e0 = sim.energy().total;
    let e_eq = hanging_equilibrium_energy(n, spacing, mass, ks);
    let scale = e0 - e_eq;
    assert!(scale > 0.0);
    let mut prev = e0;
    run_chain(&mut sim, 600, |step, e| {
        assert!(
            e <= prev + 1e-9 * scale,
            "step {step}: energy rose {prev} -> {e}"
        );
        prev = e;
    });
    assert!(
        (prev - e_eq) / scale < 0.25,
        "hardly dissipated: E {prev}, equilibrium {e_eq}"
    );
}

/// A closed loop of free particles (one pinned), every spring at half its rest length,
/// stepped by implicit Euler with a step far beyond any explicit limit: every linear solve
/// converges, for the linearized step alone and for Newton's iterates. The loop's first step
/// (it doubles in size in one step) is the hardest Newton problem in these tests: with every
/// spring compressed, the clamped Hessian drops all their transverse stiffness and Newton
/// converges only linearly, so even 50 iterates leave the residual just above the default
/// tolerance (1.1e-4 of the impulse): that step is marked unconverged, and no later one is
/// (2 to 11 iterates each).
#[test]
fn compressed_springs_keep_the_implicit_solve_definite() {
    let n = 8;
    let (mass, ks, h) = (0.05, 1e5, 0.1); // h sqrt(ks / m) = 141
    let radius = 0.5;
    let mut p = Particles::default();
    for i in 0..n {
        let a = std::f64::consts::TAU * i as f64 / n as f64;
        // Out-of-plane velocities, so the transverse directions are exercised.
        let v = Vec3::new(0.0, 0.0, if i % 2 == 0 { 1.0 } else { -1.0 });
        p.push(
            Vec3::new(radius * a.cos(), radius * a.sin(), 0.0),
            v,
            mass,
            i == 0,
        );
    }
    let pairs: Vec<[u32; 2]> = (0..n as u32).map(|i| [i, (i + 1) % n as u32]).collect();
    let rest = pairs
        .iter()
        .map(|&[a, b]| 2.0 * (p.x[a as usize] - p.x[b as usize]).norm())
        .collect();
    let springs = Force::Springs(Springs {
        ks,
        kd: 1.0,
        pairs,
        rest,
        edge_base: 0,
    });
    let mut sys = ParticleSystem::new(p, vec![named("loop", springs)], vec![]);
    // At the start the exact M - h Jv - h^2 Jx (free rows) is indefinite; the solver's is not.
    let free_matrix = |sys: &mut ParticleSystem, mode| {
        let (x, v) = (sys.particles.x.clone(), sys.particles.v.clone());
        let (mut jx, mut jv) = (sys.jacobian_pattern(), sys.jacobian_pattern());
        sys.jacobian(0.0, &x, &v, mode, &mut jx, &mut jv);
        let m = DMatrix::from_fn(3 * n, 3 * n, |r, c| if r == c { mass } else { 0.0 });
        let a = m - h * dense(&jv) - (h * h) * dense(&jx);
        a.view((3, 3), (3 * n - 3, 3 * n - 3)).into_owned()
    };
    assert!(free_matrix(&mut sys, JacobianMode::Exact)
        .cholesky()
        .is_none());
    assert!(free_matrix(&mut sys, JacobianMode::Symmetric)
        .cholesky()
        .is_none());
    assert!(free_matrix(&mut sys, JacobianMode::Solver)
        .cholesky()
        .is_some());

    for newton_max_iter in [1, 50] {
        let settings = Settings {
            cg_tol: 1e-10,
            newton_max_iter,
            ..Settings::default()
        };
        let mut sim = Simulation::new(sys.clone(), Method::ImplicitEuler, h, settings);
        let pinned = sim.x()[0];
        let mut iterates = Vec::new();
        let mut marked = Vec::new();
        for step in 0..200 {
            let r = sim
                .step()
                .unwrap_or_else(|e| panic!("newton_max_iter {newton_max_iter}, step {step}: {e}"));
            assert!(r.cg_iters > 0, "step {step}: no CG iterations");
            // The linearized step is one solve to cg_tol; Newton's later corrections are
            // solved inexactly (to the forcing term), but the step converges.
            if newton_max_iter == 1 {
                assert!(
                    r.cg_residual <= 1e-10,
                    "step {step}: residual {:e}",
                    r.cg_residual
                );
            } else if !r.converged {
                marked.push(step);
            }
            assert!(sim.x().iter().all(|x| x.iter().all(|c| c.is_finite())));
            assert_eq!(sim.x()[0], pinned);
            iterates.push(r.newton_iters);
        }
        if newton_max_iter > 1 {
            println!(
                "loop: Newton iterates, first steps {:?}, most after the first {:?}",
                &iterates[..5],
                iterates[1..].iter().max()
            );
            println!("loop: steps marked unconverged {marked:?}");
            assert!(marked.iter().all(|&s| s == 0), "marked: {marked:?}");
            assert!(iterates[1..].iter().all(|&k| k <= 12), "{iterates:?}");
        }
    }
}

/// The smallest case: one free particle on a spring squeezed to half its rest length, moving
/// sideways, at steps from moderate to huge; linearized and Newton-iterated.
#[test]
fn half_length_spring_solves_at_large_steps() {
    for newton_max_iter in [1, Settings::default().newton_max_iter] {
        for h in [0.01, 0.1, 0.5, 1.0] {
            let mut p = Particles::default();
            p.push(Vec3::zeros(), Vec3::zeros(), 1.0, true);
            p.push(
                Vec3::new(0.5, 0.0, 0.0),
                Vec3::new(0.0, 1.0, 0.0),
                0.01,
                false,
            );
            let s = Force::Springs(Springs {
                ks: 1e4,
                kd: 0.0,
                pairs: vec![[0, 1]],
                rest: vec![1.0],
                edge_base: 0,
            });
            let sys = ParticleSystem::new(p, vec![named("spring", s)], vec![]);
            let settings = Settings {
                newton_max_iter,
                ..Settings::default()
            };
            let mut sim = Simulation::new(sys, Method::ImplicitEuler, h, settings);
            for step in 0..100 {
                let r = sim.step().unwrap_or_else(|e| {
                    panic!("newton_max_iter {newton_max_iter}, h {h}, step {step} failed: {e}")
                });
                assert!(r.cg_iters > 0);
                assert!(sim.x()[1].iter().all(|c| c.is_finite()));
            }
            assert_eq!(sim.x()[0], Vec3::zeros());
        }
    }
}

/// `bdf2` is BDF2 started by one backward Euler step, on the undamped
/// oscillator x'' = -w^2 x (linear, so the solver Jacobian is exact and every step is one
/// linear solve). With g = 2h/3, X = (4 x_n - x_{n-1}) / 3 and V = (4 v_n - v_{n-1}) / 3,
/// BDF2's step is v_{n+1} = (V - g w^2 X) / (1 + g^2 w^2), x_{n+1} = X + g v_{n+1}; backward
/// Euler's is the same with g = h, X = x_n, V = v_n. Every step matches its formula to 1e-12
/// (absolute, on a state of size 1): the first, then 99 BDF2 steps; after a change of the
/// stiffness (the state is untouched) BDF2 goes on with the new w; after a reset (the state
/// changes) it starts again with one backward Euler step.
#[test]
fn bdf2_is_bdf2_started_by_backward_euler() {
    let h = 0.02;
    let settings = Settings {
        cg_tol: 1e-15,
        ..Settings::default()
    };
    let sys = common::oscillator(3.0, 0.0, 0.7, -1.1);
    let mut sim = Simulation::new(sys, Method::Bdf2, h, settings);
    let state = |s: &Simulation| (s.x()[0].x, s.v()[0].x);
    let euler = |w: f64, (x, v): (f64, f64)| {
        let v1 = (v - h * w * w * x) / (1.0 + h * h * w * w);
        (x + h * v1, v1)
    };
    let bdf2 = |w: f64, (xp, vp): (f64, f64), (x, v): (f64, f64)| {
        let g = 2.0 * h / 3.0;
        let (xb, vb) = ((4.0 * x - xp) / 3.0, (4.0 * v - vp) / 3.0);
        let v1 = (vb - g * w * w * xb) / (1.0 + g * g * w * w);
        (xb + g * v1, v1)
    };
    let close = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs().max((a.1 - b.1).abs());
    // Steps `steps` times, the first from `prev` (None: a backward Euler step expected).
    let check =
        |sim: &mut Simulation, w: f64, mut prev: Option<(f64, f64)>, steps: usize, what: &str| {
            for n in 0..steps {
                let now = state(sim);
                sim.step().unwrap();
                let (expect, other) = match prev {
                    Some(p) => (bdf2(w, p, now), euler(w, now)),
                    None => (euler(w, now), bdf2(w, now, now)),
                };
                let err = close(state(sim), expect);
                assert!(err <= 1e-12, "{what}: step {n} off its formula by {err:e}");
                let apart = close(state(sim), other);
                assert!(
                    apart > 1e-9,
                    "{what}: step {n} also fits the other formula ({apart:e})"
                );
                prev = Some(now);
            }
            prev
        };
    let mut prev = check(&mut sim, 3.0, None, 100, "from the start");
    let last = state(&sim);
    sim.set_params(&[("hold.k".into(), Value::Float(16.0))])
        .unwrap();
    assert_eq!(state(&sim), last);
    prev = check(&mut sim, 4.0, prev, 20, "after a stiffness change");
    assert!(prev.is_some());
    sim.reset();
    check(&mut sim, 4.0, None, 20, "after a reset");
}
