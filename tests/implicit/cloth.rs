//! The implicit step on a folding cloth: its solves give the same bits on any number of
//! threads, and with the exact curvature Newton converges where the clamped one crawls.

use particled::bench::scale::cloth;
use particled::sim::integrate::Curvature;
use particled::sim::params::Value;
use particled::sim::{Method, Scene, Settings, Simulation, StepReport};

const CLOTH: &str = include_str!("../../config/scenes/cloth.toml");

fn run(
    scene: &Scene,
    method: Method,
    settings: Settings,
    steps: usize,
) -> (Simulation, Vec<StepReport>) {
    let mut sim = Simulation::new(scene.system().clone(), method, scene.dt, settings);
    let reports = (0..steps).map(|_| sim.step().expect("a step")).collect();
    (sim, reports)
}

fn bits(sim: &Simulation) -> Vec<u64> {
    sim.x()
        .iter()
        .chain(sim.v())
        .flat_map(|v| v.iter().map(|e| e.to_bits()).collect::<Vec<_>>())
        .collect()
}

#[test]
fn every_thread_count_steps_the_cloth_to_the_same_bits() {
    // 30 x 30 particles: 900 rows, several chunks of the parallel passes.
    let scene = cloth(30);
    for method in [Method::ImplicitEuler, Method::Bdf2] {
        for curvature in [Curvature::Clamped, Curvature::Exact] {
            let with = |threads| Settings {
                threads,
                curvature,
                ..Settings::default()
            };
            let (serial, serial_reports) = run(&scene, method, with(1), 40);
            for threads in [2, 3] {
                let (parallel, reports) = run(&scene, method, with(threads), 40);
                let what = format!("{method}, {curvature:?}, {threads} threads");
                assert_eq!(reports, serial_reports, "{what}");
                assert!(bits(&parallel) == bits(&serial), "{what}");
            }
        }
    }
}

#[test]
fn changing_the_thread_count_mid_run_changes_no_bit() {
    let scene = cloth(24);
    let (plain, _) = run(&scene, Method::ImplicitEuler, Settings::default(), 30);
    let mut sim = Simulation::new(
        scene.system().clone(),
        Method::ImplicitEuler,
        scene.dt,
        Settings::default(),
    );
    for k in 0..30 {
        if k % 10 == 5 {
            let threads = if k == 15 { 1 } else { 2 };
            sim.set_params(&[("integrator.threads".into(), Value::Int(threads))])
                .unwrap();
            assert_eq!(
                sim.get_param("integrator.threads").unwrap(),
                Value::Int(threads)
            );
        }
        sim.step().unwrap();
    }
    assert!(bits(&sim) == bits(&plain));
    // Out of range: refused, nothing changed.
    let before = sim.get_param("integrator.threads").unwrap();
    for bad in [0, 65] {
        assert!(sim
            .set_params(&[("integrator.threads".into(), Value::Int(bad))])
            .is_err());
    }
    assert_eq!(sim.get_param("integrator.threads").unwrap(), before);
}

#[test]
fn exact_curvature_converges_on_the_folding_cloth_where_clamped_crawls() {
    // A 32 x 32 cloth 0.01 apart falls from horizontal and folds: about a quarter of its
    // springs end up compressed. With their transverse stiffness clamped at zero in every
    // Newton direction, the residual falls slowly and steps are marked unconverged at
    // newton_max_iter = 20; with the exact curvature every step converges, in fewer
    // iterates.
    let scene = cloth(32);
    let steps = 150;
    let count = |curvature| {
        let settings = Settings {
            curvature,
            ..Settings::default()
        };
        let (sim, reports) = run(&scene, Method::ImplicitEuler, settings, steps);
        assert!(sim.x().iter().all(|x| x.iter().all(|e| e.is_finite())));
        let unconverged = reports.iter().filter(|r| !r.converged).count();
        let iterates: u32 = reports.iter().map(|r| r.newton_iters).sum();
        (unconverged, iterates as f64 / steps as f64, reports)
    };
    let (exact_marked, exact_iterates, reports) = count(Curvature::Exact);
    let (clamped_marked, clamped_iterates, _) = count(Curvature::Clamped);
    assert_eq!(
        exact_marked, 0,
        "{exact_marked} of {steps} steps unconverged"
    );
    assert!(reports
        .iter()
        .all(|r| r.newton_residual <= Settings::default().newton_tol * (1.0 + 1e-6)));
    assert!(
        clamped_marked > steps / 4 && clamped_iterates > 2.0 * exact_iterates,
        "clamped: {clamped_marked} marked, {clamped_iterates} iterates a step; \
         exact: {exact_iterates}"
    );
}

#[test]
fn the_curvature_is_a_parameter_and_a_scene_setting() {
    let scene = cloth(4);
    assert_eq!(scene.system().len(), 16);
    let mut sim = scene.build();
    assert_eq!(
        sim.get_param("integrator.newton_curvature").unwrap(),
        Value::Str("clamped".into())
    );
    sim.set_params(&[(
        "integrator.newton_curvature".into(),
        Value::Str("exact".into()),
    )])
    .unwrap();
    assert_eq!(sim.settings.curvature, Curvature::Exact);
    assert!(sim
        .set_params(&[(
            "integrator.newton_curvature".into(),
            Value::Str("bent".into())
        )])
        .is_err());
    assert_eq!(sim.settings.curvature, Curvature::Exact);
    let text = CLOTH.replace("[run]\n", "[run]\nnewton_curvature = \"exact\"\n");
    assert_eq!(
        Scene::parse(&text, "cloth.toml")
            .unwrap()
            .build()
            .settings
            .curvature,
        Curvature::Exact
    );
    let bad = CLOTH.replace("[run]\n", "[run]\nnewton_curvature = \"bent\"\n");
    let err = Scene::parse(&bad, "cloth.toml").unwrap_err().to_string();
    assert!(err.contains("run.newton_curvature"), "{err}");
}
