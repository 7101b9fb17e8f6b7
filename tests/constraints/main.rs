//! Constraints against known answers: every kind's J, C_dot and J_dot q_dot against
//! central finite differences; the constraint force does no work; Witkin's solver holds
//! the particle on its line under a hard pull and the bead to its wire at the pendulum's
//! period; the projection after the step holds every constraint to 1e-6 m under every
//! integrator a scene does not flag; redundant and conflicting sets are refused by name (and reported, never divided
//! by, at run time); XPBD tends to the hard constraint as alpha -> 0 and to the penalty
//! spring at alpha = 1/k.
//!
//! Modules: `derivatives` (finite differences), `work` (Q_hat . q_dot = 0), `motion` (the
//! particle on its line, the bead, the rod chain), `hold` (the projection after the step:
//! every shipped scene under every integrator), `sets` (scene checks, rank, run-time
//! breakdown), `xpbd` (compliance and substeps); shared builders are here.

#[path = "../common/mod.rs"]
mod common;
mod derivatives;
mod hold;
mod motion;
mod sets;
mod work;
mod xpbd;

use particled::headless::load_scene;
use particled::sim::{Scene, Simulation};
use std::path::Path;

/// A shipped scene of config/scenes.
fn shipped(name: &str) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/scenes")
        .join(format!("{name}.toml"));
    load_scene(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// A scene from text, panicking with its error.
fn parse(text: &str) -> Scene {
    Scene::parse(text, "test.toml").unwrap_or_else(|e| panic!("{e}"))
}

/// Steps `sim` `n` times, calling `each` after every step.
fn steps(sim: &mut Simulation, n: usize, mut each: impl FnMut(&Simulation)) {
    for i in 0..n {
        let report = sim
            .step()
            .unwrap_or_else(|e| panic!("step {i} of {}: {e}", sim.method()));
        assert!(
            !report.constraint_degraded,
            "step {i} of {}: a constraint solve fell short ({report:?})",
            sim.method()
        );
        each(sim);
    }
}
