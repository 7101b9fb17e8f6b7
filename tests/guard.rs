//! The blow-up guard: stable runs of the shipped scenes (with external work from pulls and
//! wind) never trip it, and explicit Euler's growth on an undamped spring is caught at the
//! step its energy passes the allowance; at a factor of 2, a chain driven by a dragging
//! force, a moving mouse spring and impulses never trips it with any integrator, and the
//! work of radial fields and impulses is counted as it should be; the constraint forces do
//! no external work, and constrained blow-ups (drift or energy) are caught while young.
//! (Explosions past the step limits, caught before any NaN, are in tests/hard_cases/.)

use particled::headless::load_scene;
use particled::sim::guard::{Blowup, Guard};
use particled::sim::params::Value;
use particled::sim::{Method, ParticleSystem, Particles, Scene, Settings, Simulation, Vec3};
use std::path::Path;

fn scene(name: &str) -> Scene {
    load_scene(&Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenes/{name}.toml")))
        .unwrap()
}

const FACTOR: f64 = 100.0;

#[test]
fn stable_runs_of_the_shipped_scenes_never_trip_the_guard() {
    use Method::*;
    let cases: [(&str, &[Method], Option<f64>); 7] = [
        (
            "particle_on_line",
            &[
                Euler,
                SymplecticEuler,
                Midpoint,
                Rk4,
                Dopri5,
                Dop853,
                ImplicitEuler,
                Bdf2,
            ],
            None,
        ),
        (
            "bouncing",
            &[
                SymplecticEuler,
                Midpoint,
                Rk4,
                Dopri5,
                Dop853,
                ImplicitEuler,
                Bdf2,
            ],
            None,
        ),
        ("chain", &[Dopri5, Dop853, ImplicitEuler, Bdf2], None),
        ("chain", &[Rk4, Midpoint], Some(5e-4)),
        ("cloth", &[ImplicitEuler, Bdf2, Dopri5, Dop853], None),
        (
            "oscillator",
            &[
                SymplecticEuler,
                Midpoint,
                Rk4,
                Dopri5,
                Dop853,
                ImplicitEuler,
                Bdf2,
            ],
            None,
        ),
        (
            "rotation",
            &[
                SymplecticEuler,
                Midpoint,
                Rk4,
                Dopri5,
                Dop853,
                ImplicitEuler,
                Bdf2,
            ],
            None,
        ),
    ];
    for (name, methods, dt) in cases {
        for &method in methods {
            let mut sim = scene(name).build_with(Some(method), dt);
            if name == "particle_on_line" {
                // External work: a pull that the guard must account for.
                sim.set_params(&[("pull.force".into(), Value::Vec3([3.0, 10.0, 0.0]))])
                    .unwrap();
            }
            let mut guard = Guard::new(&sim, FACTOR);
            let steps = (3.0 / sim.dt()).round() as usize;
            for _ in 0..steps {
                sim.step().unwrap();
                if let Err(b) = guard.check(&sim, sim.dt()) {
                    panic!("{name} with {method}: false alarm: {b}");
                }
            }
        }
    }
}

#[test]
fn explicit_euler_on_an_undamped_spring_grows_and_is_caught() {
    // Euler multiplies the oscillator's energy by (1 + h^2 w^2) a step at any h: at
    // h w = 0.1 that is 1% a step, past a factor of 100 within a few hundred steps. The
    // rotation scene is exactly linear (a unit penalty, w = 1).
    let mut sim = scene("rotation").build_with(Some(Method::Euler), Some(0.1));
    let mut guard = Guard::new(&sim, FACTOR);
    let mut tick = None;
    for _ in 0..5000 {
        sim.step().unwrap();
        if guard.check(&sim, sim.dt()).is_err() {
            tick = Some(sim.tick());
            break;
        }
    }
    // The excess passes 100 times the starting energy when E_n / E_0 = 1.01^n > 101,
    // first at n = 464.
    assert_eq!(tick, Some(464));
}

/// Regression: the guard's external work counted a radial field's attraction (conservative,
/// already in the potential energy) as well as its swirl whenever swirl != 0.
///
/// One unit-mass particle in a field with attract = 1 N and swirl = 0.3 N about z
/// (softening 0.1 m), starting at (1, 0, 0) m with 0.8 m/s along y. The swirl pushes it
/// along its orbit, so it spirals out: the swirl does positive work and the attraction's
/// potential rises. Measured over 5 s of RK4 at h = 1e-3 s:
/// - W_swirl: the swirl's power f_swirl . v, integrated by the trapezoid rule over the
///   ticks (computed here, not by the guard);
/// - the guard's external work must match W_swirl within 1e-3 of |W_swirl| (its estimate
///   f(t1) . (x1 - x0) per step is first order in h; measured: 7e-5 relative);
/// - the energy balance E(T) - E(0) = W_swirl holds to 1e-5 relative (the swirl is the
///   only non-conservative force; measured: 1e-7);
/// - the old count, W_swirl - (U(T) - U(0)), is off by the potential's rise (0.97 J of
///   W_swirl = 1.75 J), which must be more than 100 times the guard's tolerance.
#[test]
fn external_work_of_a_swirling_attractor_is_the_swirls_work_alone() {
    use particled::sim::force::{Force, Radial, Targets};
    use particled::sim::system::NamedForce;

    let field = Radial {
        center: Vec3::zeros(),
        axis: Vec3::z(),
        attract: 1.0,
        swirl: 0.3,
        softening: 0.1,
        targets: Targets::All,
    };
    let mut p = Particles::default();
    p.push(
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(0.0, 0.8, 0.0),
        1.0,
        false,
    );
    let sys = ParticleSystem::new(
        p,
        vec![NamedForce {
            name: "vortex".into(),
            force: Force::Radial(field.clone()),
        }],
        vec![],
    );
    let h = 1e-3;
    let mut sim = Simulation::new(sys, Method::Rk4, h, Settings::default());
    let mut guard = Guard::new(&sim, FACTOR);
    let swirl_power = |x: Vec3, v: Vec3| {
        let r = x - field.center;
        let s = (r.norm_squared() + field.softening.powi(2)).sqrt();
        (field.swirl / s) * field.axis.cross(&r).dot(&v)
    };
    let potential = |x: Vec3| field.attract * (x.norm_squared() + field.softening.powi(2)).sqrt();
    let (e0, u0) = (sim.energy().total, potential(sim.x()[0]));
    let mut w_swirl = 0.0;
    let mut power = swirl_power(sim.x()[0], sim.v()[0]);
    for _ in 0..5000 {
        sim.step().unwrap();
        guard.check(&sim, h).unwrap();
        let next = swirl_power(sim.x()[0], sim.v()[0]);
        w_swirl += 0.5 * h * (power + next);
        power = next;
    }
    let counted = guard.external_work();
    let de = sim.energy().total - e0;
    let du = potential(sim.x()[0]) - u0;
    let old = w_swirl - du;
    let tol = 1e-3 * w_swirl.abs();
    println!(
        "W_swirl {w_swirl:.6} J, guard's external work {counted:.6} J, E(T) - E(0) {de:.6} J, \
         U(T) - U(0) {du:.6} J, the old count {old:.6} J, tolerance {tol:.2e} J"
    );
    assert!(w_swirl > 0.1, "the swirl did little work: {w_swirl}");
    assert!(
        (counted - w_swirl).abs() <= tol,
        "guard's external work {counted} vs the swirl's {w_swirl}"
    );
    assert!(
        (de - w_swirl).abs() <= 1e-5 * w_swirl.abs(),
        "energy balance: {de} vs {w_swirl}"
    );
    assert!(
        (old - w_swirl).abs() > 100.0 * tol,
        "the double count would not show: {old} vs {w_swirl}"
    );
}

// ---------------------------------------------------------------------------------------
// External work at a tight factor: dragging forces, a moving mouse spring, impulses.

/// The guard factor of the no-false-alarm tests: 2, fifty times tighter than the daemon's.
const TIGHT: f64 = 2.0;

/// Impulse work is counted: one free unit-mass particle (no other force) moving at 1 m/s
/// along x gets an impulse of 0.5 N s along its velocity every 10 steps of RK4 at
/// h = 0.01 s, 20 in all. Under a constant force RK4 is exact, so the kinetic energy gained
/// is the impulses' work F . dx exactly: the guard's external work must match E(T) - E(0)
/// to 1e-12 relative. The energy rises from 0.5 J to 60.5 J, 60 times the allowance at
/// factor 2 (twice the starting 0.5 J): without `before_step` the same run is flagged, at
/// the first impulse (tick 11).
#[test]
fn impulse_work_is_counted_exactly_for_a_free_particle() {
    let build = || {
        let mut p = Particles::default();
        p.push(Vec3::zeros(), Vec3::new(1.0, 0.0, 0.0), 1.0, false);
        let sys = ParticleSystem::new(p, vec![], vec![]);
        Simulation::new(sys, Method::Rk4, 0.01, Settings::default())
    };
    for noted in [true, false] {
        let mut sim = build();
        let mut guard = Guard::new(&sim, TIGHT);
        let e0 = sim.energy().total;
        let mut flagged = None;
        for n in 0..200 {
            if n % 10 == 0 {
                let v = sim.v()[0];
                let f = v.normalize() * (0.5 / sim.dt());
                sim.add_impulse(&[0], [f.x, f.y, f.z]).unwrap();
            }
            if noted {
                guard.before_step(&sim);
            }
            sim.step().unwrap();
            if let Err(b) = guard.check(&sim, sim.dt()) {
                flagged = Some(b);
                break;
            }
        }
        let gained = sim.energy().total - e0;
        println!(
            "before_step {noted}: energy gained {gained:.12} J, guard's external work {:.12} J, \
             flagged: {flagged:?}",
            guard.external_work()
        );
        if noted {
            assert!(flagged.is_none(), "false alarm: {flagged:?}");
            assert!((gained - 60.0).abs() < 1e-9, "gained {gained}");
            assert!(
                (guard.external_work() - gained).abs() <= 1e-12 * gained,
                "counted {} of {gained}",
                guard.external_work()
            );
        } else {
            assert!(
                matches!(flagged, Some(Blowup::EnergyGrowth { .. })),
                "uncounted impulses were not flagged: {flagged:?}"
            );
        }
    }
}

/// The chain scene softened to ks = 1e3 (fastest mode 2 sqrt(ks/m) = 283 rad/s; kd = 0.1),
/// with everything a client can do to it at once: a constant dragging force of
/// (0.3, 0.2, 0) N on the free end, a mouse spring (k = 400 / s^2, zeta = 1) on particle
/// 10 whose target circles (radius 0.3 m, 0.5 Hz) and is moved every step, and every 0.1 s
/// an impulse of 0.1 N s on the free end along its velocity.
struct Driven {
    sim: Simulation,
    guard: Guard,
}

impl Driven {
    fn new(method: Method, dt: f64) -> Driven {
        let mut sim = scene("chain").build_with(Some(method), Some(dt));
        sim.set_params(&[("chain.ks".into(), Value::Float(1e3))])
            .unwrap();
        sim.settings.newton_tol = 1e-10;
        sim.settings.cg_tol = 1e-12;
        sim.settings.newton_max_iter = 50;
        sim.set_constant_force("pull", &[19], [0.3, 0.2, 0.0], None)
            .unwrap();
        let guard = Guard::new(&sim, TIGHT);
        Driven { sim, guard }
    }

    /// One step with its commands; the guard's verdict.
    fn step(&mut self) -> Result<(), Blowup> {
        let sim = &mut self.sim;
        let (n, dt) = (sim.tick(), sim.dt());
        let t = sim.time();
        let phase = std::f64::consts::TAU * 0.5 * t;
        let target = [0.5 + 0.3 * phase.cos(), -0.5 + 0.3 * phase.sin(), 0.0];
        sim.set_drag("mouse", 10, target, 400.0, 1.0, None).unwrap();
        let every = (0.1 / dt).round() as u64;
        if n % every == every - 1 {
            let v = sim.v()[19];
            let dir = if v.norm() > 1e-9 {
                v.normalize()
            } else {
                Vec3::x()
            };
            let f = dir * (0.1 / dt);
            sim.add_impulse(&[19], [f.x, f.y, f.z]).unwrap();
        }
        self.guard.before_step(sim);
        sim.step()
            .unwrap_or_else(|e| panic!("{}: step {n} failed: {e}", sim.method()));
        self.guard.check(sim, dt)
    }
}

/// Every integrator at a step where it is stable on the driven chain, 4 s: the guard at
/// factor 2 never flags. Printed per method: the energy at the end, the external work the
/// guard counted, and the largest excess E - E0 - W over the run as a fraction of the
/// scale-based allowance (2 x 9.81 J), which must stay below 0.25 (measured: 0.07 for
/// explicit Euler, within 0.003 of zero for the others; with the impulses' work left out,
/// as before `Guard::before_step`, Euler's reached 0.55).
#[test]
fn driven_chain_never_trips_a_factor_2_guard_with_any_integrator() {
    use Method::*;
    // Euler: stable for h below kd/ks = 1e-4 on the fastest (longitudinal) mode.
    // Midpoint: needs (h w)^3 < 8 zeta there, h < 1.7e-3. Symplectic Euler: h w < 2,
    // h < 7e-3. RK4: h w < 2.8, h < 0.01.
    let cases = [
        (Euler, 2.5e-5),
        (SymplecticEuler, 1e-3),
        (Midpoint, 5e-4),
        (Rk4, 2e-3),
        (Dopri5, 1e-2),
        (Dop853, 1e-2),
        (ImplicitEuler, 1e-2),
        (Bdf2, 1e-2),
    ];
    for (method, dt) in cases {
        let mut run = Driven::new(method, dt);
        let e0 = run.sim.energy().total;
        let steps = (4.0 / dt).round() as usize;
        let mut worst: f64 = f64::NEG_INFINITY;
        for _ in 0..steps {
            if let Err(b) = run.step() {
                panic!(
                    "{method} at dt = {dt}: false alarm at t = {}: {b}",
                    run.sim.time()
                );
            }
            let excess = run.sim.energy().total - e0 - run.guard.external_work();
            worst = worst.max(excess / (TIGHT * run.guard.scale()));
        }
        println!(
            "{method} dt {dt:e}: E(4 s) {:.4} J, external work {:.4} J, largest excess {:.3} \
             of the scale-based allowance",
            run.sim.energy().total,
            run.guard.external_work(),
            worst
        );
        assert!(
            worst < 0.25,
            "{method}: excess reached {worst:.3} of the allowance"
        );
    }
}

/// The converse: explicit Euler at 2e-3 s, 20 times past its limit on the driven chain, is
/// flagged by its energy growth, with a finite state, within the first second.
#[test]
fn driven_chain_with_explicit_euler_past_its_limit_is_flagged() {
    let mut run = Driven::new(Method::Euler, 2e-3);
    let mut caught = None;
    for _ in 0..500 {
        if let Err(b) = run.step() {
            caught = Some(b);
            break;
        }
    }
    println!("euler dt 2e-3: {caught:?} at t = {}", run.sim.time());
    assert!(
        matches!(caught, Some(Blowup::EnergyGrowth { energy, .. }) if energy.is_finite()),
        "{caught:?}"
    );
    assert!(run.sim.x().iter().all(|x| x.iter().all(|c| c.is_finite())));
}

/// A scene read from config/scenes with its text edited by `edit`.
fn scene_edited(name: &str, edit: impl Fn(String) -> String) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/scenes/{name}.toml"));
    let text = edit(std::fs::read_to_string(&path).unwrap());
    Scene::parse(&text, &path.display().to_string()).unwrap_or_else(|e| panic!("{e}"))
}

