//! The bead on a circular wire (config/scenes/bead_on_wire.toml) at h = 1/60: its
//! small-swing period against the pendulum's 2 pi sqrt(r / g), and its energy over a minute
//! against the swing's, per integrator.

use super::cost::{self, PerSecond, Wall, Work};
use crate::sim::{Method, Scene, Simulation};
use anyhow::Context;
use std::fmt::Write as _;

const SCENE: &str = include_str!("../../../config/scenes/bead_on_wire.toml");
/// The shipped release point, r (sin 0.5, -cos 0.5, 0).
const RELEASE: &str = "x = [0.479425538604203, -0.8775825618903728, 0.0]";
/// The wire's radius (m) and gravity (m/s^2), as the scene ships them.
const RADIUS: f64 = 1.0;
const G: f64 = 9.81;
/// The shipped release angle (rad).
const SWING: f64 = 0.5;
/// The small swing the period is measured on (rad), started at its left extreme.
pub const SMALL_SWING: f64 = 0.05;
/// The step (s).
pub const H: f64 = 1.0 / 60.0;
/// Seconds of the period run and of the energy run.
const PERIOD_SECONDS: f64 = 30.0;
const ENERGY_SECONDS: f64 = 60.0;
/// Seconds of each timed run.
const WALL_SECONDS: f64 = 10.0;

/// The integrators run on the bead.
pub const METHODS: [Method; 4] = [
    Method::Rk4,
    Method::SymplecticEuler,
    Method::Xpbd,
    Method::ImplicitEuler,
];

/// What one integrator does with the bead.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeadRun {
    pub method: Method,
    /// The mean period over the small swing's whole periods (s); NaN if fewer than two.
    pub period: f64,
    /// (period - 2 pi sqrt(r / g)) / 2 pi sqrt(r / g).
    pub period_error: f64,
    /// Whole periods measured.
    pub periods: usize,
    /// Largest |E - E0| over the energy run, over the swing's energy m g r (1 - cos 0.5).
    pub energy_drift: f64,
    /// The energy left above the bottom at the end, as a fraction of the swing's.
    pub energy_left: f64,
    /// Largest distance from the wire over the energy run (m).
    pub off_wire: f64,
    /// XPBD's substeps per step (the default; unused by the others).
    pub substeps: u32,
    pub work: PerSecond,
    pub wall: Wall,
}

/// The pendulum's small-swing period, 2 pi sqrt(r / g).
pub fn pendulum_period() -> f64 {
    2.0 * std::f64::consts::PI * (RADIUS / G).sqrt()
}

fn scene(theta: f64) -> anyhow::Result<Scene> {
    anyhow::ensure!(
        SCENE.contains(RELEASE),
        "bead_on_wire.toml no longer has `{RELEASE}`"
    );
    let x = format!(
        "x = [{}, {}, 0.0]",
        RADIUS * theta.sin(),
        -RADIUS * theta.cos()
    );
    Ok(Scene::parse(
        &SCENE.replace(RELEASE, &x),
        "bead_on_wire.toml",
    )?)
}

fn steps_of(seconds: f64) -> u64 {
    (seconds / H).round() as u64
}

/// Times at which x crosses zero going up, by linear interpolation between steps.
fn upward_crossings(sim: &mut Simulation, seconds: f64) -> anyhow::Result<Vec<f64>> {
    let mut out = Vec::new();
    let mut last = (sim.time(), sim.x()[0].x);
    for _ in 0..steps_of(seconds) {
        sim.step().context("a bead step failed")?;
        let now = (sim.time(), sim.x()[0].x);
        if last.1 < 0.0 && now.1 >= 0.0 {
            out.push(last.0 + (now.0 - last.0) * (-last.1) / (now.1 - last.1));
        }
        last = now;
    }
    Ok(out)
}

