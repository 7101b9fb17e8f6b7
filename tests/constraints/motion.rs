//! Witkin's constraint force in motion: the particle on its line under a 100 N pull at
//! 60 Hz, the bead's pendulum period and energy, the rod chain's lengths; with rk4 and
//! symplectic Euler (and the others where they apply).

use crate::{parse, shipped, steps};
use particled::sim::params::Value;
use particled::sim::{Method, Simulation, Vec3};

const H: f64 = 1.0 / 60.0;

/// The constrained particle-on-line under a steady pull `force`, at h = 1/60 for `seconds`,
/// with its line along the unit `direction` through the origin: the largest distance from
/// the line seen after any step.
fn line_drift(method: Method, force: Vec3, direction: Vec3, seconds: f64) -> (Simulation, f64) {
    let scene = shipped("particle_on_line_constrained");
    let text = include_str!("../../config/scenes/particle_on_line_constrained.toml").replace(
        "direction = [1.0, 0.0, 0.0]",
        &format!(
            "direction = [{}, {}, {}]",
            direction.x, direction.y, direction.z
        ),
    );
    let tilted = parse(&text);
    assert_eq!(tilted.system().len(), scene.system().len());
    let mut sim = tilted.build_with(Some(method), Some(H));
    sim.set_params(&[(
        "pull.force".into(),
        Value::Vec3([force.x, force.y, force.z]),
    )])
    .unwrap();
    let mut worst = 0.0f64;
    let n = (seconds / H).round() as usize;
    steps(&mut sim, n, |sim| {
        let x = sim.x()[0];
        worst = worst.max((x - direction * direction.dot(&x)).norm());
    });
    (sim, worst)
}

#[test]
fn a_100_newton_pull_leaves_the_constrained_particle_within_1e_6_of_its_line() {
    let axis = Vec3::x();
    let tilted = Vec3::new(1.0, 2.0, -0.5).normalize();
    let pulls = [
        (axis, Vec3::new(0.0, 100.0, 0.0)),
        (axis, Vec3::new(60.0, 80.0, 0.0)),
        (axis, Vec3::new(0.0, 60.0, -80.0)),
        (tilted, Vec3::new(0.0, 100.0, 0.0)),
        (tilted, Vec3::new(-48.0, 36.0, 80.0)),
    ];
    for method in [Method::Rk4, Method::SymplecticEuler] {
        for (direction, force) in pulls {
            let (sim, worst) = line_drift(method, force, direction, 10.0);
            println!(
                "{method}, line {direction:?}, pull {force:?}: largest distance from it {worst:.2e} m"
            );
            assert!(
                worst < 1e-6,
                "{method}, pull {force:?}: {worst:e} m off the line"
            );
            // Along the line the pull meets the air drag alone: s'' = (f.d - kd s') / m with
            // m = 1 and kd = 1 from rest, s = f.d (t - 1 + e^-t).
            let t = sim.time();
            let along = force.dot(&direction);
            let exact = along * (t - 1.0 + (-t).exp());
            let s = sim.x()[0].dot(&direction);
            // rk4's error at h = 1/60 is far below this; symplectic Euler's is first order,
            // measured 1.0 m (0.2 %) for the 60 N component at t = 10 s.
            let tol = if method == Method::Rk4 {
                1e-6
            } else {
                2e-3 * along.abs() * t
            };
            assert!(
                (s - exact).abs() <= tol.max(1e-9),
                "{method}, pull {force:?}: s = {s}, expected {exact}"
            );
        }
    }
}

/// The bead scene released `theta0` from the bottom of its wire.
fn bead(theta0: f64, method: Method) -> Simulation {
    let scene = shipped("bead_on_wire");
    let text = format!(
        "name = \"bead\"\n[run]\nintegrator = \"{method}\"\ndt = {H}\n\
         [[particles]]\nx = [{}, {}, 0.0]\nmass = 0.1\n\
         [constraints.wire]\ntype = \"on_circle\"\nparticle = 0\ncenter = [0.0, 0.0, 0.0]\n\
         normal = [0.0, 0.0, 1.0]\nradius = 1.0\n\
         [forces.gravity]\ntype = \"gravity\"\ng = [0.0, -9.81, 0.0]\n",
        theta0.sin(),
        -theta0.cos()
    );
    // The same wire and gravity as the shipped scene.
    let shipped = scene.system().constraints().list()[0].clone();
    let sim = parse(&text).build();
    assert_eq!(sim.system.constraints().list()[0], shipped);
    sim
}

