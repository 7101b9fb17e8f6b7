//! Convergence orders of every integrator on a nonlinear, time-dependent chain, and
//! Dormand-Prince 5(4)'s real-axis stability limit and the local order of the solution it
//! propagates.

mod common;

use common::{log_log_slope, named};
use particled::sim::force::{Drag, Force, Radial, Targets, Wind};
use particled::sim::integrate::Dopri5;
use particled::sim::params::Value;
use particled::sim::{Method, ParticleSystem, Particles, Scene, Settings, Simulation, Vec3};
use std::path::Path;
use std::sync::OnceLock;

// ---------------------------------------------------------------------------------------
// Global order on the chain in a gusting wind.

/// The chain scene (20 particles of 0.05 kg, top pinned, released from horizontal under
/// gravity, spring kd 0.1) with ks lowered to 100 (fastest mode 2 sqrt(ks/m) = 89 rad/s, so
/// every explicit method is in its asymptotic range at affordable h) in a wind whose
/// velocity (0.5, 0, 0.3) + (2, 1, 2) sin(2 pi 2 t) m/s makes the system time dependent
/// (k = 0.1 N s/m: the wind's pull, up to 0.3 N, is of the order of gravity's 0.49 N).
fn windy_chain(method: Method, h: f64) -> Simulation {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/chain.toml");
    let mut text = std::fs::read_to_string(&path).unwrap();
    text.push_str(
        "\n[forces.wind]\ntype = \"wind\"\nk = 0.1\nvelocity = [0.5, 0.0, 0.3]\n\
         gust = [2.0, 1.0, 2.0]\nfrequency = 2.0\n",
    );
    let scene = Scene::parse(&text, "chain.toml + wind").unwrap();
    let mut sim = scene.build_with(Some(method), Some(h));
    sim.set_params(&[("chain.ks".into(), Value::Float(100.0))])
        .unwrap();
    // Newton converged far below the integrators' own error.
    sim.settings.newton_tol = 1e-10;
    sim.settings.cg_tol = 1e-12;
    sim.settings.newton_max_iter = 50;
    sim
}

/// The final time: before the free end whips round (the whip keeps implicit Euler out of
/// its asymptotic range down to h ~ 1e-4 over a second).
const T_END: f64 = 0.3;

/// Positions at T_END after steps of `h` (dopri5: outer steps of `h` at rtol = atol = tol).
fn final_positions(method: Method, h: f64, tol: Option<f64>) -> Vec<Vec3> {
    let mut sim = windy_chain(method, h);
    if let Some(tol) = tol {
        sim.settings.rtol = tol;
        sim.settings.atol = tol;
    }
    let steps = (T_END / h).round() as usize;
    assert!(
        (steps as f64 * h - T_END).abs() < 1e-12,
        "h {h} does not divide T_END"
    );
    for n in 0..steps {
        if let Err(e) = sim.step() {
            panic!("{method} at h = {h}: step {n} failed: {e}");
        }
    }
    sim.x().to_vec()
}

/// RMS over the free particles (all but the pinned top) of |a_i - b_i|.
fn rms_distance(a: &[Vec3], b: &[Vec3]) -> f64 {
    let sum: f64 = a[1..]
        .iter()
        .zip(&b[1..])
        .map(|(p, q)| (p - q).norm_squared())
        .sum();
    (sum / (a.len() - 1) as f64).sqrt()
}

/// The reference: dopri5 at rtol = atol = 1e-12 (outer steps of 0.01 s), and how far it is
/// from its two cross-checks (dopri5 at 1e-11, RK4 at h = 1e-4 with an error near
/// 1e-13), both asserted below 1e-11.
fn reference() -> &'static (Vec<Vec3>, f64) {
    static REFERENCE: OnceLock<(Vec<Vec3>, f64)> = OnceLock::new();
    REFERENCE.get_or_init(|| {
        let reference = final_positions(Method::Dopri5, 0.01, Some(1e-12));
        let looser = rms_distance(
            &reference,
            &final_positions(Method::Dopri5, 0.01, Some(1e-11)),
        );
        let rk4 = rms_distance(&reference, &final_positions(Method::Rk4, 1e-4, None));
        println!("reference: dopri5 1e-12 vs dopri5 1e-11 {looser:.3e}, vs rk4 h 1e-4 {rk4:.3e}");
        assert!(
            looser < 1e-11 && rk4 < 1e-11,
            "the reference is not settled"
        );
        (reference, looser.max(rk4))
    })
}