/// The period, energy and cost of one integrator.
pub fn run(method: Method, repeats: usize) -> anyhow::Result<BeadRun> {
    let small = scene(-SMALL_SWING)?;
    let mut sim = small.build_with(Some(method), Some(H));
    let crossings = upward_crossings(&mut sim, PERIOD_SECONDS)?;
    let periods = crossings.len().saturating_sub(1);
    let period = if periods > 0 {
        (crossings[periods] - crossings[0]) / periods as f64
    } else {
        f64::NAN
    };
    let exact = pendulum_period();

    let shipped = scene(SWING)?;
    let mut sim = shipped.build_with(Some(method), Some(H));
    let mass = sim.system.particles.mass[0];
    let swing = mass * G * RADIUS * (1.0 - SWING.cos());
    let e0 = sim.energy().total;
    let bottom = e0 - swing;
    let (mut worst, mut off) = (0.0f64, 0.0f64);
    let mut work = Work::default();
    for _ in 0..steps_of(ENERGY_SECONDS) {
        work.add(&sim.step().context("a bead step failed")?);
        worst = worst.max((sim.energy().total - e0).abs() / swing);
        let x = sim.x()[0];
        off = off.max((x.x.hypot(x.y) - RADIUS).abs().max(x.z.abs()));
    }
    let energy_left = (sim.energy().total - bottom) / swing;
    let wall = cost::wall_time(
        || Ok(shipped.build_with(Some(method), Some(H))),
        steps_of(WALL_SECONDS),
        WALL_SECONDS,
        repeats,
    )?;
    Ok(BeadRun {
        method,
        period,
        period_error: (period - exact) / exact,
        periods,
        energy_drift: worst,
        energy_left,
        off_wire: off,
        substeps: sim.settings.substeps,
        work: work.per_second(ENERGY_SECONDS),
        wall,
    })
}

/// Every method of [`METHODS`].
pub fn measure(repeats: usize, mut tick: impl FnMut(&str)) -> anyhow::Result<Vec<BeadRun>> {
    METHODS
        .iter()
        .map(|&m| {
            tick(&format!("bead on a wire {m}"));
            run(m, repeats)
        })
        .collect()
}

/// Progress increments of [`measure`].
pub fn runs() -> u64 {
    METHODS.len() as u64
}

/// The section of penalty.md.
pub(super) fn markdown(runs: &[BeadRun], repeats: usize) -> String {
    let mut s = String::new();
    let substeps = runs
        .iter()
        .find(|r| r.method == Method::Xpbd)
        .map_or(0, |r| r.substeps);
    let exact = pendulum_period();
    let _ = writeln!(s, "## A bead on a circular wire\n");
    let _ = writeln!(
        s,
        "config/scenes/bead_on_wire.toml: a bead of 0.1 kg on a vertical wire of radius \
         {RADIUS} m under g = {G} m/s^2, at h = 1/60 (xpbd with {substeps} substeps, its \
         default). Period: released {SMALL_SWING} rad from the bottom, the mean time between \
         upward zero crossings over {PERIOD_SECONDS} s, against 2 pi sqrt(r / g) = {exact:.6} \
         s (the finite swing itself adds theta^2 / 16 = {:.1e}). Energy: released {SWING} rad \
         from the bottom as shipped, the largest |E - E0| over {ENERGY_SECONDS} s relative to \
         the swing's energy m g r (1 - cos {SWING}), the swing's energy left at the end, and \
         the largest distance from the wire. Cost per simulated second: steps / derivative \
         evaluations / constraint CG iterations (/ Newton's CG iterations) / wall time, the \
         median of {repeats} runs of {WALL_SECONDS} s (min-max) in us.\n",
        SMALL_SWING * SMALL_SWING / 16.0
    );
    let _ = writeln!(
        s,
        "| integrator | period (s) | period error | largest \\|E - E0\\| / swing | swing \
         energy left | off the wire (m) | cost |\n|---|---|---|---|---|---|---|"
    );
    for r in runs {
        let _ = writeln!(
            s,
            "| {} | {:.6} ({} periods) | {:+.3} % | {:.2e} | {:.3e} | {:.1e} | {} |",
            r.method,
            r.period,
            r.periods,
            100.0 * r.period_error,
            r.energy_drift,
            r.energy_left,
            r.off_wire,
            cost::show(r.work, r.wall)
        );
    }
    let find = |m: Method| runs.iter().find(|r| r.method == m);
    if let (Some(rk4), Some(se), Some(xpbd)) = (
        find(Method::Rk4),
        find(Method::SymplecticEuler),
        find(Method::Xpbd),
    ) {
        let _ = writeln!(
            s,
            "\nAt 60 Hz the period is the pendulum's to {:.3} % with rk4, {:.3} % with \
             symplectic Euler and {:.3} % with xpbd. Over {ENERGY_SECONDS} s rk4's energy \
             stays within {:.1e} of the swing's; symplectic Euler's drifts by up to {:.2} of \
             it (with a velocity-dependent constraint force it is no longer symplectic); xpbd \
             keeps {:.2} of the swing's energy at the end.",
            100.0 * rk4.period_error.abs(),
            100.0 * se.period_error.abs(),
            100.0 * xpbd.period_error.abs(),
            rk4.energy_drift,
            se.energy_drift,
            xpbd.energy_left,
        );
    }
    s
}