/// Times at which x crosses zero going up, by linear interpolation between steps.
fn upward_crossings(sim: &mut Simulation, seconds: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut last = (sim.time(), sim.x()[0].x);
    let n = (seconds / sim.dt()).round() as usize;
    steps(sim, n, |sim| {
        let now = (sim.time(), sim.x()[0].x);
        if last.1 < 0.0 && now.1 >= 0.0 {
            out.push(last.0 + (now.0 - last.0) * (-last.1) / (now.1 - last.1));
        }
        last = now;
    });
    out
}

#[test]
fn the_beads_small_swing_period_is_the_pendulums_within_half_a_percent() {
    // 2 pi sqrt(r / g), r = 1 m; at 0.05 rad the finite amplitude adds theta0^2 / 16 =
    // 1.6e-4 of it.
    let exact = 2.0 * std::f64::consts::PI * (1.0f64 / 9.81).sqrt();
    for method in [Method::Rk4, Method::SymplecticEuler] {
        // Start at the left extreme, so the upward crossings of x are a period apart.
        let mut sim = bead(-0.05, method);
        let crossings = upward_crossings(&mut sim, 30.0);
        assert!(crossings.len() >= 10, "{method}: {crossings:?}");
        let periods = crossings.len() - 1;
        let period = (crossings[periods] - crossings[0]) / periods as f64;
        let error = (period - exact) / exact;
        println!(
            "{method}: period {period:.6} s over {periods} swings, analytic {exact:.6} s, error {:.3} %",
            100.0 * error
        );
        assert!(
            error.abs() < 0.005,
            "{method}: period {period} s against {exact} s"
        );
    }
}

/// Energy of the bead over 60 s at 60 Hz, released 0.5 rad from the bottom: the largest
/// |E - E0| / E_swing, with E_swing = m g r (1 - cos 0.5) the swing's energy.
fn bead_energy_drift(method: Method, project: bool) -> f64 {
    let mut sim = shipped("bead_on_wire").build_with(Some(method), Some(H));
    sim.set_params(&[("constraints.project".into(), Value::Bool(project))])
        .unwrap();
    let e0 = sim.energy().total;
    let swing = 0.1 * 9.81 * (1.0 - 0.5f64.cos());
    let mut worst = 0.0f64;
    steps(&mut sim, 3600, |sim| {
        worst = worst.max((sim.energy().total - e0).abs() / swing);
    });
    worst
}

#[test]
fn the_beads_energy_stays_bounded_over_60_seconds() {
    // Witkin's feedback alone (no projection), measured with the default feedback
    // (ks = 400, kd = 40): rk4 7.2e-5 of the swing's energy, growing slowly (the feedback
    // does a little work every step); symplectic Euler 0.27, growing about 0.45 % of the
    // swing's energy per second: with a constraint force that depends on the velocity (the
    // centripetal J_dot q_dot, the kd feedback) the scheme is no longer symplectic, and the
    // chord it steps along leaves the wire by O(h^2 v^2 / r) every step for the feedback to
    // undo. With the projection after the step (the default) symplectic Euler is RATTLE:
    // 0.027 of the swing's energy, an oscillation that does not grow. The bounds leave a
    // factor of about two; a doubling of any (a feedback, solve or projection that did work)
    // fails them.
    for (method, project, bound) in [
        (Method::Rk4, false, 1.5e-4),
        (Method::SymplecticEuler, false, 0.5),
        (Method::Rk4, true, 1.5e-4),
        (Method::SymplecticEuler, true, 0.05),
    ] {
        let worst = bead_energy_drift(method, project);
        println!(
            "{method}, projection {project}: largest |E - E0| over 60 s = {worst:.3e} of the \
             swing's energy"
        );
        assert!(worst < bound, "{method}: energy drift {worst:e}");
    }
}

