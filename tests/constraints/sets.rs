//! Constraint sets that cannot be solved: bad tables fail with the field and the reason;
//! redundant and conflicting sets are refused at scene build, naming their constraints;
//! a conflicting set too large for the dense check shows at run time as degraded steps,
//! reported and never divided by.

use particled::sim::{Method, Scene};

const ONE: &str = "[[particles]]\nx = [0.0, -1.0, 0.0]\nmass = 1.0\n";
/// Three free particles in a triangle and a fourth pinned.
const FOUR: &str = "[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\n\
    [[particles]]\nx = [1.0, 0.0, 0.0]\nmass = 1.0\n\
    [[particles]]\nx = [0.0, 1.0, 0.0]\nmass = 1.0\n\
    [[particles]]\nx = [0.0, 0.0, 5.0]\nmass = 1.0\npinned = true\n";

fn error(body: &str) -> particled::sim::SceneError {
    match Scene::parse(&format!("name = \"bad\"\n{body}"), "bad.toml") {
        Ok(_) => panic!("the scene loaded:\n{body}"),
        Err(e) => e,
    }
}

fn line(name: &str, point: &str, direction: &str) -> String {
    format!(
        "[constraints.{name}]\ntype = \"on_line\"\nparticle = 0\npoint = {point}\ndirection = {direction}\n"
    )
}

#[test]
fn each_invalid_constraint_fails_with_its_own_message() {
    let cases: Vec<(&str, String, &str, &str)> = vec![
        ("missing particle", format!("{ONE}[constraints.c]\ntype = \"on_plane\"\nparticle = 3\npoint = [0.0, 0.0, 0.0]\nnormal = [0.0, 1.0, 0.0]\n"), "constraints.c.particle", "particle 3 does not exist"),
        ("zero direction", format!("{ONE}{}", line("c", "[0.0, 0.0, 0.0]", "[0.0, 0.0, 0.0]")), "constraints.c.direction", "non-zero vector"),
        ("zero normal", format!("{ONE}[constraints.c]\ntype = \"on_plane\"\nparticle = 0\npoint = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 0.0]\n"), "constraints.c.normal", "non-zero vector"),
        ("zero radius", format!("{ONE}[constraints.c]\ntype = \"on_circle\"\nparticle = 0\ncenter = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 1.0]\nradius = 0.0\n"), "constraints.c.radius", "must be > 0"),
        ("bead on the axis", format!("{ONE}[constraints.c]\ntype = \"on_circle\"\nparticle = 0\ncenter = [0.0, 0.0, 0.0]\nnormal = [0.0, 1.0, 0.0]\nradius = 1.0\n"), "constraints.c.particle", "circle's axis"),
        ("rod to itself", format!("{FOUR}[constraints.c]\ntype = \"distance\"\nparticles = [1, 1]\n"), "constraints.c.particles", "to itself"),
        ("rod to a missing particle", format!("{FOUR}[constraints.c]\ntype = \"distance\"\nparticles = [1, 9]\n"), "constraints.c.particles", "missing particle 9"),
        ("zero rod length", format!("{FOUR}[constraints.c]\ntype = \"distance\"\nparticles = [0, 1]\nlength = 0.0\n"), "constraints.c.length", "must be > 0"),
        ("rods with too few lengths", format!("{FOUR}[constraints.c]\ntype = \"rods\"\npairs = [[0, 1], [1, 2]]\nlengths = [1.0]\n"), "constraints.c.lengths", "1 lengths for 2 pairs"),
        ("pinned particle", format!("{FOUR}[constraints.c]\ntype = \"to_point\"\nparticle = 3\n"), "constraints.c.particle", "pinned"),
        ("negative compliance", format!("{ONE}{}alpha = -1.0\n", line("c", "[0.0, -1.0, 0.0]", "[1.0, 0.0, 0.0]")), "constraints.c.alpha", "must be >= 0"),
        ("unknown kind", format!("{ONE}[constraints.c]\ntype = \"on_sphere\"\n"), "constraints.c.type", "unknown variant `on_sphere`"),
        ("reserved name", format!("{ONE}[forces.constraints]\ntype = \"drag\"\nkd = 1.0\n"), "forces.constraints", "reserved"),
        ("rods with a stiffness", "[[chains]]\nid = \"c\"\ncount = 3\nstart = [0.0, 0.0, 0.0]\nend = [1.0, 0.0, 0.0]\nmass = 1.0\nlinks = \"rods\"\nks = 5.0\n".to_string(), "chains[0].ks", "rod links have no stiffness"),
        ("springs without one", "[[chains]]\nid = \"c\"\ncount = 3\nstart = [0.0, 0.0, 0.0]\nend = [1.0, 0.0, 0.0]\nmass = 1.0\n".to_string(), "chains[0].ks", "need a stiffness"),
        ("bad feedback", format!("[run.constraints]\nks = -1.0\n{ONE}"), "run.constraints.ks", "must be >= 0"),
    ];
    for (what, body, field, reason) in cases {
        let e = error(&body);
        assert_eq!(e.field, field, "{what}: {e}");
        assert!(
            e.reason.contains(reason),
            "{what}: '{}' does not say '{reason}'",
            e.reason
        );
    }
}

