//! The matrix the implicit solve hands to CG, A = M - h Jv - h^2 Jx assembled in
//! `JacobianMode::Solver`, with the pinned particles' rows and columns removed
//! (Baraff-Witkin's filter), is symmetric positive definite: for every shipped scene
//! (every TOML file under config/scenes, config/hard and config/bench), at its start, after
//! a few steps of its own integrator, and at random states with jittered positions (many
//! springs compressed), random velocities and a stiff mouse spring; at the scene's dt and
//! at h = 0.1 and 1; and likewise for one scene holding every force kind at once. (With a
//! radial field's swirl and repulsion in the solver's matrix, as they once were,
//! config/hard/vortex.toml fails: not symmetric, and not definite from h = 0.1 on.)
//!
//! Positive definiteness is decided by a Cholesky factorization: nalgebra's dense one for
//! matrices up to `DENSE_MAX` rows, and for every matrix a banded one (the filtered matrix
//! in particle order has the bandwidth of its spring pattern: 305 for the 100 x 100 cloth,
//! where a dense matrix would take 7 GB).

mod common;

use common::{dense, Rng};
use nalgebra::{Cholesky, DMatrix};
use particled::headless::load_scene;
use particled::sim::force::{Force, JacobianMode};
use particled::sim::lanes::Lanes;
use particled::sim::sparse::BlockSparse;
use particled::sim::{Mat3, ParticleSystem, Scene, Vec3};
use std::path::{Path, PathBuf};

/// Where the shipped scenes are.
const DIRS: [&str; 3] = ["config/scenes", "config/hard", "config/bench"];
/// Step sizes the matrix is checked at, beside the scene's own dt.
const STEPS_H: [f64; 2] = [0.1, 1.0];
/// Relative symmetry tolerance: |A - A^T|_max <= SYMMETRY_TOL |A|_max.
const SYMMETRY_TOL: f64 = 1e-12;
/// Steps of the scene's own integrator before the second checked state.
const STEPS: usize = 5;
/// Random states per scene.
const RANDOM_STATES: usize = 3;
/// Largest filtered matrix (rows) also factored densely by nalgebra.
const DENSE_MAX: usize = 800;

/// Every scene file shipped in `DIRS`, sorted within each directory.
fn shipped_scenes() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    for dir in DIRS {
        let mut here: Vec<PathBuf> = std::fs::read_dir(root.join(dir))
            .unwrap_or_else(|e| panic!("{dir}: {e}"))
            .map(|entry| entry.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "toml"))
            .collect();
        assert!(!here.is_empty(), "no scenes in {dir}");
        here.sort();
        files.extend(here);
    }
    files
}

/// A scene with every force kind at once: a pinned cloth with shear and bend springs, a
/// rope, a loose particle, springs joining them (one far shorter than its rest length),
/// gravity, drag on some particles, penalty forces to a line and a plane, wind, a
/// repelling and an attracting swirling field, a constant force and a mouse spring.
const EVERYTHING: &str = r#"
name = "everything"
[run]
integrator = "implicit_euler"
dt = 0.01
# The linearized step alone: at this stiffness Newton's corrections need more iterates.
newton_max_iter = 1

[[particles]]
x = [1.0, 1.0, 0.0]
mass = 0.1

[[chains]]
id = "rope"
count = 8
start = [0.0, 0.5, 0.0]
end = [0.7, 0.5, 0.0]
mass = 0.03
pinned = [0]
ks = 1.0e4
kd = 0.1

[[grids]]
id = "sheet"
rows = 6
cols = 6
row_step = [0.0, 0.0, 0.1]
col_step = [0.1, 0.0, 0.0]
mass = 0.02
pinned = [[0, 0], [0, 5]]
ks = 3000.0
kd = 0.5
shear = true
bend = true

[forces.links]
type = "springs"
ks = 500.0
kd = 0.2
pairs = [[0, 8], [8, 44], [2, 20]]
rest = [0.1, 1.5, 0.3]

[forces.gravity]
type = "gravity"
g = [0.0, -9.81, 0.0]

[forces.air]
type = "drag"
kd = 0.05
particles = [0, 3, 4, 30]

[forces.rail]
type = "penalty"
k = 200.0
kd = 1.0
line = { point = [0.0, 0.5, 0.0], direction = [1.0, 0.0, 0.0] }
particles = [5, 6]