#[test]
fn the_rod_chain_keeps_its_links_and_its_pin() {
    let scene = shipped("rod_chain");
    // Its own dopri5 at 60 Hz, and rk4 at the 1 ms its whip needs (at 1/240 s rk4's links
    // drift by 5e-3 m as the free end whips round near t = 1.5 s).
    for (method, dt, bound) in [
        (Method::Dopri5, 1.0 / 60.0, 1e-5),
        (Method::Rk4, 1e-3, 1e-4),
    ] {
        let mut sim = scene.build_with(Some(method), Some(dt));
        let rest = 0.05;
        let mut worst = 0.0f64;
        let mut lowest = 0.0f64;
        let n = (3.0 / sim.dt()).round() as usize;
        steps(&mut sim, n, |sim| {
            let x = sim.x();
            for pair in x.windows(2) {
                worst = worst.max(((pair[0] - pair[1]).norm() - rest).abs());
            }
            lowest = lowest.min(x.iter().map(|p| p.y).fold(0.0, f64::min));
        });
        println!("{method} at h = {dt:.4}: largest link length error over 3 s {worst:.2e} m; lowest y {lowest:.3}");
        assert_eq!(
            sim.x()[0],
            scene.system().particles.x[0],
            "{method}: the pin moved"
        );
        // It fell and swung, and no link changed its length by more than the bound.
        assert!(lowest < -0.9, "{method}: lowest {lowest}");
        assert!(worst < bound, "{method}: a link is off by {worst:e} m");
    }
}

/// A hard drag: a particle under gravity held to a target that starts moving at
/// u = 0.5 m/s lags it, without the projection after the step, as the feedback's
/// critically damped response to a velocity step, C(t) = -u t e^(-w t) with
/// w = sqrt(ks) = 20 rad/s, at most u / (w e) = 9.197e-3 m at t = 1/w; with the projection
/// (the default) it follows to 1e-9 m from the first step. Started at the target's velocity
/// it follows exactly. The constraint force carries the weight; a target moved at run time
/// through its parameters is reached.
#[test]
fn a_particle_held_to_a_moving_point_follows_it() {
    let projected = |v: f64, project: bool| {
        format!(
            "name = \"drag\"\n[run]\nintegrator = \"rk4\"\ndt = 0.016666666666666666\n\
             constraints = {{ project = {project} }}\n\
             [[particles]]\nx = [0.0, 0.0, 0.0]\nv = [{v}, 0.0, 0.0]\nmass = 2.0\n\
             [constraints.hand]\ntype = \"to_point\"\nparticle = 0\nvelocity = [0.5, 0.0, 0.0]\n\
             [forces.gravity]\ntype = \"gravity\"\ng = [0.0, -9.81, 0.0]\n"
        )
    };
    let text = |v: f64| projected(v, false);
    let mut sim = parse(&projected(0.0, true)).build();
    let mut worst = 0.0f64;
    steps(&mut sim, 120, |sim| {
        let target = Vec3::new(0.5 * sim.time(), 0.0, 0.0);
        worst = worst.max((sim.x()[0] - target).norm());
    });
    println!("largest lag from rest with the projection {worst:.2e} m");
    assert!(worst < 1e-9, "{worst:e}");
    let lag = |v: f64| {
        let mut sim = parse(&text(v)).build();
        let mut worst = 0.0f64;
        steps(&mut sim, 120, |sim| {
            let target = Vec3::new(0.5 * sim.time(), 0.0, 0.0);
            worst = worst.max((sim.x()[0] - target).norm());
        });
        (sim, worst)
    };
    let (_, from_rest) = lag(0.0);
    let expected = 0.5 / (20.0 * std::f64::consts::E);
    println!("largest lag from rest {from_rest:.4e} m, analytic {expected:.4e} m");
    // Sampled at the steps, the peak at t = 0.05 s falls between steps 3 and 4.
    assert!(
        from_rest <= expected * 1.001 && from_rest > 0.97 * expected,
        "{from_rest:e}"
    );
    let (mut sim, moving) = lag(0.5);
    println!("largest distance when started at the target's velocity: {moving:.2e} m");
    assert!(moving < 1e-9, "{moving:e}");
    // The multipliers hold the weight: lambda = (0, m g, 0).
    sim.system.refresh_constraints();
    let lambda = sim.system.constraints().lambda("hand").unwrap().to_vec();
    assert!((lambda[1] - 2.0 * 9.81).abs() < 1e-6, "{lambda:?}");
    assert!(
        lambda[0].abs() < 1e-6 && lambda[2].abs() < 1e-6,
        "{lambda:?}"
    );
    assert!((sim.system.constraints().force_norm() - 2.0 * 9.81).abs() < 1e-6);
    // Moved to (0, 1, 0) at t = 2 and stopped: it goes there (within 1e-6 m after a
    // second of the critically damped approach) and stays.
    sim.set_params(&[
        ("hand.velocity".into(), Value::Vec3([0.0, 0.0, 0.0])),
        ("hand.point".into(), Value::Vec3([0.0, 1.0, 0.0])),
    ])
    .unwrap();
    steps(&mut sim, 60, |_| {});
    let off = (sim.x()[0] - Vec3::new(0.0, 1.0, 0.0)).norm();
    assert!(off < 1e-6, "{off:e}");
    assert!(sim.v()[0].norm() < 1e-5, "{:?}", sim.v()[0]);
    // A reset puts the particle back but leaves the target, a parameter, where it is (a
    // moving one moves on from there): here the scene's own target, moving at 0.5 m/s, is
    // at x = 1 after 2 s, and after the reset it is there at t = 0.
    let (mut sim, _) = lag(0.5);
    sim.reset();
    assert_eq!(sim.time(), 0.0);
    let Value::Vec3(point) = sim.get_param("hand.point").unwrap() else {
        panic!("hand.point is a vector");
    };
    assert!(
        (point[0] - 1.0).abs() < 1e-12 && point[1] == 0.0,
        "{point:?}"
    );
}