/// What each method is measured at: step sizes (from coarse to fine), or for dopri5 the
/// tolerances at outer steps of 0.1 s.
fn sweep(method: Method) -> Vec<f64> {
    let halvings = |h0: f64, n: i32| (0..n).map(|k| h0 / 2f64.powi(k)).collect();
    match method {
        // Explicit Euler needs h below about kd/ks = 1e-3 on the fastest spring mode.
        Method::Euler => halvings(1e-3, 6),
        Method::SymplecticEuler => halvings(4e-3, 6),
        Method::Midpoint => halvings(4e-3, 5),
        Method::Rk4 => halvings(1e-2, 4),
        Method::Dopri5 => (3..=9).map(|e| 10f64.powi(-e)).collect(),
        Method::Dop853 => (3..=8).map(|e| 10f64.powi(-e)).collect(),
        Method::ImplicitEuler => halvings(2.5e-3, 5),
        Method::Bdf2 => halvings(5e-3, 5),
        // Not an ODE integrator (not in Method::ALL, which this file sweeps).
        Method::Xpbd => unreachable!("xpbd is measured in tests/constraints"),
    }
}

/// Fitted order tolerance: |slope - Method::order| <= ORDER_TOL.
const ORDER_TOL: f64 = 0.15;

/// An adaptive method's error at tolerance tol lies in [tol / ADAPTIVE_SPAN, tol].
const ADAPTIVE_SPAN: f64 = 100.0;