[forces.table]
type = "penalty"
k = 50.0
plane = { point = [0.0, 0.0, 0.0], normal = [0.0, 1.0, 0.0] }
particles = [0]

[forces.wind]
type = "wind"
k = 0.01
velocity = [0.0, 0.0, 1.0]
gust = [0.3, 0.0, 0.5]
frequency = 0.5

[forces.repel]
type = "radial"
center = [0.3, 0.2, 0.2]
axis = [0.0, 0.0, 1.0]
attract = -2.0
swirl = 3.0
softening = 0.05

[forces.sink]
type = "radial"
center = [0.5, 0.6, 0.1]
axis = [0.0, 1.0, 0.0]
attract = 1.5
swirl = -1.0
softening = 0.1
particles = [1, 2, 3, 12, 40]

[forces.push]
type = "constant"
particles = [7]
force = [0.0, 1.0, 0.0]

[forces.mouse]
type = "mouse_spring"
particle = 22
target = [0.5, 1.0, 0.5]
stiffness = 1.0e4
"#;

/// The springs of a system: (a, b, rest) for every spring of every springs object.
fn springs(sys: &ParticleSystem) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    for named in sys.forces().iter() {
        if let Force::Springs(s) = &named.force {
            for (&[a, b], &r) in s.pairs.iter().zip(&s.rest) {
                out.push((a as usize, b as usize, r));
            }
        }
    }
    out
}

/// The fraction of springs shorter than their rest length at positions `x`.
fn compressed_fraction(springs: &[(usize, usize, f64)], x: &[Vec3]) -> f64 {
    let squeezed = springs
        .iter()
        .filter(|&&(a, b, r)| (x[a] - x[b]).norm() < r)
        .count();
    squeezed as f64 / springs.len().max(1) as f64
}

/// One state to check the matrix at.
struct State {
    what: String,
    t: f64,
    x: Vec<Vec3>,
    v: Vec<Vec3>,
    /// With a user mouse spring set (the daemon's dragging) on top of the scene's forces.
    user_drag: Option<u32>,
}

/// The states a scene is checked at: its start, after `STEPS` steps of its own integrator,
/// and `RANDOM_STATES` random ones.
fn states(scene: &Scene, rng: &mut Rng) -> Vec<State> {
    let sys = scene.system();
    let p = &sys.particles;
    let mut out = vec![State {
        what: "start".into(),
        t: 0.0,
        x: p.x.clone(),
        v: p.v.clone(),
        user_drag: None,
    }];
    let mut sim = scene.build_with(None, None);
    let mut taken = 0;
    for _ in 0..STEPS {
        match sim.step() {
            Ok(_) => taken += 1,
            Err(e) => {
                println!(
                    "  {}: step {} failed ({e}); checking there",
                    scene.name,
                    taken + 1
                );
                break;
            }
        }
    }
    out.push(State {
        what: format!("after {taken} {} steps", sim.method()),
        t: sim.time(),
        x: sim.x().to_vec(),
        v: sim.v().to_vec(),
        user_drag: None,
    });
    // Random states: the first jittered about the start by nearly half the shortest rest
    // length; the others first squeezed toward the pins (toward the centroid when none)
    // so that the longest spring relative to its rest length ends below it, then jittered
    // by a fifth of it. Most springs end compressed, some stretched, all turned.
    let springs = springs(sys);
    let shortest = springs.iter().map(|s| s.2).fold(f64::INFINITY, f64::min);
    let reach = if springs.is_empty() { 0.3 } else { shortest };
    let stretch = springs
        .iter()
        .map(|&(a, b, r)| (p.x[a] - p.x[b]).norm() / r)
        .fold(1.0, f64::max);
    let anchors: Vec<Vec3> = (0..p.len())
        .filter(|&i| p.pinned[i])
        .map(|i| p.x[i])
        .collect();
    let pool = if anchors.is_empty() { &p.x } else { &anchors };
    let center = pool.iter().sum::<Vec3>() / pool.len() as f64;
    let free: Vec<u32> = (0..p.len() as u32)
        .filter(|&i| !p.pinned[i as usize])
        .collect();
    for k in 0..RANDOM_STATES {
        let (squeeze, jitter) = if k == 0 {
            (1.0, 0.45 * reach)
        } else {
            (rng.uniform(0.4, 0.6) / stretch, 0.2 * reach)
        };
        let mut x = p.x.clone();
        let mut v = p.v.clone();
        for i in 0..p.len() {
            if !p.pinned[i] {
                x[i] = center + squeeze * (x[i] - center) + rng.vec3(-jitter, jitter);
                v[i] = rng.vec3(-1.0, 1.0);
            }
        }
        let grabbed = free[(rng.next_u64() % free.len() as u64) as usize];
        let squeezed = compressed_fraction(&springs, &x);
        if k > 0 && !springs.is_empty() {
            assert!(
                squeezed > 0.3,
                "{}: random state {k} compresses only {:.0}% of the springs",
                scene.name,
                100.0 * squeezed
            );
        }
        out.push(State {
            what: format!(
                "random state {k} ({:.0}% of the springs compressed, particle {grabbed} dragged)",
                100.0 * squeezed
            ),
            t: rng.uniform(0.0, 10.0),
            x,
            v,
            user_drag: Some(grabbed),
        });
    }
    out
}

