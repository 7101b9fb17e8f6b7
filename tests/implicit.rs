//! Linearized implicit Euler on stiff systems: a hanging chain released from horizontal, and
//! springs started compressed (where the exact stiffness would make the solve indefinite).

mod common;

use common::{dense, named};
use nalgebra::DMatrix;
use particled::sim::force::{Force, Gravity, JacobianMode, Springs};
use particled::sim::{Method, ParticleSystem, Particles, Settings, Simulation, Vec3};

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

/// Released from horizontal at 60 Hz (h sqrt(ks / m) = 75, far past every explicit limit):
/// stable, the pin exact, and the chain comes to rest hanging straight down.
///
/// Mechanical energy is not monotone here during the first swing. Baraff-Witkin linearize
/// the forces about the step's start; at h = 1/60 the free end moves more than a segment
/// length per step, so the linear step stretches the ks = 1e6 springs and stores energy
/// (about 2x E0 at the peak, during the first ~1.4 s). Fully implicit Euler (Newton-iterated)
/// does not do this; the linearized method specified in DESIGN.md does, and the step it
/// takes matches a dense solve of that linear system to 1e-13. Once the swing has decayed
/// the linearization is accurate and every step dissipates, which is what is asserted.
#[test]
fn implicit_euler_hanging_chain_at_60hz_is_stable_and_settles() {
    let (n, spacing, mass, ks) = CHAIN;
    let h = 1.0 / 60.0;
    let sys = hanging_chain(n, spacing, mass, ks);
    let mut sim = Simulation::new(sys, Method::ImplicitEuler, h, Settings::default());
    let e0 = sim.energy().total;
    let e_eq = hanging_equilibrium_energy(n, spacing, mass, ks);
    let scale = e0 - e_eq;
    let mut prev = e0;
    run_chain(&mut sim, 600, |step, e| {
        if step as f64 * h >= 5.0 {
            assert!(
                e <= prev + 1e-9 * scale,
                "t = {:.3}: energy rose {prev} -> {e}",
                step as f64 * h
            );
        }
        prev = e;
    });
    println!("chain 60 Hz: E0 {e0:.5}, E(10 s) {prev:.5}, hanging equilibrium {e_eq:.5}");
    assert!(prev >= e_eq - 1e-9 * scale);
    assert!(
        (prev - e_eq) / scale < 0.01,
        "not settled: E {prev}, equilibrium {e_eq}"
    );
    let (top, end) = (sim.x()[0], sim.x()[n - 1]);
    let length = spacing * (n - 1) as f64;
    assert!(
        (top.y - end.y - length).abs() < 0.01 * length,
        "free end at {end:?}"
    );
    // What swing is left is a slowly damped pendulum mode, a few degrees at most.
    assert!((end.x - top.x).abs() < 0.1 * length, "free end at {end:?}");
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
/// stepped by implicit Euler with a step far beyond any explicit limit: each solve converges.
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
    assert!(free_matrix(&mut sys, JacobianMode::Solver)
        .cholesky()
        .is_some());

    let settings = Settings {
        cg_tol: 1e-10,
        ..Settings::default()
    };
    let mut sim = Simulation::new(sys, Method::ImplicitEuler, h, settings);
    let pinned = sim.x()[0];
    for step in 0..200 {
        let r = sim
            .step()
            .unwrap_or_else(|e| panic!("step {step} failed: {e}"));
        assert!(r.cg_iters > 0, "step {step}: no CG iterations");
        assert!(
            r.cg_residual <= 1e-10,
            "step {step}: residual {:e}",
            r.cg_residual
        );
        assert!(sim.x().iter().all(|x| x.iter().all(|c| c.is_finite())));
        assert_eq!(sim.x()[0], pinned);
    }
}

/// The smallest case: one free particle on a spring squeezed to half its rest length, moving
/// sideways, at steps from moderate to huge.
#[test]
fn half_length_spring_solves_at_large_steps() {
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
        let mut sim = Simulation::new(sys, Method::ImplicitEuler, h, Settings::default());
        for step in 0..100 {
            let r = sim
                .step()
                .unwrap_or_else(|e| panic!("h {h}, step {step} failed: {e}"));
            assert!(r.cg_iters > 0);
            assert!(sim.x()[1].iter().all(|c| c.is_finite()));
        }
        assert_eq!(sim.x()[0], Vec3::zeros());
    }
}