/// The implicit integrators take the constraint force as an ordinary force (evaluated at
/// every Newton iterate, its feedback's derivatives in the matrix): on the bead at 60 Hz
/// Newton converges in every step, the bead stays on its wire, and backward Euler damps
/// the swing as it damps any oscillator, by 1 / (1 + h^2 w^2) in energy per step with
/// w = sqrt(g / r).
#[test]
fn implicit_integrators_hold_the_bead_and_converge() {
    for (method, bound) in [(Method::ImplicitEuler, 3e-3), (Method::Bdf2, 3e-4)] {
        let mut sim = shipped("bead_on_wire").build_with(Some(method), Some(H));
        let bottom = sim.energy().total - 0.1 * 9.81 * (1.0 - 0.5f64.cos());
        let swing = |sim: &Simulation| sim.energy().total - bottom;
        let start = swing(&sim);
        let (mut off, mut newton) = (0.0f64, 0);
        for i in 0..3600 {
            let report = sim.step().unwrap();
            assert!(
                report.converged,
                "{method}: step {i} unconverged: {report:?}"
            );
            newton += report.newton_iters;
            let x = sim.x()[0];
            off = off.max(((x.x * x.x + x.y * x.y).sqrt() - 1.0).abs().max(x.z.abs()));
        }
        let left = swing(&sim) / start;
        println!(
            "{method}: |C| below {off:.2e} m, {:.2} Newton iterates a step, {left:.3e} of the swing's energy left after 60 s",
            newton as f64 / 3600.0
        );
        assert!(off < bound, "{method}: {off:e} m off the wire");
        if method == Method::ImplicitEuler {
            let hw2 = H * H * 9.81;
            let linear = (1.0 + hw2).powi(-3600);
            println!("  the linear oscillator's factor: {linear:.3e}");
            assert!(
                left > 0.5 * linear && left < 2.0 * linear,
                "{left:e} against {linear:e}"
            );
        }
    }
}