/// A = M - h Jv - h^2 Jx, block by block, in the system's pattern.
fn system_matrix(sys: &ParticleSystem, jx: &BlockSparse, jv: &BlockSparse, h: f64) -> BlockSparse {
    let mut a = sys.jacobian_pattern();
    let mass = &sys.particles.mass;
    for (i, d) in a.diag.iter_mut().enumerate() {
        *d = Mat3::identity() * mass[i] - h * jv.diag[i] - h * h * jx.diag[i];
    }
    for e in 0..a.edges.len() {
        a.upper[e] = -h * jv.upper[e] - h * h * jx.upper[e];
        a.lower[e] = -h * jv.lower[e] - h * h * jx.lower[e];
    }
    a
}

/// The largest difference between two matrices of one pattern, relative to their largest
/// entry.
fn max_gap(a: &BlockSparse, b: &BlockSparse) -> f64 {
    let blocks = |m: &BlockSparse| -> Vec<Mat3> {
        m.diag
            .iter()
            .chain(&m.upper)
            .chain(&m.lower)
            .copied()
            .collect()
    };
    let (a, b) = (blocks(a), blocks(b));
    let scale = b.iter().map(|m| m.amax()).fold(f64::MIN_POSITIVE, f64::max);
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).amax())
        .fold(0.0, f64::max)
        / scale
}

/// The filtered matrix: free particles only, numbered in order (`free[i]` for particle i).
struct Filtered<'a> {
    a: &'a BlockSparse,
    free: Vec<Option<usize>>,
    n_free: usize,
}

impl<'a> Filtered<'a> {
    fn new(a: &'a BlockSparse, pinned: &[bool]) -> Self {
        let mut n_free = 0;
        let free = pinned
            .iter()
            .map(|&p| {
                (!p).then(|| {
                    n_free += 1;
                    n_free - 1
                })
            })
            .collect();
        Filtered { a, free, n_free }
    }