#[test]
fn the_same_particle_on_two_identical_lines_is_redundant() {
    let e = error(&format!(
        "{ONE}{}{}",
        line("rail", "[0.0, -1.0, 0.0]", "[1.0, 0.0, 0.0]"),
        line("again", "[5.0, -1.0, 0.0]", "[-2.0, 0.0, 0.0]")
    ));
    assert_eq!(e.field, "constraints", "{e}");
    assert!(e.reason.starts_with("redundant constraints"), "{e}");
    assert!(
        e.reason.contains("\"again\"") && e.reason.contains("\"rail\""),
        "{e}"
    );
}

#[test]
fn a_closed_loop_of_three_rods_loads_and_a_fourth_duplicate_is_redundant() {
    let loop3 =
        format!("{FOUR}[constraints.loop]\ntype = \"rods\"\npairs = [[0, 1], [1, 2], [2, 0]]\n");
    let scene = Scene::parse(&format!("name = \"ok\"\n{loop3}"), "ok.toml").unwrap();
    assert_eq!(scene.system().constraints().rows(), 3);
    let e = error(&format!(
        "{loop3}[constraints.extra]\ntype = \"distance\"\nparticles = [2, 1]\n"
    ));
    assert!(e.reason.starts_with("redundant constraints"), "{e}");
    assert!(
        e.reason.contains("\"extra\"") && e.reason.contains("\"loop\""),
        "{e}"
    );
}

#[test]
fn two_parallel_planes_apart_and_a_rod_shorter_than_its_twin_conflict() {
    let e = error(&format!(
        "{ONE}[constraints.floor]\ntype = \"on_plane\"\nparticle = 0\npoint = [0.0, -1.0, 0.0]\nnormal = [0.0, 1.0, 0.0]\n\
         [constraints.ceiling]\ntype = \"on_plane\"\nparticle = 0\npoint = [0.0, 2.0, 0.0]\nnormal = [0.0, -1.0, 0.0]\n"
    ));
    assert!(e.reason.starts_with("conflicting constraints"), "{e}");
    assert!(
        e.reason.contains("\"ceiling\"") && e.reason.contains("\"floor\""),
        "{e}"
    );
    // Rows y + 1 and 2 - y with gradients +y and -y: the dependent direction is
    // (1, 1) / sqrt 2, along which the start (y = -1, so C = (0, 3)) misses by 3 / sqrt 2.
    assert!(e.reason.contains("misses them by 2.121e0 m"), "{e}");
    let e = error(&format!(
        "{FOUR}[constraints.a]\ntype = \"distance\"\nparticles = [0, 1]\n\
         [constraints.b]\ntype = \"distance\"\nparticles = [0, 1]\nlength = 0.5\n"
    ));
    assert!(e.reason.starts_with("conflicting constraints"), "{e}");
    assert!(
        e.reason.contains("\"a\"") && e.reason.contains("\"b\""),
        "{e}"
    );
}

/// A chain of 700 rods with its last rod repeated at another length: over the dense
/// check's size, so it loads, and every step reports the conflict (a degraded solve:
/// breakdown or the iteration cap) while the state stays finite.
#[test]
fn a_conflict_too_large_for_the_dense_check_is_reported_in_every_step() {
    use particled::sim::constraint::DENSE_RANK_MAX;
    let count = DENSE_RANK_MAX + 101;
    let text = format!(
        "name = \"long\"\n[run]\nintegrator = \"rk4\"\ndt = 0.001\n\
         [[chains]]\nid = \"rope\"\ncount = {count}\nstart = [0.0, 0.0, 0.0]\nend = [{}, 0.0, 0.0]\n\
         mass = 0.01\npinned = [0]\nlinks = \"rods\"\n\
         [constraints.twin]\ntype = \"distance\"\nparticles = [{}, {}]\nlength = 0.009\n\
         [forces.gravity]\ntype = \"gravity\"\ng = [0.0, -9.81, 0.0]\n",
        0.01 * (count - 1) as f64,
        count - 2,
        count - 1
    );
    let scene = Scene::parse(&text, "long.toml").unwrap_or_else(|e| panic!("{e}"));
    let mut sim = scene.build_with(Some(Method::SymplecticEuler), None);
    let mut degraded = 0;
    for _ in 0..5 {
        let report = sim.step().expect("a degraded step is still a step");
        degraded += u32::from(report.constraint_degraded);
        assert!(!report.converged || !report.constraint_degraded);
        assert!(sim.x().iter().all(|x| x.iter().all(|c| c.is_finite())));
    }
    assert_eq!(degraded, 5);
}
