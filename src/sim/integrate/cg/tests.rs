//! Conjugate gradients against known answers: solves, warm starts, breakdowns, the iteration
//! cap, the contact filter, and the same bits on a pool as serially.

use super::*;
use crate::sim::matrix::EdgeBlock;

/// A matrix with the given diagonal blocks and off-diagonal blocks c_e I per edge, and
/// the plain block-Jacobi preconditioner.
fn matrix(diag: &[Mat3], edges: &[[u32; 2]], coupling: &[f64]) -> SystemMatrix {
    let mut a = SystemMatrix::new(diag.len(), edges);
    for (b, &c) in a.blocks.iter_mut().zip(coupling) {
        *b = EdgeBlock {
            n: Vec3::x(),
            alpha: -c,
            beta: 0.0,
        };
    }
    a.diag.copy_from_slice(diag);
    for (inv, d) in a.inv_diag.iter_mut().zip(diag) {
        *inv = d.try_inverse().unwrap();
    }
    a
}

fn serial() -> Lanes {
    Lanes::serial()
}

#[test]
fn solves_a_spd_system_and_keeps_pinned_rows_zero() {
    // A chain of three blocks: SPD tridiagonal.
    let mut a = matrix(
        &[Mat3::identity() * 4.0; 3],
        &[[0, 1], [1, 2]],
        &[-1.0, -1.0],
    );
    let b = [
        Vec3::new(1.0, 2.0, 3.0),
        Vec3::new(0.0, -1.0, 0.5),
        Vec3::new(2.0, 0.0, 1.0),
    ];
    let mut x = [Vec3::zeros(); 3];
    let mut cg = Cg::new(3);
    let pinned = [false, false, true];
    let filter = Filter::pinned(&pinned);
    let rep = cg
        .solve(
            &mut a,
            &b,
            &mut x,
            Start::Zero,
            &filter,
            1e-12,
            100,
            &serial(),
        )
        .unwrap();
    assert!(rep.iters <= 6 && rep.converged && !rep.breakdown);
    assert_eq!(x[2], Vec3::zeros());
    // Free rows satisfy A x = b with the pinned column removed.
    let mut y = [Vec3::zeros(); 3];
    a.mul(&x, &mut y, &serial());
    for i in 0..2 {
        assert!((y[i] - b[i]).norm() < 1e-10);
    }
}

#[test]
fn a_warm_start_at_the_answer_takes_no_iteration_and_a_bad_one_is_dropped() {
    let mut a = matrix(
        &[Mat3::identity() * 4.0; 3],
        &[[0, 1], [1, 2]],
        &[-1.0, -1.0],
    );
    let b = [
        Vec3::new(1.0, 2.0, 3.0),
        Vec3::new(0.0, -1.0, 0.5),
        Vec3::new(2.0, 0.0, 1.0),
    ];
    let filter = Filter::pinned(&[false; 3]);
    let mut cg = Cg::new(3);
    let mut x = [Vec3::zeros(); 3];
    cg.solve(
        &mut a,
        &b,
        &mut x,
        Start::Zero,
        &filter,
        1e-14,
        100,
        &serial(),
    )
    .unwrap();
    let answer = x;
    let rep = cg
        .solve(
            &mut a,
            &b,
            &mut x,
            Start::Given,
            &filter,
            1e-10,
            100,
            &serial(),
        )
        .unwrap();
    assert!(rep.converged && rep.iters == 0, "{rep:?}");
    assert_eq!(x, answer);
    // A start that raises the quadratic above its value at zero (here -2 x*) is
    // dropped: the solve is the one from zero, iteration for iteration.
    let mut bad = answer.map(|v| -2.0 * v);
    let from_bad = cg
        .solve(
            &mut a,
            &b,
            &mut bad,
            Start::Given,
            &filter,
            1e-12,
            100,
            &serial(),
        )
        .unwrap();
    let mut zero = [Vec3::zeros(); 3];
    let from_zero = cg
        .solve(
            &mut a,
            &b,
            &mut zero,
            Start::Zero,
            &filter,
            1e-12,
            100,
            &serial(),
        )
        .unwrap();
    assert_eq!(from_bad, from_zero);
    assert_eq!(bad, zero);
}

