//! An undamped spring of rest length 0 between a pinned particle and a free one, started at
//! the pinned one with a speed: x'' = -w^2 x through d = 0, every half period, against its
//! closed forms. The force is -ks d at every length, so the oscillator neither stalls near
//! d = 0 nor has a length scale.

mod common;

use common::named;
use particled::sim::force::{Force, Springs};
use particled::sim::{Method, ParticleSystem, Particles, Scene, Settings, Simulation, Vec3};

/// w = 10 rad/s on a unit mass.
const W: f64 = 10.0;
const H: f64 = 1e-3;
/// Ten periods.
const STEPS: usize = 6_283;

/// The anchor pinned at the origin, the particle at the origin too with speed `v0` along x:
/// x(t) = (v0 / w) sin(w t).
fn through_the_anchor(v0: f64) -> ParticleSystem {
    let mut p = Particles::default();
    p.push(Vec3::zeros(), Vec3::zeros(), 1.0, true);
    p.push(Vec3::zeros(), Vec3::new(v0, 0.0, 0.0), 1.0, false);
    let spring = Force::Springs(Springs {
        ks: W * W,
        kd: 0.0,
        pairs: vec![[0, 1]],
        rest: vec![0.0],
        edge_base: 0,
    });
    ParticleSystem::new(p, vec![named("spring", spring)], vec![])
}

fn run(sys: ParticleSystem, method: Method, settings: Settings) -> Vec<(f64, Vec3, Vec3)> {
    let mut sim = Simulation::new(sys, method, H, settings);
    (0..STEPS)
        .map(|_| {
            sim.step().unwrap();
            (sim.time(), sim.x()[1], sim.v()[1])
        })
        .collect()
}

/// Symplectic Euler on x'' = -w^2 x from x0 = 0 is x_n = h v0 sin(n theta) / sin(theta) with
/// cos(theta) = 1 - h^2 w^2 / 2, exactly (its own solution, of the analytic x(t) to O(h^2)
/// in amplitude and phase). Over ten periods, through twenty crossings of d = 0, the run
/// keeps to it within 1e-11 of the amplitude, and to the analytic (v0 / w) sin(w t) within
/// 3e-4 of it (the closed form's own phase lag over n steps is n (wh)^3 / 24 = 2.6e-4 here);
/// y and z stay 0.
#[test]
fn symplectic_euler_follows_its_closed_form_through_the_anchor() {
    let v0 = 2.0;
    let amplitude = v0 / W;
    let theta = (1.0 - H * H * W * W / 2.0).acos();
    let mut worst = (0.0f64, 0.0f64);
    for (n, (t, x, _)) in run(
        through_the_anchor(v0),
        Method::SymplecticEuler,
        Settings::default(),
    )
    .into_iter()
    .enumerate()
    {
        let own = H * v0 * ((n + 1) as f64 * theta).sin() / theta.sin();
        let exact = amplitude * (W * t).sin();
        worst.0 = worst.0.max((x.x - own).abs());
        worst.1 = worst.1.max((x.x - exact).abs());
        assert_eq!((x.y, x.z), (0.0, 0.0));
    }
    println!(
        "symplectic euler: off its closed form by {:.1e} A, off x(t) by {:.1e} A",
        worst.0 / amplitude,
        worst.1 / amplitude
    );
    assert!(worst.0 <= 1e-11 * amplitude, "{:e}", worst.0);
    assert!(worst.1 <= 3e-4 * amplitude, "{:e}", worst.1);
}

/// RK4 at h = 1 ms follows x(t) = (v0 / w) sin(w t) and v(t) = v0 cos(w t) within 1e-8 of the
/// amplitudes over ten periods, through twenty crossings of d = 0 (its phase error there:
/// n (wh)^5 / 120 = 5.2e-9).
#[test]
fn rk4_follows_the_analytic_oscillation_through_the_anchor() {
    let v0 = 2.0;
    let amplitude = v0 / W;
    let mut worst = 0.0f64;
    for (t, x, v) in run(through_the_anchor(v0), Method::Rk4, Settings::default()) {
        let (s, c) = (W * t).sin_cos();
        worst = worst.max((x.x - amplitude * s).abs() / amplitude);
        worst = worst.max((v.x - v0 * c).abs() / v0);
    }
    println!("rk4: off the analytic oscillation by {worst:.1e} of the amplitude");
    assert!(worst <= 1e-8, "{worst:e}");
}