    /// The free-free off-diagonal blocks: (row particle, column particle, block A(i, j)),
    /// each edge twice (as (i, j) and (j, i)).
    fn off_diagonal(&self) -> impl Iterator<Item = (usize, usize, &Mat3)> + '_ {
        self.a
            .edges
            .iter()
            .zip(&self.a.upper)
            .zip(&self.a.lower)
            .filter_map(|((&[i, j], u), l)| {
                let (fi, fj) = (self.free[i as usize]?, self.free[j as usize]?);
                Some([(fi, fj, u), (fj, fi, l)])
            })
            .flatten()
    }

    fn diagonal(&self) -> impl Iterator<Item = (usize, &Mat3)> + '_ {
        self.a
            .diag
            .iter()
            .enumerate()
            .filter_map(|(i, d)| Some((self.free[i]?, d)))
    }

    /// |A - A^T|_max / |A|_max over the free blocks (duplicate edges summed first).
    fn asymmetry(&self) -> f64 {
        use std::collections::HashMap;
        let mut blocks: HashMap<(usize, usize), Mat3> = HashMap::new();
        for (i, j, b) in self.off_diagonal() {
            *blocks.entry((i, j)).or_insert_with(Mat3::zeros) += b;
        }
        let scale = self
            .diagonal()
            .map(|(_, d)| d.amax())
            .chain(blocks.values().map(|b| b.amax()))
            .fold(0.0, f64::max);
        let diag = self.diagonal().map(|(_, d)| (d - d.transpose()).amax());
        let off = blocks
            .iter()
            .map(|(&(i, j), b)| (b - blocks[&(j, i)].transpose()).amax());
        diag.chain(off).fold(0.0, f64::max) / scale
    }

    /// Half-bandwidth in scalar rows.
    fn bandwidth(&self) -> usize {
        self.off_diagonal()
            .map(|(i, j, _)| 3 * i.abs_diff(j) + 2)
            .fold(2, usize::max)
    }

    /// A banded Cholesky factorization of the lower triangle: Ok(smallest pivot / largest
    /// diagonal entry), or Err((row, pivot)) at the first pivot that is not positive.
    fn banded_cholesky(&self) -> Result<f64, (usize, f64)> {
        let n = 3 * self.n_free;
        let b = self.bandwidth();
        let w = b + 1;
        // band[i * w + (i - j)] = L(i, j) for i - b <= j <= i.
        let mut band = vec![0.0; n * w];
        let mut put = |r: usize, c: usize, value: f64| {
            if r >= c {
                band[r * w + (r - c)] += value;
            }
        };
        for (i, d) in self.diagonal() {
            for r in 0..3 {
                for c in 0..3 {
                    put(3 * i + r, 3 * i + c, d[(r, c)]);
                }
            }
        }
        for (i, j, blk) in self.off_diagonal() {
            for r in 0..3 {
                for c in 0..3 {
                    put(3 * i + r, 3 * j + c, blk[(r, c)]);
                }
            }
        }
        let max_diag = (0..n).map(|i| band[i * w]).fold(0.0, f64::max);
        let mut min_pivot = f64::INFINITY;
        for i in 0..n {
            let lo = i.saturating_sub(b);
            for j in lo..=i {
                let klo = lo.max(j.saturating_sub(b));
                let mut s = band[i * w + (i - j)];
                for k in klo..j {
                    s -= band[i * w + (i - k)] * band[j * w + (j - k)];
                }
                if j == i {
                    // A NaN pivot fails too.
                    if s.is_nan() || s <= 0.0 {
                        return Err((i, s));
                    }
                    min_pivot = min_pivot.min(s);
                    band[i * w] = s.sqrt();
                } else {
                    band[i * w + (i - j)] = s / band[j * w];
                }
            }
        }
        Ok(min_pivot / max_diag)
    }

    /// The filtered matrix as a dense one (small systems only).
    fn dense(&self) -> DMatrix<f64> {
        let full = dense(self.a);
        let rows: Vec<usize> = self
            .free
            .iter()
            .enumerate()
            .filter(|(_, f)| f.is_some())
            .flat_map(|(i, _)| [3 * i, 3 * i + 1, 3 * i + 2])
            .collect();
        DMatrix::from_fn(rows.len(), rows.len(), |r, c| full[(rows[r], rows[c])])
    }
}