/// The rod chain without the projection after the step: Witkin's force and its drift
/// feedback alone.
fn unprojected_rod_chain() -> Scene {
    scene_edited("rod_chain", |t| {
        t.replace(
            "rtf = 1.0\n",
            "rtf = 1.0\nconstraints = { project = false }\n",
        )
    })
}

/// The constraint forces do no work from outside: with C = 0 they do none
/// (Q_hat . q_dot = 0), and what they do off the constraints, the drift feedback's, is drift.
/// On the rod chain and the bead, with gravity their only force, the guard's external work
/// stays exactly zero through the chain's whip, under every integrator that holds them, with
/// the projection and without. (It used to count the constraint force's work there: the
/// energy a blow-up made out of drift went into the guard's allowance with it.)
#[test]
fn the_constraint_forces_do_no_external_work() {
    for scene in [
        scene("rod_chain"),
        unprojected_rod_chain(),
        scene("bead_on_wire"),
    ] {
        for method in [
            Method::SymplecticEuler,
            Method::Dopri5,
            Method::ImplicitEuler,
        ] {
            let mut sim = scene.build_with(Some(method), None);
            let mut guard = Guard::new(&sim, FACTOR);
            for _ in 0..150 {
                sim.step().unwrap();
                if guard.check(&sim, sim.dt()).is_err() {
                    break;
                }
                assert_eq!(guard.external_work(), 0.0, "{} {method}", scene.name);
            }
            assert!(sim.system.constraints().force_norm() > 0.0);
        }
    }
}

