//! Resting contact inside the implicit solve: a cloth lying on a floor stays there, exactly,
//! with every implicit integrator, and BDF2 keeps its history through it; a cloth dragged
//! onto a floor settles on it without sinking.

use crate::never_give_up::{hard, run};
use particled::sim::Method;

const IMPLICIT: [Method; 2] = [Method::ImplicitEuler, Method::Bdf2];

/// The cloth of config/hard/cloth_on_floor.toml lies flat on the floor in a gusting wind
/// that friction holds it against, 10 s at 60 Hz. With every implicit integrator each
/// particle is held on the floor inside the solve at every step: every position stays
/// exactly where it started (no jitter off the floor, no creeping into it, no sliding) and
/// every velocity exactly zero; BDF2 takes every step after its first as BDF2 (its history
/// survives the contact: no step falls back to backward Euler).
#[test]
fn a_cloth_lying_on_a_floor_stays_exactly_there_with_every_implicit_integrator() {
    for method in IMPLICIT {
        let mut sim = hard("cloth_on_floor", method, 1.0 / 60.0);
        let start = sim.x().to_vec();
        let n = sim.system.len();
        let mut fallbacks = 0;
        let what = format!("cloth on floor {method}");
        let r = run(&what, &mut sim, 600, |step, sim| {
            let report = sim.last_report();
            assert_eq!(report.solve_contacts as usize, n, "step {step}: {report:?}");
            if step > 1 && report.backward_euler {
                fallbacks += 1;
            }
            assert_eq!(
                sim.x(),
                &start[..],
                "{method}, step {step}: the cloth moved"
            );
            assert!(
                sim.v().iter().all(|v| *v == v.scale(0.0)),
                "{method}, step {step}: a particle has a velocity"
            );
        });
        println!("{what}: {r}");
        assert_eq!(
            fallbacks, 0,
            "{method}: BDF2 history lost {fallbacks} times"
        );
    }
}

/// A free cloth falls 0.3 m onto a floor while a mouse spring drags a corner along it, 6 s
/// at 60 Hz. Every step completes under the guard (`run`); once it has landed, no particle
/// is ever below the floor by more than 1e-9 m, the particles resting on it are held inside
/// the solve (most of the cloth, by the end), and no particle on the floor moves into it.
#[test]
fn a_dragged_cloth_falls_onto_a_floor_and_lies_on_it_without_sinking() {
    for method in IMPLICIT {
        let mut sim = hard("dragged_cloth_on_floor", method, 1.0 / 60.0);
        let n = sim.system.len();
        let mut lowest = f64::INFINITY;
        let mut held_at_end = 0;
        let what = format!("dragged cloth onto a floor {method}");
        let r = run(&what, &mut sim, 360, |step, sim| {
            let y_min = sim.x().iter().map(|x| x.y).fold(f64::INFINITY, f64::min);
            lowest = lowest.min(y_min);
            assert!(y_min >= -1e-9, "{method}, step {step}: y = {y_min:e}");
            held_at_end = sim.last_report().solve_contacts as usize;
            for (x, v) in sim.x().iter().zip(sim.v()) {
                if x.y.abs() <= 1e-9 {
                    assert!(
                        v.y >= -1e-9,
                        "{method}, step {step}: a particle on the floor moves into it at {}",
                        v.y
                    );
                }
            }
        });
        println!("{what}: lowest y {lowest:.2e} m, {held_at_end} of {n} held at the end; {r}");
        assert!(
            held_at_end > n / 2,
            "{method}: only {held_at_end} of {n} particles resting at the end"
        );
    }
}