#[test]
fn regression_tiny_right_hand_side_is_solved_not_a_breakdown() {
    // A stiff system at rest to within 1e-160: |b|^2 is still representable, but
    // p^T A p ~ |b|^2 / 1e6 underflowed to 0 and was reported as a breakdown.
    let mut a = matrix(&[Mat3::identity() * 1e6; 2], &[[0, 1]], &[-1e5]);
    let b = [Vec3::new(1e-160, 0.0, 0.0), Vec3::new(0.0, 2e-160, 0.0)];
    let mut x = [Vec3::zeros(); 2];
    let filter = Filter::pinned(&[false, false]);
    Cg::new(2)
        .solve(
            &mut a,
            &b,
            &mut x,
            Start::Zero,
            &filter,
            1e-12,
            20,
            &serial(),
        )
        .unwrap();
    let mut y = [Vec3::zeros(); 2];
    a.mul(&x, &mut y, &serial());
    for i in 0..2 {
        assert!((y[i] - b[i]).norm() <= 1e-12 * 2e-160, "{:?}", y[i]);
    }
}

#[test]
fn indefinite_matrix_is_a_breakdown_not_an_answer() {
    // The block preconditioner of diag(1, -1, 1) is indefinite too: r^T z < 0 at once.
    let mut a = matrix(&[Mat3::from_diagonal(&Vec3::new(1.0, -1.0, 1.0))], &[], &[]);
    let b = [Vec3::new(0.0, 1.0, 0.0)];
    let mut x = [Vec3::zeros()];
    let filter = Filter::pinned(&[false]);
    let rep = Cg::new(1)
        .solve(
            &mut a,
            &b,
            &mut x,
            Start::Zero,
            &filter,
            1e-10,
            10,
            &serial(),
        )
        .unwrap();
    assert!(rep.breakdown && !rep.converged, "{rep:?}");
    assert_eq!(rep.iters, 0);
    assert_eq!(x[0], Vec3::zeros());
}

