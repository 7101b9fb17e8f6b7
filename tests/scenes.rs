//! Shipped scenes load and run; invalid scenes fail with the file, the field and the reason.

use particled::headless::load_scene;
use particled::sim::{Method, Scene};
use std::path::Path;

fn shipped(name: &str) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/scenes")
        .join(format!("{name}.toml"));
    load_scene(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// Runs one simulated second and checks that the state stayed finite; returns the
/// simulation and the lowest height any particle reached.
fn run_one_second(scene: &Scene, method: Method) -> (particled::sim::Simulation, f64) {
    let mut sim = scene.build_with(Some(method), None);
    let steps = (1.0 / sim.dt()).round() as u64;
    let mut lowest = f64::INFINITY;
    for _ in 0..steps {
        sim.step()
            .unwrap_or_else(|e| panic!("{} with {method}: {e}", scene.name));
        lowest = sim.x().iter().map(|x| x.y).fold(lowest, f64::min);
    }
    assert_eq!(sim.tick(), steps);
    assert!(
        (sim.time() - 1.0).abs() < 1e-9,
        "{}: t = {}",
        scene.name,
        sim.time()
    );
    for (x, v) in sim.x().iter().zip(sim.v()) {
        assert!(
            x.iter().chain(v.iter()).all(|c| c.is_finite()),
            "{} with {method}: non-finite state",
            scene.name
        );
    }
    assert!(sim.energy().total.is_finite());
    (sim, lowest)
}

#[test]
fn every_shipped_scene_runs_one_second_with_each_integrator_that_suits_it() {
    use Method::*;
    let all = Method::ALL.to_vec();
    let stiff = vec![Dopri5, ImplicitEuler];
    // The constrained scenes also under XPBD, which holds them by projection.
    let every = Method::EVERY.to_vec();
    let cases: [(&str, Vec<Method>); 10] = [
        ("particle_on_line", all.clone()),
        ("bouncing", all.clone()),
        ("chain", stiff.clone()),
        ("cloth", stiff),
        ("oscillator", all.clone()),
        ("rotation", all),
        ("particle_on_line_constrained", every.clone()),
        ("bead_on_wire", every.clone()),
        ("particle_on_line_xpbd", every),
        ("rod_chain", vec![Dopri5, ImplicitEuler, Xpbd]),
    ];
    for (name, methods) in cases {
        let scene = shipped(name);
        assert_eq!(scene.name, name);
        for method in methods {
            let (sim, lowest) = run_one_second(&scene, method);
            match name {
                "bouncing" => {
                    for x in sim.x() {
                        assert!(
                            x.y >= 0.0 && x.x <= 2.0,
                            "{method}: {x:?} went through a plane"
                        );
                    }
                }
                "chain" | "cloth" | "rod_chain" => {
                    let p = &sim.system.particles;
                    let start = &scene.system().particles;
                    for i in (0..p.len()).filter(|&i| p.pinned[i]) {
                        assert_eq!(p.x[i], start.x[i], "{method}: pinned particle {i} moved");
                    }
                    // It fell: some particle went well below the pins.
                    assert!(lowest < -0.3, "{name} {method}: lowest y {lowest}");
                }
                _ => {}
            }
        }
    }
}

#[test]
fn explicit_integrators_run_the_stiff_scenes_below_their_step_limit() {
    // chain: fastest mode ~ 2 sqrt(ks/m) = 894 rad/s; RK4 is stable for h w < 2.78.
    let scene = shipped("chain");
    let mut sim = scene.build_with(Some(Method::Rk4), Some(1e-3));
    for _ in 0..1000 {
        sim.step().unwrap();
    }
    assert!(sim.x().iter().all(|x| x.norm() < 2.0));
}

#[test]
fn particle_on_line_settles_at_f_over_k_under_a_steady_pull() {
    use particled::sim::params::Value;
    let scene = shipped("particle_on_line");
    let mut sim = scene.build();
    sim.set_params(&[("pull.force".into(), Value::Vec3([0.0, 5.0, 0.0]))])
        .unwrap();
    for _ in 0..3000 {
        sim.step().unwrap();
    }
    let y = sim.x()[0].y;
    assert!((y - 5.0 / 1000.0).abs() < 1e-9, "y = {y}");
}

/// A 300 x 300 grid with a whole row pinned (300 pins), after a chain with three: building
/// it pins exactly those particles (the pin lists are read once, not searched per
/// particle), and drops exactly the springs between two pins.
#[test]
fn a_300_by_300_grid_with_a_pinned_row_pins_exactly_that_row() {
    use particled::sim::force::Force;
    let (rows, cols, row) = (300usize, 300usize, 137usize);
    let chain_pins = [0usize, 49, 7];
    let pins: Vec<String> = (0..cols).map(|c| format!("[{row}, {c}]")).collect();
    let text = format!(
        "name = \"big\"\n\
         [[chains]]\nid = \"rope\"\ncount = 50\nstart = [0.0, 1.0, 0.0]\nend = [1.0, 1.0, 0.0]\n\
         mass = 0.1\npinned = {chain_pins:?}\nks = 10.0\n\
         [[grids]]\nid = \"sheet\"\nrows = {rows}\ncols = {cols}\nrow_step = [0.0, 0.0, 0.01]\n\
         col_step = [0.01, 0.0, 0.0]\nmass = 0.01\npinned = [{}]\nks = 100.0\n",
        pins.join(", ")
    );
    let scene = Scene::parse(&text, "big.toml").unwrap_or_else(|e| panic!("{e}"));
    let p = &scene.system().particles;
    assert_eq!(p.len(), 50 + rows * cols);
    let expected: Vec<usize> = chain_pins
        .iter()
        .copied()
        .chain((0..cols).map(|c| 50 + row * cols + c))
        .collect();
    let mut pinned: Vec<usize> = (0..p.len()).filter(|&i| p.pinned[i]).collect();
    let mut expected_sorted = expected.clone();
    expected_sorted.sort();
    pinned.sort();
    assert_eq!(pinned, expected_sorted);
    for &i in &expected {
        assert_eq!(p.inv_mass[i], 0.0, "particle {i}");
    }
    let Some(Force::Springs(sheet)) = scene.system().force("sheet") else {
        panic!("no sheet springs");
    };
    // Structural and shear springs, less the cols - 1 joining neighbours in the pinned row.
    let all = 2 * rows * (cols - 1) + 2 * (rows - 1) * (cols - 1);
    assert_eq!(sheet.pairs.len(), all - (cols - 1));
    assert!(sheet
        .pairs
        .iter()
        .all(|&[a, b]| !(p.pinned[a as usize] && p.pinned[b as usize])));
}

/// One bad scene: the text, and what the error must name.
struct Bad {
    what: &'static str,
    text: String,
    field: &'static str,
    reason: &'static str,
}

const ONE_PARTICLE: &str = "[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\n";
const TWO_PARTICLES: &str = "[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\npinned = true\n[[particles]]\nx = [1.0, 0.0, 0.0]\nmass = 1.0\n";

fn bad(what: &'static str, body: &str, field: &'static str, reason: &'static str) -> Bad {
    Bad {
        what,
        text: format!("name = \"bad\"\n{body}"),
        field,
        reason,
    }
}

#[test]
fn each_invalid_scene_fails_with_its_own_message() {
    let cases = vec![
        bad("negative mass", "[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = -1.0\n", "particles[0].mass", "must be > 0"),
        bad("zero mass", "[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 0.0\n", "particles[0].mass", "must be > 0"),
        bad("non-finite position", "[[particles]]\nx = [0.0, nan, 0.0]\nmass = 1.0\n", "particles[0].x", "must be finite"),
        bad("infinite velocity", "[[particles]]\nx = [0.0, 0.0, 0.0]\nv = [inf, 0.0, 0.0]\nmass = 1.0\n", "particles[0].v", "must be finite"),
        bad("no particles", "", "particles", "no particles"),
        bad("unknown integrator", &format!("[run]\nintegrator = \"leapfrog\"\n{ONE_PARTICLE}"), "run.integrator", "unknown integrator 'leapfrog'"),
        bad("zero dt", &format!("[run]\ndt = 0.0\n{ONE_PARTICLE}"), "run.dt", "must be > 0"),
        bad("huge dt", &format!("[run]\ndt = 5.0\n{ONE_PARTICLE}"), "run.dt", "must be <="),
        bad("negative rtf", &format!("[run]\nrtf = -1.0\n{ONE_PARTICLE}"), "run.rtf", "must be >= 0"),
        bad("zero Newton tolerance", &format!("[run]\nnewton_tol = 0.0\n{ONE_PARTICLE}"), "run.newton_tol", "must be in [1e-16, 0.1]"),
        bad("no Newton iterates", &format!("[run]\nnewton_max_iter = 0\n{ONE_PARTICLE}"), "run.newton_max_iter", "must be in [1, 1000]"),
        bad("unknown top-level field", &format!("gravity = 9.81\n{ONE_PARTICLE}"), "gravity", "unknown field `gravity`"),
        bad("unknown particle field", "[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\nmas = 2.0\n", "particles[0].mas", "unknown field `mas`"),
        bad("wrong type", "[[particles]]\nx = \"here\"\nmass = 1.0\n", "particles[0].x", "invalid type"),
        bad("short vector", "[[particles]]\nx = [0.0, 0.0]\nmass = 1.0\n", "particles[0].x", "invalid length 2"),
        bad("spring to a missing particle", &format!("{TWO_PARTICLES}[forces.s]\ntype = \"springs\"\nks = 1.0\npairs = [[0, 7]]\n"), "forces.s.pairs[0]", "spring to missing particle 7"),
        bad("spring to itself", &format!("{TWO_PARTICLES}[forces.s]\ntype = \"springs\"\nks = 1.0\npairs = [[1, 1]]\n"), "forces.s.pairs[0]", "to itself"),
        bad("spring between pinned particles", "[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\npinned = true\n[[particles]]\nx = [1.0, 0.0, 0.0]\nmass = 1.0\npinned = true\n[forces.s]\ntype = \"springs\"\nks = 1.0\npairs = [[0, 1]]\n", "forces.s.pairs[0]", "two pinned particles"),
        bad("spring of positive rest length with its ends together", "[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\npinned = true\n[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\n[forces.s]\ntype = \"springs\"\nks = 1.0\npairs = [[0, 1]]\nrest = [0.5]\n", "forces.s.pairs[0]", "has no direction there"),
        bad("rest lengths do not match pairs", &format!("{TWO_PARTICLES}[forces.s]\ntype = \"springs\"\nks = 1.0\npairs = [[0, 1]]\nrest = [1.0, 2.0]\n"), "forces.s.rest", "2 lengths for 1 pairs"),
        bad("negative stiffness", &format!("{TWO_PARTICLES}[forces.s]\ntype = \"springs\"\nks = -5.0\npairs = [[0, 1]]\n"), "forces.s.ks", "must be >= 0"),
        bad("unknown force type", &format!("{ONE_PARTICLE}[forces.m]\ntype = \"magnet\"\n"), "forces.m.type", "unknown variant `magnet`"),
        bad("unknown force field", &format!("{ONE_PARTICLE}[forces.gravity]\ntype = \"gravity\"\ng = [0.0, -9.81, 0.0]\nscale = 2.0\n"), "forces.gravity", "unknown field `scale`"),
        bad("penalty with neither line nor plane", &format!("{ONE_PARTICLE}[forces.p]\ntype = \"penalty\"\nk = 1.0\n"), "forces.p", "exactly one of 'line' or 'plane'"),
        bad("penalty along a zero direction", &format!("{ONE_PARTICLE}[forces.p]\ntype = \"penalty\"\nk = 1.0\nline = {{ point = [0.0, 0.0, 0.0], direction = [0.0, 0.0, 0.0] }}\n"), "forces.p.line.direction", "non-zero vector"),
        bad("penalty on a missing particle", &format!("{ONE_PARTICLE}[forces.p]\ntype = \"penalty\"\nk = 1.0\nparticles = [3]\nplane = {{ point = [0.0, 0.0, 0.0], normal = [0.0, 1.0, 0.0] }}\n"), "forces.p.particles", "particle 3 does not exist"),
        bad("restitution above one", &format!("{ONE_PARTICLE}[colliders.floor]\ntype = \"plane\"\npoint = [0.0, 0.0, 0.0]\nnormal = [0.0, 1.0, 0.0]\nrestitution = 1.5\n"), "colliders.floor.restitution", "must be in [0, 1]"),
        bad("plane with zero normal", &format!("{ONE_PARTICLE}[colliders.floor]\ntype = \"plane\"\npoint = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 0.0]\nrestitution = 0.5\n"), "colliders.floor.normal", "non-zero vector"),
        bad("reserved name", &format!("{ONE_PARTICLE}[forces.dt]\ntype = \"drag\"\nkd = 1.0\n"), "forces.dt", "reserved"),
        bad("name used twice", &format!("{ONE_PARTICLE}[forces.floor]\ntype = \"drag\"\nkd = 1.0\n[colliders.floor]\ntype = \"plane\"\npoint = [0.0, 0.0, 0.0]\nnormal = [0.0, 1.0, 0.0]\nrestitution = 0.5\n"), "colliders.floor", "used twice"),
        bad("chain of one", "[[chains]]\nid = \"c\"\ncount = 1\nstart = [0.0, 0.0, 0.0]\nend = [1.0, 0.0, 0.0]\nmass = 1.0\nks = 1.0\n", "chains[0].count", "at least 2"),
        bad("chain pin outside", "[[chains]]\nid = \"c\"\ncount = 3\nstart = [0.0, 0.0, 0.0]\nend = [1.0, 0.0, 0.0]\nmass = 1.0\npinned = [3]\nks = 1.0\n", "chains[0].pinned", "outside the chain"),
        bad("grid pin outside", "[[grids]]\nid = \"g\"\nrows = 2\ncols = 3\nrow_step = [0.0, 0.0, 1.0]\ncol_step = [1.0, 0.0, 0.0]\nmass = 1.0\npinned = [[0, 1], [2, 0]]\nks = 1.0\n", "grids[0].pinned", "[2, 0] is outside the 2 x 3 grid"),
        bad("absurd grid", "[[grids]]\nid = \"g\"\nrows = 100000\ncols = 100000\nrow_step = [0.0, 0.0, 1.0]\ncol_step = [1.0, 0.0, 0.0]\nmass = 1.0\nks = 1.0\n", "particles", "more than the limit"),
        bad("parallel grid steps", "[[grids]]\nid = \"g\"\nrows = 2\ncols = 2\nrow_step = [1.0, 0.0, 0.0]\ncol_step = [2.0, 0.0, 0.0]\nmass = 1.0\nks = 1.0\n", "grids[0].row_step", "not parallel"),
        bad("mouse spring on a missing particle", &format!("{ONE_PARTICLE}[forces.m]\ntype = \"mouse_spring\"\nparticle = 4\ntarget = [0.0, 0.0, 0.0]\nstiffness = 10.0\n"), "forces.m.particle", "particle 4 does not exist"),
        bad("bad key name", &format!("{ONE_PARTICLE}[forces.\"a.b\"]\ntype = \"drag\"\nkd = 1.0\n"), "forces.a.b", "letters, digits"),
        bad("broken syntax", "[[particles]\nx = 1\n", "", "line 2"),
    ];
    let mut reasons = std::collections::HashSet::new();
    for case in &cases {
        let err = Scene::parse(&case.text, "bad.toml")
            .err()
            .unwrap_or_else(|| panic!("{}: the scene loaded", case.what));
        assert_eq!(err.file, "bad.toml", "{}", case.what);
        assert_eq!(err.field, case.field, "{}: {err}", case.what);
        assert!(
            err.reason.contains(case.reason),
            "{}: reason '{}' does not say '{}'",
            case.what,
            err.reason,
            case.reason
        );
        let shown = err.to_string();
        assert!(shown.starts_with("bad.toml"), "{shown}");
        reasons.insert(format!("{}|{}", err.field, err.reason));
    }
    assert_eq!(
        reasons.len(),
        cases.len(),
        "two bad cases gave the same message"
    );
}
