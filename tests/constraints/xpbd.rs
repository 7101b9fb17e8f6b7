//! XPBD: as alpha -> 0 the compliant rod's stretch shrinks toward the hard constraint's
//! drift; at alpha = 1/k with more and more substeps the motion tends to the penalty
//! spring's, computed by rk4 at a fine step.

use crate::parse;
use particled::sim::params::Value;
use particled::sim::{Simulation, Vec3};

const H: f64 = 1.0 / 60.0;
const K: f64 = 100.0;

/// A unit mass hanging from a pin at the origin by a link of rest length 1, released at
/// rest under gravity from `start`: (1.2, -0.5, 0) stretches it by 0.3 (an elastic
/// pendulum), (0.8, -0.6, 0) starts it at its length. `link` is the TOML of the link
/// between particles 0 (pinned) and 1.
fn pendulum(link: &str, integrator: &str, dt: f64, substeps: u32, start: [f64; 2]) -> Simulation {
    parse(&format!(
        "name = \"pendulum\"\n[run]\nintegrator = \"{integrator}\"\ndt = {dt}\nsubsteps = {substeps}\n\
         [[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\npinned = true\n\
         [[particles]]\nx = [{}, {}, 0.0]\nmass = 1.0\n\
         {link}\
         [forces.gravity]\ntype = \"gravity\"\ng = [0.0, -9.81, 0.0]\n",
        start[0], start[1]
    ))
    .build()
}

const STRETCHED: [f64; 2] = [1.2, -0.5];
const AT_LENGTH: [f64; 2] = [0.8, -0.6];

fn rod(alpha: f64) -> String {
    format!("[constraints.link]\ntype = \"distance\"\nparticles = [0, 1]\nlength = 1.0\nalpha = {alpha}\n")
}

fn spring() -> String {
    format!("[forces.link]\ntype = \"springs\"\nks = {K}\npairs = [[0, 1]]\nrest = [1.0]\n")
}

/// The trajectory of the last particle sampled every `every` steps for `seconds`.
fn trajectory(sim: &mut Simulation, seconds: f64, every: usize) -> Vec<Vec3> {
    let last = sim.system.len() - 1;
    let n = (seconds / sim.dt()).round() as usize;
    let mut out = Vec::new();
    for i in 1..=n {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        if i % every == 0 {
            out.push(sim.x()[last]);
        }
    }
    out
}

fn rms(a: &[Vec3], b: &[Vec3]) -> f64 {
    assert_eq!(a.len(), b.len());
    (a.iter()
        .zip(b)
        .map(|(a, b)| (a - b).norm_squared())
        .sum::<f64>()
        / a.len() as f64)
        .sqrt()
}

#[test]
fn the_rods_stretch_shrinks_with_its_compliance_to_the_hard_constraints() {
    let mut stretches = Vec::new();
    for alpha in [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 0.0] {
        let mut sim = pendulum(&rod(alpha), "xpbd", H, 10, AT_LENGTH);
        let mut worst = 0.0f64;
        for _ in 0..300 {
            sim.step().unwrap();
            worst = worst.max(((sim.x()[1] - sim.x()[0]).norm() - 1.0).abs());
        }
        println!("alpha {alpha:e}: largest |C| over 5 s {worst:.3e} m");
        stretches.push((alpha, worst));
    }
    for pair in stretches.windows(2) {
        assert!(pair[1].1 < pair[0].1, "not shrinking: {stretches:?}");
    }
    // A compliant rod stretches by about its tension times alpha (the tension is at most
    // m (g + v^2 / r), some 40 N here); the hard one only by the substeps' rounding.
    for &(alpha, worst) in &stretches[..5] {
        assert!(worst < 60.0 * alpha + 1e-9, "alpha {alpha}: {worst}");
    }
    let hard = stretches[5].1;
    assert!(hard < 1e-9, "the hard rod stretched by {hard:e} m");
}