/// The blow-up guard counts a moving target's work, lambda . velocity h, and no other
/// work of the constraint forces: a particle lifted 5 m by a target rising at 0.5 m/s gains
/// 98 J of potential energy, five times the scene's energy scale, and the guard at a factor
/// of 2 lets it (the work came from the constraint); the constrained scenes' stable runs
/// never trip it.
#[test]
fn the_guard_counts_a_moving_targets_work() {
    use particled::sim::guard::Guard;
    let text = "name = \"lift\"\n[run]\nintegrator = \"rk4\"\ndt = 0.016666666666666666\n\
        [[particles]]\nx = [0.0, 0.0, 0.0]\nv = [0.0, 0.5, 0.0]\nmass = 2.0\n\
        [constraints.hand]\ntype = \"to_point\"\nparticle = 0\nvelocity = [0.0, 0.5, 0.0]\n\
        [forces.gravity]\ntype = \"gravity\"\ng = [0.0, -9.81, 0.0]\n";
    let mut sim = parse(text).build();
    let mut guard = Guard::new(&sim, 2.0);
    let e0 = sim.energy().total;
    for i in 0..600 {
        sim.step().unwrap();
        guard
            .check(&sim, sim.dt())
            .unwrap_or_else(|b| panic!("step {i}: {b}"));
    }
    let gained = sim.energy().total - e0;
    assert!((gained - 2.0 * 9.81 * 5.0).abs() < 1e-6, "{gained}");
    assert!(
        gained > 4.0 * guard.scale(),
        "{gained} against {}",
        guard.scale()
    );
    assert!((guard.external_work() - gained).abs() < 1e-3 * gained);
    for (name, methods) in [
        ("particle_on_line_constrained", &Method::EVERY[..]),
        ("bead_on_wire", &Method::EVERY[1..]),
        ("rod_chain", &[Method::Dopri5, Method::Xpbd][..]),
    ] {
        let scene = shipped(name);
        for &method in methods {
            let mut sim = scene.build_with(Some(method), None);
            if name == "particle_on_line_constrained" {
                sim.set_params(&[("pull.force".into(), Value::Vec3([60.0, 80.0, 0.0]))])
                    .unwrap();
            }
            let mut guard = Guard::new(&sim, 2.0);
            for i in 0..600 {
                sim.step().unwrap();
                guard
                    .check(&sim, sim.dt())
                    .unwrap_or_else(|b| panic!("{name} {method} step {i}: {b}"));
            }
        }
    }
}

/// A rope of 300 rods (a pin and 300 free particles) under rk4 at 1 ms: every constraint
/// solve converges within the default cap (CG takes about one iteration per rod), and the
/// links hold.
#[test]
fn a_rope_of_300_rods_converges_at_the_default_cap() {
    let text = "name = \"rope\"\n[run]\nintegrator = \"rk4\"\ndt = 0.001\n\
        [[chains]]\nid = \"rope\"\ncount = 301\nstart = [0.0, 0.0, 0.0]\nend = [3.0, 0.0, 0.0]\n\
        mass = 0.01\npinned = [0]\nlinks = \"rods\"\n\
        [forces.gravity]\ntype = \"gravity\"\ng = [0.0, -9.81, 0.0]\n";
    let mut sim = parse(text).build();
    let mut iters = 0;
    let mut worst = 0.0f64;
    steps(&mut sim, 200, |sim| {
        iters += sim.last_report().constraint_iters;
        for pair in sim.x().windows(2) {
            worst = worst.max(((pair[0] - pair[1]).norm() - 0.01).abs());
        }
    });
    let per_solve = iters as f64 / 800.0;
    println!("300 rods: {per_solve:.1} CG iterations a solve, links within {worst:.2e} m");
    assert!(per_solve < 1000.0 && per_solve > 100.0, "{per_solve}");
    assert!(worst < 1e-6, "{worst:e}");
}