/// Blow-ups of constrained scenes are caught while they are young, at the default factor:
/// - the rod chain without the projection, under symplectic Euler and rk4 at its 1/60 s: a
///   link more than its own length off (the drift check) within 1.5 s, its energy still
///   below 100 J. It used to run on to 2e6 J (symplectic Euler, never flagged) and 1e307 J
///   (rk4, flagged only at the overflow, its allowance grown with it to 2.4e307 J);
/// - the cloth of compliant rods (springs of 500 N/m on 10 g particles) under rk4 and
///   symplectic Euler at 60 Hz: its energy within 0.1 s, below 1e6 J;
/// - XPBD on a cloth of stiffer rods (alpha = 2e-4 m/N) with one substep, which gains
///   energy: at 100 times the scene's energy scale, with the external work the wind's alone.
#[test]
fn blow_ups_of_constrained_scenes_are_caught_while_young() {
    let cases: [(Scene, Method, u64); 4] = [
        (unprojected_rod_chain(), Method::SymplecticEuler, 90),
        (unprojected_rod_chain(), Method::Rk4, 90),
        (scene("cloth_xpbd"), Method::Rk4, 6),
        (scene("cloth_xpbd"), Method::SymplecticEuler, 6),
    ];
    for (scene, method, within) in cases {
        let mut sim = scene.build_with(Some(method), None);
        let mut guard = Guard::new(&sim, FACTOR);
        let caught = (0..within).find_map(|_| {
            sim.step().unwrap();
            guard.check(&sim, sim.dt()).err()
        });
        let blowup = caught.unwrap_or_else(|| panic!("{} {method}: not caught", scene.name));
        let energy = sim.energy().total;
        println!(
            "{} {method}: tick {}: {blowup} ({energy:.3e} J)",
            scene.name,
            sim.tick()
        );
        match scene.name.as_str() {
            "rod_chain" => {
                assert!(
                    matches!(blowup, Blowup::Drift { relative, .. } if relative > 1.0),
                    "{blowup:?}"
                );
                assert!(energy < 100.0, "{energy}");
            }
            _ => {
                assert!(matches!(blowup, Blowup::EnergyGrowth { .. }), "{blowup:?}");
                assert!(energy < 1e6, "{energy}");
            }
        }
    }
    let stiff = scene_edited("cloth_xpbd", |t| {
        t.replace("substeps = 10", "substeps = 1")
            .replace("alpha = 0.002 ", "alpha = 0.0002 ")
    });
    let mut sim = stiff.build();
    let mut guard = Guard::new(&sim, FACTOR);
    let caught = (0..600).find_map(|_| {
        sim.step().unwrap();
        guard.check(&sim, sim.dt()).err()
    });
    println!("xpbd cloth, one substep: {caught:?} at tick {}", sim.tick());
    assert!(
        matches!(caught, Some(Blowup::EnergyGrowth { energy, external_work, .. })
            if energy > 100.0 * guard.scale() && external_work.abs() < 10.0),
        "{caught:?}"
    );
}