#[test]
fn a_rod_of_compliance_one_over_k_tends_to_the_spring_of_stiffness_k() {
    // Reference: the spring under rk4 at h = 1/6000 (sampled at the same 1/60 s instants).
    let reference = trajectory(
        &mut pendulum(&spring(), "rk4", H / 100.0, 1, STRETCHED),
        2.0,
        100,
    );
    // rk4 at half that step agrees with it to well below what is asserted below.
    let finer = trajectory(
        &mut pendulum(&spring(), "rk4", H / 200.0, 1, STRETCHED),
        2.0,
        200,
    );
    let reference_error = rms(&finer, &reference);
    assert!(reference_error < 1e-9, "{reference_error:e}");
    let mut errors = Vec::new();
    for substeps in [4, 16, 64, 256] {
        let mut sim = pendulum(&rod(1.0 / K), "xpbd", H, substeps, STRETCHED);
        let path = trajectory(&mut sim, 2.0, 1);
        let error = rms(&path, &reference);
        println!("xpbd, {substeps} substeps: RMS distance from the spring's path {error:.3e} m");
        errors.push(error);
    }
    // First order in the substep: each fourfold refinement cuts the error about fourfold.
    for pair in errors.windows(2) {
        assert!(pair[1] < 0.4 * pair[0], "{errors:?}");
    }
    assert!(errors[3] < 2e-3, "{errors:?}");
    // The same compliance set at run time through its parameter.
    let mut sim = pendulum(&rod(0.0), "xpbd", H, 256, STRETCHED);
    sim.set_params(&[("link.alpha".into(), Value::Float(1.0 / K))])
        .unwrap();
    let path = trajectory(&mut sim, 2.0, 1);
    assert!((rms(&path, &reference) - errors[3]).abs() < 1e-12);
}

#[test]
fn a_particle_on_a_compliant_line_moves_like_the_penalty_force() {
    // The penalty force [0, -k y] of the course notes and an on_line constraint of
    // compliance 1/k: the same oscillation across the line at w = sqrt(k / m) = 10 rad/s.
    let scene = |hold: &str, integrator: &str, dt: f64| {
        parse(&format!(
            "name = \"rail\"\n[run]\nintegrator = \"{integrator}\"\ndt = {dt}\nsubsteps = 200\n\
             [[particles]]\nx = [0.0, 0.1, 0.0]\nv = [1.0, 0.0, 0.0]\nmass = 1.0\n{hold}"
        ))
        .build()
    };
    let penalty = format!(
        "[forces.hold]\ntype = \"penalty\"\nk = {K}\nline = {{ point = [0.0, 0.0, 0.0], direction = [1.0, 0.0, 0.0] }}\n"
    );
    let line = format!(
        "[constraints.hold]\ntype = \"on_line\"\nparticle = 0\npoint = [0.0, 0.0, 0.0]\ndirection = [1.0, 0.0, 0.0]\nalpha = {}\n",
        1.0 / K
    );
    let reference = trajectory(&mut scene(&penalty, "rk4", H / 100.0), 2.0, 100);
    let path = trajectory(&mut scene(&line, "xpbd", H), 2.0, 1);
    let error = rms(&path, &reference);
    println!("compliant line against the penalty force: RMS {error:.3e} m (amplitude 0.1 m)");
    assert!(error < 2e-3, "{error:e}");
    // And the analytic answer: y = 0.1 cos(10 t), x = t.
    let last = path.last().unwrap();
    assert!((last.x - 2.0).abs() < 1e-9, "{last:?}");
    assert!((last.y - 0.1 * (20.0f64).cos()).abs() < 5e-3, "{last:?}");
}

