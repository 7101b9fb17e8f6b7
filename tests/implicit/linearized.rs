//! The linearized Baraff-Witkin step: `newton_max_iter = 1` equals, bit for bit, the step
//! written out by hand from the public pieces, and agrees with a dense solve of its system.

use crate::common::dense;
use crate::{hanging_chain, hanging_equilibrium_energy, CHAIN};
use nalgebra::{DMatrix, DVector};
use particled::sim::force::JacobianMode;
use particled::sim::integrate::{Cg, Filter, Start};
use particled::sim::lanes::Lanes;
use particled::sim::params::Value;
use particled::sim::{Method, ParticleSystem, Settings, Simulation, Vec3};

/// The linearized Baraff-Witkin step written out from the public pieces: derivEval at the
/// start, A = M - h Jv - h^2 Jx and df/dx v0 assembled in one pass (the solver Jacobians),
/// b = h (f0 + h Jx v0), CG on the free rows started from the last step's dv (`warm`, none
/// at the first step), v1 = v0 + dv, x1 = x0 + h v1.
fn linearized_step_by_hand(
    sys: &mut ParticleSystem,
    h: f64,
    settings: &Settings,
    cg: &mut Cg,
    warm: &mut Option<Vec<Vec3>>,
) {
    let n = sys.len();
    let mut accel = vec![Vec3::zeros(); n];
    sys.derive_current(&mut accel);
    let mut a = sys.system_matrix();
    let mut jxv = vec![Vec3::zeros(); n];
    let p = &sys.particles;
    sys.assemble_system(
        (sys.t, &p.x, &p.v),
        h,
        false,
        Some((&p.v, &mut jxv)),
        &mut a,
        &Lanes::serial(),
    );
    let p = &mut sys.particles;
    let mut rhs = vec![Vec3::zeros(); n];
    for ((r, f), j) in rhs.iter_mut().zip(&p.f).zip(&jxv) {
        *r = h * (f + h * j);
    }
    let filter = Filter::pinned(&p.pinned);
    let (mut dv, start) = match warm.take() {
        Some(mut w) => {
            filter.apply(&mut w);
            (w, Start::Given)
        }
        None => (vec![Vec3::zeros(); n], Start::Zero),
    };
    cg.solve(
        &mut a,
        &rhs,
        &mut dv,
        start,
        &filter,
        settings.cg_tol,
        settings.cg_max_iter,
        &Lanes::serial(),
    )
    .unwrap();
    for (((x, v), dv), &pinned) in p.x.iter_mut().zip(p.v.iter_mut()).zip(&dv).zip(&p.pinned) {
        if !pinned {
            *v += dv;
            *x += h * *v;
        }
    }
    *warm = Some(dv);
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
    let mut warm = None;
    let bits = |v: &[Vec3]| -> Vec<u64> {
        v.iter()
            .flat_map(|p| p.iter().map(|c| c.to_bits()))
            .collect()
    };
    for step in 0..120 {
        let r = sim.step().unwrap();
        assert_eq!((r.newton_iters, r.deriv_evals), (1, 1), "step {step}");
        linearized_step_by_hand(&mut by_hand, h, &sim.settings, &mut cg, &mut warm);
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
