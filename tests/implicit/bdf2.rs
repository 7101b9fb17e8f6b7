//! `bdf2`: BDF2 started by one backward Euler step, each step checked against its formula on
//! the undamped oscillator, through a stiffness change and a reset.

use crate::common;
use particled::sim::params::Value;
use particled::sim::{Method, Settings, Simulation};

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