/// Every integrator of Method::ALL on the windy chain: the final-time RMS position error
/// against the reference at each h of its sweep falls monotonically, stays above 100 times
/// the reference's own uncertainty, and its least-squares log-log slope against h is
/// Method::order within 0.15. Dormand-Prince, whose step the controller picks, is measured
/// against its tolerance instead: at rtol = atol = 1e-3 .. 1e-9 (dop853: 1e-8) the error falls with every
/// decade and lies between tol / 100 and tol. Measured (printed): slopes 1.005 (euler),
/// 1.001 (symplectic_euler), 2.001 (midpoint), 3.958 (rk4), 0.987 (implicit_euler), 1.983
/// (bdf2); dopri5's error from 0.15 tol (1e-3) to 0.04 tol (1e-9), dop853's (1e-3 .. 1e-8)
/// from 0.02 tol to 0.1 tol. The reference agrees
/// with its cross-checks to 3e-13; the smallest error measured is 1.3e-9.
#[test]
fn every_integrator_converges_at_its_order_on_a_windy_chain() {
    let (reference, uncertainty) = reference();
    let mut failures = Vec::new();
    for method in Method::ALL {
        let xs = sweep(method);
        let errors: Vec<f64> = xs
            .iter()
            .map(|&x| {
                let x_end = if method.is_adaptive() {
                    final_positions(method, 0.1, Some(x))
                } else {
                    final_positions(method, x, None)
                };
                rms_distance(&x_end, reference)
            })
            .collect();
        let shown: Vec<String> = xs
            .iter()
            .zip(&errors)
            .map(|(x, e)| format!("{x:.3e}: {e:.3e}"))
            .collect();
        if errors.windows(2).any(|w| w[1] >= w[0]) {
            failures.push(format!("{method}: error did not fall: {shown:?}"));
        }
        if errors.iter().any(|&e| e < 100.0 * uncertainty) {
            failures.push(format!(
                "{method}: an error is within 100 times the reference's"
            ));
        }
        if method.is_adaptive() {
            println!("{method} (tol: error): {}", shown.join(", "));
            for (tol, e) in xs.iter().zip(&errors) {
                if !(tol / ADAPTIVE_SPAN..=*tol).contains(e) {
                    failures.push(format!(
                        "{method} at tol {tol:e}: error {e:e} not in [tol/{ADAPTIVE_SPAN}, tol]"
                    ));
                }
            }
            continue;
        }
        let slope = log_log_slope(&xs, &errors);
        let order = method.order() as f64;
        println!(
            "{method}: slope {slope:.3} (order {order}); h: error {}",
            shown.join(", ")
        );
        if (slope - order).abs() > ORDER_TOL {
            failures.push(format!(
                "{method}: slope {slope:.3}, order {order} +- {ORDER_TOL}"
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

// ---------------------------------------------------------------------------------------
// Dormand-Prince 5(4): stability on the real axis.

/// Dormand-Prince 5(4)'s real-axis stability limit, h times |eigenvalue| (docs/design.md,
/// "Integrators: facts to test against").
const DP_LIMIT: f64 = 3.3066;

/// Dormand-Prince's stability polynomial (of the fifth-order solution it propagates): on
/// y' = lambda y one step multiplies y by R(h lambda).
fn dp_stability(z: f64) -> f64 {
    1.0 + z
        + z * z / 2.0
        + z.powi(3) / 6.0
        + z.powi(4) / 24.0
        + z.powi(5) / 120.0
        + z.powi(6) / 600.0
}

/// Tolerances so loose that the controller accepts every step as given.
fn accept_all() -> Settings {
    Settings {
        rtol: 1e10,
        atol: 1e10,
        ..Settings::default()
    }
}

/// One free unit-mass particle in viscous drag kd = k: v' = -k v.
fn decay(k: f64) -> ParticleSystem {
    let mut p = Particles::default();
    p.push(Vec3::zeros(), Vec3::new(1.0, 0.0, 0.0), 1.0, false);
    let drag = Force::Drag(Drag {
        kd: k,
        targets: Targets::All,
    });
    ParticleSystem::new(p, vec![named("drag", drag)], vec![])
}

/// One fixed Dopri5 step on the decay at h k = `hk` (a single substep of h with the
/// controller off, `Dopri5::fixed_substep`): the factor v1 / v0.
fn dp_factor(hk: f64) -> f64 {
    let k = 10.0;
    let mut sys = decay(k);
    let v0 = sys.particles.v[0].x;
    let r = Dopri5::new(1).fixed_substep(&mut sys, hk / k);
    assert_eq!((r.substeps, r.rejected), (1, 0), "h k = {hk}");
    sys.particles.v[0].x / v0
}

/// Measured on the integrator itself: one fixed step on v' = -k v multiplies v by the
/// stability polynomial R(-h k) (to 1e-12, at h k from 0.5 to 4), and bisection on that
/// measured factor for |R(-h k)| = 1 between h k = 3 (|R| < 1) and 3.6 (|R| > 1) finds the
/// real-axis limit 3.3066 within 1 % (measured: 3.30657).
#[test]
fn dopri5_real_axis_stability_limit_is_3_3066() {
    for hk in [0.5, 1.0, 2.0, 3.0, 3.3, 3.4, 4.0] {
        let (measured, expect) = (dp_factor(hk), dp_stability(-hk));
        assert!(
            (measured - expect).abs() <= 1e-12,
            "h k = {hk}: factor {measured}, R(-h k) = {expect}"
        );
    }
    let (mut lo, mut hi) = (3.0, 3.6);
    assert!(dp_factor(lo).abs() < 1.0 && dp_factor(hi).abs() > 1.0);
    while hi - lo > 1e-9 {
        let mid = 0.5 * (lo + hi);
        if dp_factor(mid).abs() < 1.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let limit = 0.5 * (lo + hi);
    println!(
        "dopri5 real-axis limit: h k = {limit:.6} (R = {:.6})",
        dp_factor(limit)
    );
    assert!(
        (limit - DP_LIMIT).abs() <= 0.01 * DP_LIMIT,
        "limit {limit}, expected {DP_LIMIT} within 1 %"
    );
}

/// On v' = -k v (k = 4) at fixed steps, 1000 steps: at h k = 0.99 x 3.3066 every step
/// multiplies v by R(-h k) = 0.941 (to 1e-9 relative) and v falls below 1e-3 of its start
/// (measured: 3.8e-27); at 1.01 x 3.3066, R = 1.063 and v grows past 1e3 (measured: 2.2e26).
#[test]
fn dopri5_decays_just_below_its_limit_and_grows_just_above() {
    let k = 4.0;
    for (hk, decays) in [(0.99 * DP_LIMIT, true), (1.01 * DP_LIMIT, false)] {
        let (mut sys, mut dp) = (decay(k), Dopri5::new(1));
        let r = dp_stability(-hk);
        let v0 = sys.particles.v[0].x;
        for n in 1..=1000 {
            let before = sys.particles.v[0].x;
            dp.fixed_substep(&mut sys, hk / k);
            let after = sys.particles.v[0].x;
            assert!(
                (after - r * before).abs() <= 1e-9 * (r * before).abs(),
                "h k = {hk}, step {n}: {before:e} -> {after:e}, R = {r}"
            );
        }
        let ratio = (sys.particles.v[0].x / v0).abs();
        println!("dopri5 decay at h k = {hk:.4}: R = {r:.5}, |v(1000) / v(0)| = {ratio:.3e}");
        if decays {
            assert!(ratio < 1e-3, "h k = {hk}: |v| ratio {ratio:e}");
        } else {
            assert!(ratio > 1e3, "h k = {hk}: |v| ratio {ratio:e}");
        }
    }
}

/// The adaptive controller on a stiff decay: v' = -k v, k = 1000, rtol = atol = 1e-3, so
/// that once v is down at the tolerance only stability limits the step. Stepping one
/// proposed step at a time (each outer step is the controller's own proposal, so the run is
/// the free-running controller's) for 20 000 steps: the accepted h k then gather at the
/// limit, and v neither decays away nor grows. Measured over the second half, on the steps
/// accepted as proposed: the geometric mean of h k is the limit 3.3066 within 1 %, their range
/// reaches to within 1 % of it, and v stays within [1e-6, 1e-1] of its start. (System time
/// advances with every step, as `Simulation::step` advances it, so the integrator's own
/// trajectory carries over: the PI controller then settles onto the limit, measured 3.3066
/// with no rejection; when every step restarted its substep at the tick, before dense
/// output, h k cycled around it between about 2.5 and 4.5 with a fifth rejected.)
#[test]
fn dopri5_adaptive_steps_on_a_stiff_decay_hover_at_the_stability_limit() {
    let k = 1000.0;
    let mut sys = decay(k);
    let settings = Settings {
        rtol: 1e-3,
        atol: 1e-3,
        ..Settings::default()
    };
    let mut dp = Dopri5::new(1);
    dp.step(&mut sys, 1e-3, &settings).unwrap();
    sys.t += 1e-3;
    let (mut hks, mut other) = (Vec::new(), 0);
    let (mut v_min, mut v_max) = (f64::INFINITY, 0.0f64);
    for n in 0..20_000 {
        let h = dp.proposed_step().expect("a proposal after a step");
        let r = dp.step(&mut sys, h, &settings).unwrap();
        sys.t += h;
        if n >= 10_000 {
            if (r.substeps, r.rejected) == (1, 0) {
                hks.push(h * k);
            } else {
                other += 1;
            }
            let v = sys.particles.v[0].x.abs();
            v_min = v_min.min(v);
            v_max = v_max.max(v);
        }
    }
    let geometric = (hks.iter().map(|x| x.ln()).sum::<f64>() / hks.len() as f64).exp();
    let (lo, hi) = hks.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &x| {
        (lo.min(x), hi.max(x))
    });
    println!(
        "dopri5 adaptive, k = {k}: {} steps accepted as proposed, {other} with a rejection; \
         h k geometric mean {geometric:.4}, range [{lo:.3}, {hi:.3}]; |v| in [{v_min:.2e}, {v_max:.2e}]",
        hks.len()
    );
    assert!(hks.len() > 5_000);
    assert!(
        (geometric - DP_LIMIT).abs() <= 0.01 * DP_LIMIT,
        "geometric mean h k {geometric}, expected {DP_LIMIT} within 1 %"
    );
    assert!(lo <= 1.01 * DP_LIMIT && hi >= 0.99 * DP_LIMIT);
    assert!(
        v_min > 1e-6 && v_max < 1e-1,
        "|v| in [{v_min:e}, {v_max:e}]"
    );
}

// ---------------------------------------------------------------------------------------
// Dormand-Prince 5(4): local order.

/// One unit-mass particle in a swirling attractor (attract 1 N, swirl 0.5 N about z,
/// softening 0.3 m) and a gusting wind (k = 0.5 N s/m, air velocity (0.2, 0, 0) +
/// (0.5, 1, 0.5) sin(2 pi t) m/s): smooth, nonlinear and time dependent.
fn swirl_in_wind() -> ParticleSystem {
    let mut p = Particles::default();
    p.push(Vec3::zeros(), Vec3::zeros(), 1.0, false);
    let vortex = Force::Radial(Radial {
        center: Vec3::zeros(),
        axis: Vec3::z(),
        attract: 1.0,
        swirl: 0.5,
        softening: 0.3,
        targets: Targets::All,
    });
    let wind = Force::Wind(Wind {
        k: 0.5,
        velocity: Vec3::new(0.2, 0.0, 0.0),
        gust: Vec3::new(0.5, 1.0, 0.5),
        frequency: 1.0,
        targets: Targets::All,
    });
    ParticleSystem::new(
        p,
        vec![named("vortex", vortex), named("wind", wind)],
        vec![],
    )
}

/// What is measured: the local error of one Dopri5 step, the distance in phase space
/// sqrt(|dx|^2 + |dv|^2) between the fifth-order solution it propagates after a single
/// substep of h from (t0, x0, v0) = (0.3 s, (1, 0.2, 0) m, (0.1, 0.9, 0.3) m/s) and the
/// exact solution there (RK4 with h / 4000 steps, error below 1e-15). The step is one
/// substep, accepted as given (tolerances of 1e10, checked: one substep, no rejection), from
/// the same state for every h. Over h = 0.2, 0.1, 0.05, 0.025 s the error falls as h^6:
/// fitted slope 6 within 0.3 (measured: 6.18; errors 6.4e-7 .. 1.7e-12).
#[test]
fn dopri5_local_error_falls_as_h_to_the_6() {
    let (t0, x0, v0) = (0.3, [[1.0, 0.2, 0.0]], [[0.1, 0.9, 0.3]]);
    let mut base = Simulation::new(swirl_in_wind(), Method::Dopri5, 1.0, accept_all());
    // The warm-up brings the controller's proposal past every h below; then back to (t0, x0, v0).
    base.step().unwrap();
    base.restore(0, t0, &x0, &v0);
    let hs = [0.2, 0.1, 0.05, 0.025];
    let mut errors = Vec::new();
    for h in hs {
        let mut sim = base.clone();
        sim.set_dt(h).unwrap();
        let r = sim.step().unwrap();
        assert_eq!((r.substeps, r.rejected), (1, 0), "h = {h}");
        let n = 4000;
        let mut exact = Simulation::new(swirl_in_wind(), Method::Rk4, h / n as f64, accept_all());
        exact.restore(0, t0, &x0, &v0);
        for _ in 0..n {
            exact.step().unwrap();
        }
        let e = ((sim.x()[0] - exact.x()[0]).norm_squared()
            + (sim.v()[0] - exact.v()[0]).norm_squared())
        .sqrt();
        errors.push(e);
    }
    let slope = log_log_slope(&hs, &errors);
    let shown: Vec<String> = hs
        .iter()
        .zip(&errors)
        .map(|(h, e)| format!("h {h}: {e:.3e}"))
        .collect();
    println!("dopri5 local error: slope {slope:.3}; {}", shown.join(", "));
    assert!(errors.windows(2).all(|w| w[1] < w[0]), "{shown:?}");
    assert!(
        (slope - 6.0).abs() <= 0.3,
        "slope {slope}, expected 6 +- 0.3 ({shown:?})"
    );
}
