//! Springs started compressed, where the exact stiffness would make the solve indefinite: a
//! closed loop at half its rest lengths and a single half-length spring solve at large steps.

use crate::common::{dense, named};
use nalgebra::DMatrix;
use particled::sim::force::{Force, JacobianMode, Springs};
use particled::sim::{Method, ParticleSystem, Particles, Settings, Simulation, Vec3};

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
