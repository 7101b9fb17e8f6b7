//! Energy on the hanging chain released from horizontal: at 60 Hz it never exceeds its start
//! and settles as backward Euler's damping of the slowest swing predicts; at 240 Hz and near
//! equilibrium it never rises at all.

use crate::{hanging_chain, hanging_equilibrium_energy, run_chain, CHAIN, G};
use nalgebra::{DMatrix, SymmetricEigen};
use particled::sim::{Method, Settings, Simulation, Vec3};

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