#[test]
fn indefinite_coupling_is_a_breakdown_at_p_a_p_and_keeps_the_iterate() {
    // Positive diagonal blocks (so r^T z > 0) coupled into an indefinite matrix: the
    // 2x2 [[1, 2], [2, 1]] per axis has eigenvalues 3 and -1.
    let mut a = matrix(&[Mat3::identity(); 2], &[[0, 1]], &[2.0]);
    let b = [Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
    let mut x = [Vec3::zeros(); 2];
    let filter = Filter::pinned(&[false, false]);
    let rep = Cg::new(2)
        .solve(
            &mut a,
            &b,
            &mut x,
            Start::Zero,
            &filter,
            1e-12,
            10,
            &serial(),
        )
        .unwrap();
    // b lies in the eigenvalue -1 space: p^T A p = -|p|^2 at the first iteration.
    assert!(rep.breakdown && !rep.converged, "{rep:?}");
    assert_eq!(rep.iters, 0);
}

#[test]
fn the_iteration_cap_keeps_a_descent_iterate() {
    // A 1-D Laplacian chain of 30 blocks needs ~30 iterations; stop after 3.
    let n = 30;
    let edges: Vec<[u32; 2]> = (0..n as u32 - 1).map(|i| [i, i + 1]).collect();
    let mut a = matrix(
        &vec![Mat3::identity() * 2.001; n],
        &edges,
        &vec![-1.0; n - 1],
    );
    let b: Vec<Vec3> = (0..n)
        .map(|i| Vec3::new(1.0, (i as f64).sin(), 0.5))
        .collect();
    let mut x = vec![Vec3::zeros(); n];
    let filter = Filter::pinned(&vec![false; n]);
    let rep = Cg::new(n)
        .solve(
            &mut a,
            &b,
            &mut x,
            Start::Zero,
            &filter,
            1e-12,
            3,
            &serial(),
        )
        .unwrap();
    assert!(
        !rep.converged && !rep.breakdown && rep.iters == 3,
        "{rep:?}"
    );
    // CG lowers the quadratic 1/2 x^T A x - b^T x below its value 0 at the start (its
    // residual need not fall), so b^T x > 1/2 x^T A x > 0: a descent direction.
    let mut ax = vec![Vec3::zeros(); n];
    let xax = a.mul(&x, &mut ax, &serial());
    let btx: f64 = b.iter().zip(&x).map(|(b, x)| b.dot(x)).sum();
    assert!(
        btx > 0.5 * xax && xax > 0.0,
        "b^T x = {btx}, x^T A x = {xax}"
    );
}

#[test]
fn a_contact_filter_keeps_the_solution_tangent_to_its_plane() {
    let mut a = matrix(&[Mat3::identity() * 3.0; 2], &[[0, 1]], &[-1.0]);
    let b = [Vec3::new(1.0, -2.0, 0.5), Vec3::new(0.0, 1.0, 1.0)];
    let mut filter = Filter::pinned(&[false, false]);
    let n = Vec3::y();
    filter.push(0, Mat3::identity() - n * n.transpose());
    let mut x = [Vec3::zeros(); 2];
    let rep = Cg::new(2)
        .solve(
            &mut a,
            &b,
            &mut x,
            Start::Zero,
            &filter,
            1e-13,
            20,
            &serial(),
        )
        .unwrap();
    assert!(rep.converged);
    assert_eq!(x[0].y, 0.0);
    // The filtered rows satisfy S (A x - b) = 0.
    let mut y = [Vec3::zeros(); 2];
    a.mul(&x, &mut y, &serial());
    let mut r = [y[0] - b[0], y[1] - b[1]];
    filter.apply(&mut r);
    assert!(r[0].norm() < 1e-12 && r[1].norm() < 1e-12, "{r:?}");
}

#[test]
fn a_solve_on_a_pool_is_the_serial_solve_bit_for_bit() {
    let n = 3000;
    let edges: Vec<[u32; 2]> = (0..n as u32 - 1)
        .map(|i| [i, i + 1])
        .chain((0..n as u32 - 40).map(|i| [i, i + 40]))
        .collect();
    let coupling: Vec<f64> = (0..edges.len())
        .map(|e| -1.0 - 0.01 * (e % 7) as f64)
        .collect();
    let diag: Vec<Mat3> = (0..n)
        .map(|i| Mat3::identity() * (4.2 + (i % 3) as f64))
        .collect();
    let b: Vec<Vec3> = (0..n)
        .map(|i| Vec3::new((i as f64).sin(), 1.0, (0.1 * i as f64).cos()))
        .collect();
    let filter = Filter::pinned(&(0..n).map(|i| i % 97 == 0).collect::<Vec<_>>());
    let run = |lanes: &Lanes| {
        let mut a = matrix(&diag, &edges, &coupling);
        let mut x = vec![Vec3::zeros(); n];
        let rep = Cg::new(n)
            .solve(&mut a, &b, &mut x, Start::Zero, &filter, 1e-10, 500, lanes)
            .unwrap();
        (rep, x)
    };
    let (rep, x) = run(&serial());
    assert!(rep.converged, "{rep:?}");
    for threads in [2, 4] {
        let (rep_p, x_p) = run(&Lanes::new(threads).unwrap());
        assert_eq!(rep, rep_p);
        assert!(x.iter().zip(&x_p).all(|(a, b)| a
            .iter()
            .zip(b.iter())
            .all(|(p, q)| p.to_bits() == q.to_bits())));
    }
}