/// The law has no length scale: an oscillation of amplitude 2^-45 m (2.8e-14 m, all of it
/// inside the 1e-12 m below which a spring has no direction) is the amplitude-1 one scaled
/// by 2^-45 bit for bit, with every fixed-step explicit integrator (every operation of
/// theirs scales exactly by a power of two; the adaptive ones' absolute tolerance does not). Before, the spring exerted no force below 1e-12 m: the
/// particle drifted off at its starting speed until it was 1e-12 m out (35 times the
/// amplitude), and swung at that distance.
#[test]
fn an_oscillation_far_below_1e_minus_12_is_the_large_one_scaled_bit_for_bit() {
    let scale = 2f64.powi(-45);
    for method in [
        Method::Euler,
        Method::SymplecticEuler,
        Method::Midpoint,
        Method::Rk4,
    ] {
        let big = run(through_the_anchor(W), method, Settings::default());
        let small = run(through_the_anchor(W * scale), method, Settings::default());
        let reach = small.iter().map(|(_, x, _)| x.norm()).fold(0.0, f64::max);
        println!("{method}: amplitude {reach:.3e} m for A = {scale:.3e} m");
        for (n, ((_, xb, vb), (_, xs, vs))) in big.iter().zip(&small).enumerate() {
            assert_eq!(*xs, xb * scale, "{method} step {n}");
            assert_eq!(*vs, vb * scale, "{method} step {n}");
        }
        // Explicit Euler's amplitude grows by (1 + h^2 w^2)^(n/2), 1.369 over these steps.
        let growth = match method {
            Method::Euler => (1.0 + H * H * W * W).powf(STEPS as f64 / 2.0),
            _ => 1.0,
        };
        assert!(
            reach <= 1.001 * growth * scale,
            "{method}: reached {reach:e}"
        );
    }
}

/// The linearized implicit Euler step (`integrator.newton_max_iter = 1`) on this linear
/// system is backward Euler itself: every step divides w^2 x^2 + v^2 by 1 + h^2 w^2, within
/// 1e-12, the first one from d = 0 included (its Jacobian is ks I there as everywhere).
/// So does the default Newton iteration. Before, the first step had no stiffness at d = 0
/// and multiplied it by 1 + h^2 w^2 instead.
#[test]
fn implicit_euler_divides_the_oscillators_energy_by_one_plus_h2_w2_from_the_anchor_on() {
    let v0 = 2.0;
    let factor = 1.0 + H * H * W * W;
    let mut failed = Vec::new();
    for newton_max_iter in [1, 20] {
        let settings = Settings {
            newton_max_iter,
            ..Settings::default()
        };
        let mut e = v0 * v0;
        let mut worst = 0.0f64;
        for (t, x, v) in run(through_the_anchor(v0), Method::ImplicitEuler, settings) {
            let next = W * W * x.x * x.x + v.x * v.x;
            worst = worst.max((e / next / factor - 1.0).abs());
            e = next;
            assert!(t > 0.0);
        }
        println!("implicit euler (newton_max_iter {newton_max_iter}): per-step factor off by {worst:.1e}");
        if worst > 1e-12 {
            failed.push((newton_max_iter, worst));
        }
    }
    assert!(
        failed.is_empty(),
        "(newton_max_iter, factor error): {failed:?}"
    );
}

/// A scene may declare a spring of rest length 0 between particles that start at the same
/// point (it has a force there: none): it loads, and its oscillator swings through the
/// anchor as the closed form says (rk4, within 1e-9 of the amplitude after one period).
#[test]
fn a_scene_with_a_zero_length_spring_between_coincident_particles_loads_and_swings() {
    let text = format!(
        "name = \"zero\"\n[run]\nintegrator = \"rk4\"\ndt = {H}\n\
         [[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\npinned = true\n\
         [[particles]]\nx = [0.0, 0.0, 0.0]\nv = [0.0, 0.0, 2.0]\nmass = 1.0\n\
         [forces.s]\ntype = \"springs\"\nks = {}\npairs = [[0, 1]]\nrest = [0.0]\n",
        W * W
    );
    let scene = Scene::parse(&text, "zero.toml").unwrap_or_else(|e| panic!("{e}"));
    let mut sim = scene.build();
    let quarter = (std::f64::consts::FRAC_PI_2 / W / H).round() as usize;
    let mut peak = 0.0f64;
    for _ in 0..4 * quarter {
        sim.step().unwrap();
        peak = peak.max(sim.x()[1].z);
    }
    let z = sim.x()[1].z;
    let exact = 0.2 * (W * sim.time()).sin();
    println!(
        "scene: peak {peak:.6} m (0.2), z {z:.3e} at t = {:.4} (exact {exact:.3e})",
        sim.time()
    );
    assert!((peak - 0.2).abs() <= 1e-5, "peak {peak}");
    assert!((z - exact).abs() <= 1e-9 * 0.2, "z {z} vs {exact}");
}