/// Checks one scene at every state and step size; returns what failed, and prints a line
/// per scene.
fn check_scene(scene: &Scene, rng: &mut Rng) -> Vec<String> {
    let mut failures = Vec::new();
    let mut smallest = f64::INFINITY;
    let mut checked = 0;
    let states = states(scene, rng);
    let hs = [scene.dt, STEPS_H[0], STEPS_H[1]];
    let base = scene.system();
    let n_free = base.particles.pinned.iter().filter(|&&p| !p).count();
    for state in &states {
        let mut sys = base.clone();
        if let Some(i) = state.user_drag {
            let target = [state.x[0].x + 1.0, state.x[0].y + 1.0, 0.5];
            sys.user
                .set_drag("grab", i, target, 1e4, 1.0, None, sys.len())
                .unwrap();
        }
        let mut jx = sys.jacobian_pattern();
        let mut jv = sys.jacobian_pattern();
        sys.jacobian(
            state.t,
            &state.x,
            &state.v,
            JacobianMode::Solver,
            &mut jx,
            &mut jv,
        );
        let mut jxv = vec![Vec3::zeros(); sys.len()];
        jx.mul(&state.v, &mut jxv);
        let mut sjx = sys.jacobian_pattern();
        let mut sjv = sys.jacobian_pattern();
        sys.jacobian(
            state.t,
            &state.x,
            &state.v,
            JacobianMode::Symmetric,
            &mut sjx,
            &mut sjv,
        );
        for h in hs {
            let what = format!("{}, {}, h = {h}", scene.name, state.what);
            let blocks = system_matrix(&sys, &jx, &jv, h);
            // The matrix the solver assembles in one pass (one block per spring), and
            // df/dx v beside it, are the same as those built from the Jacobians.
            let mut assembled = sys.system_matrix();
            let mut jxw = vec![Vec3::zeros(); sys.len()];
            sys.assemble_system(
                (state.t, &state.x, &state.v),
                h,
                false,
                Some((&state.v, &mut jxw)),
                &mut assembled,
                &Lanes::serial(),
            );
            let a = assembled.to_block_sparse(sys.forces().edges());
            let gap = max_gap(&a, &blocks);
            if gap.is_nan() || gap > 1e-12 {
                failures.push(format!(
                    "{what}: assembled A differs from M - h Jv - h^2 Jx by {gap:.3e} (relative)"
                ));
            }
            let scale = jxv.iter().map(|v| v.amax()).fold(1e-300, f64::max);
            let off = jxw
                .iter()
                .zip(&jxv)
                .map(|(a, b)| (a - b).amax())
                .fold(0.0, f64::max)
                / scale;
            if off.is_nan() || off > 1e-12 {
                failures.push(format!(
                    "{what}: assembled df/dx v differs by {off:.3e} (relative)"
                ));
            }
            let filtered = Filtered::new(&a, &sys.particles.pinned);
            checked += 1;
            if !a.is_symmetric(SYMMETRY_TOL) {
                failures.push(format!("{what}: BlockSparse::is_symmetric fails"));
            }
            let asym = filtered.asymmetry();
            if asym.is_nan() || asym > SYMMETRY_TOL {
                failures.push(format!("{what}: |A - A^T| / |A| = {asym:.3e}"));
            }
            let banded = filtered.banded_cholesky();
            match banded {
                Ok(pivot) => smallest = smallest.min(pivot),
                Err((row, pivot)) => failures.push(format!(
                    "{what}: Cholesky fails at row {row} of {} (pivot {pivot:.3e})",
                    3 * n_free
                )),
            }
            if 3 * n_free <= DENSE_MAX {
                let dense_ok = Cholesky::new(filtered.dense()).is_some();
                assert_eq!(
                    dense_ok,
                    banded.is_ok(),
                    "{what}: the dense and banded factorizations disagree"
                );
            }
        }
    }
    let dense = if 3 * n_free <= DENSE_MAX {
        "dense and banded"
    } else {
        "banded"
    };
    println!(
        "{}: {} particles ({n_free} free), {} springs, bandwidth {}; {checked} matrices \
         ({} states x h in {hs:?}); {dense} Cholesky; smallest pivot / largest diagonal \
         {smallest:.2e}; {} failures",
        scene.name,
        base.len(),
        springs(base).len(),
        Filtered::new(&base.jacobian_pattern(), &base.particles.pinned).bandwidth(),
        states.len(),
        failures.len()
    );
    let visited: Vec<&str> = states.iter().map(|s| s.what.as_str()).collect();
    println!("  states: {}", visited.join("; "));
    failures
}

#[test]
fn solver_matrix_of_every_shipped_scene_is_symmetric_positive_definite_on_the_free_particles() {
    let files = shipped_scenes();
    assert!(files.len() >= DIRS.len(), "{files:?}");
    let mut rng = Rng::new(0x5eed_9a7e);
    let mut failures = Vec::new();
    let mut failed_scenes = Vec::new();
    for file in &files {
        let scene = load_scene(file).unwrap_or_else(|e| panic!("{e}"));
        let found = check_scene(&scene, &mut rng);
        if !found.is_empty() {
            failed_scenes.push(file.display().to_string());
        }
        failures.extend(found);
    }
    println!("{} scene files checked", files.len());
    assert!(
        failures.is_empty(),
        "{} failures in {failed_scenes:?}:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn solver_matrix_with_every_force_kind_is_symmetric_positive_definite_on_the_free_particles() {
    let scene = Scene::parse(EVERYTHING, "everything.toml").unwrap_or_else(|e| panic!("{e}"));
    let kinds: std::collections::BTreeSet<&str> = scene
        .system()
        .forces()
        .iter()
        .map(|f| f.force.kind_name())
        .collect();
    assert_eq!(kinds.len(), 8, "{kinds:?}");
    let failures = check_scene(&scene, &mut Rng::new(0x5eed_9a7f));
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