/// The shipped XPBD particle-on-line: under a steady pull fy the compliant rail settles the
/// particle at y = fy alpha, the penalty force's fy / k; with alpha = 0 it stays on the line.
#[test]
fn the_xpbd_rail_settles_where_the_penalty_force_would() {
    let scene = crate::shipped("particle_on_line_xpbd");
    let mut sim = scene.build();
    sim.set_params(&[("pull.force".into(), Value::Vec3([0.0, 5.0, 0.0]))])
        .unwrap();
    // Undamped across the line (XPBD's own damping aside): average over the last second.
    let path = trajectory(&mut sim, 20.0, 1);
    let last: Vec<f64> = path[path.len() - 60..].iter().map(|x| x.y).collect();
    let mean = last.iter().sum::<f64>() / last.len() as f64;
    println!("mean y over the last second {mean:.6e} m; fy / k = 5e-3 m");
    assert!((mean - 5e-3).abs() < 1e-4, "{mean}");
    sim.set_params(&[("rail.alpha".into(), Value::Float(0.0))])
        .unwrap();
    let path = trajectory(&mut sim, 1.0, 1);
    assert!(path.iter().all(|x| x.y.abs() < 1e-12), "{:?}", path.last());
}

/// A grid with `links = "rods"` (a cloth for xpbd) projects its rods the same as the same
/// links written out one `distance` constraint each: the rods' own projection and the
/// general one agree to rounding, over a second of falling and swinging.
#[test]
fn a_grids_rods_project_as_the_same_links_as_distance_constraints() {
    let (rows, cols, step) = (4usize, 5usize, 0.1);
    let head = |links: &str| {
        format!(
            "name = \"sheet\"\n[run]\nintegrator = \"xpbd\"\ndt = {H}\nsubsteps = 8\n{links}\
             [forces.gravity]\ntype = \"gravity\"\ng = [0.0, -9.81, 0.0]\n"
        )
    };
    let grid = format!(
        "[[grids]]\nid = \"sheet\"\nrows = {rows}\ncols = {cols}\nrow_step = [0.0, 0.0, {step}]\n\
         col_step = [{step}, 0.0, 0.0]\nmass = 0.05\npinned = [[0, 0], [0, {}]]\n\
         links = \"rods\"\nalpha = 1e-4\nshear = true\n",
        cols - 1
    );
    let mut by_rods = parse(&head(&grid)).build();
    // The same particles and links: structural and shear pairs in the grid's order.
    let at = |r: usize, c: usize| r * cols + c;
    let mut text = String::new();
    for r in 0..rows {
        for c in 0..cols {
            let pinned = r == 0 && (c == 0 || c == cols - 1);
            text.push_str(&format!(
                "[[particles]]\nx = [{}, 0.0, {}]\nmass = 0.05\npinned = {pinned}\n",
                c as f64 * step,
                r as f64 * step
            ));
        }
    }
    let mut pairs = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            if c + 1 < cols {
                pairs.push((at(r, c), at(r, c + 1), ()));
            }
            if r + 1 < rows {
                pairs.push((at(r, c), at(r + 1, c), ()));
            }
            if r + 1 < rows && c + 1 < cols {
                pairs.push((at(r, c), at(r + 1, c + 1), ()));
                pairs.push((at(r, c + 1), at(r + 1, c), ()));
            }
        }
    }
    for (k, (a, b, _)) in pairs.iter().enumerate() {
        text.push_str(&format!(
            // Zero-padded: the constraints are projected in the order of their names.
            "[constraints.l{k:03}]\ntype = \"distance\"\nparticles = [{a}, {b}]\nlength = {}\nalpha = 1e-4\n",
            {
                let (ra, ca, rb, cb) = (a / cols, a % cols, b / cols, b % cols);
                let dx = (ca as f64 - cb as f64) * step;
                let dz = (ra as f64 - rb as f64) * step;
                (dx * dx + dz * dz).sqrt()
            }
        ));
    }
    let mut by_distance = parse(&head(&text)).build();
    assert_eq!(by_rods.system.constraints().rows(), pairs.len());
    for _ in 0..60 {
        by_rods.step().expect("a step");
        by_distance.step().expect("a step");
    }
    let worst = by_rods
        .x()
        .iter()
        .zip(by_distance.x())
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f64::max);
    assert!(worst < 1e-12, "the two projections part by {worst:e} m");
    // And the sheet did fall and swing.
    assert!(by_rods.x()[at(rows - 1, 2)].y < -0.05);
}
