//! Implicit Euler on stiff systems: a hanging chain released from horizontal, and springs
//! started compressed (where the exact stiffness would make the solve indefinite). The step is
//! backward Euler solved by Newton; its first iterate, alone with `newton_max_iter = 1`, is the
//! linearized Baraff-Witkin step.
//!
//! This file holds the hanging chain the modules share and the run that checks it every
//! step; the tests are in the modules, by theme.

#[path = "../common/mod.rs"]
mod common;

mod bdf2;
mod cloth;
mod compressed;
mod energy;
mod linearized;
mod newton;

use common::named;
use particled::sim::force::{Force, Gravity, Springs};
use particled::sim::{ParticleSystem, Particles, Simulation, Vec3};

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
