//! Headless runs: step a scene for a while and write its trajectory as CSV or JSON lines.
//!
//! A run is guarded as the daemon's is: after every step the blow-up guard checks the state,
//! and a blow-up (or a failed step) ends the run before that step's state is written, so the
//! output holds only finite numbers.

use crate::sim::guard::{Blowup, Guard};
use crate::sim::{Method, Scene, StepError};
use std::io::{self, Write};
use std::path::Path;
use std::time::{Duration, Instant};

/// Reads and validates a scene file.
pub fn load_scene(path: &Path) -> Result<Scene, crate::sim::SceneError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| crate::sim::SceneError {
        file: file.clone(),
        field: String::new(),
        reason: format!("cannot read: {e}"),
    })?;
    Scene::parse(&text, &file)
}

/// Trajectory file formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// `tick,t,particle,x,y,z,vx,vy,vz`, one row per particle per sample.
    Csv,
    /// One `{"tick", "t", "x": [[..]], "v": [[..]]}` object per sample.
    JsonLines,
}

impl Format {
    /// JSON lines for a `.jsonl` file, CSV otherwise.
    pub fn for_path(path: &Path) -> Format {
        match path.extension().and_then(|e| e.to_str()) {
            Some("jsonl") => Format::JsonLines,
            _ => Format::Csv,
        }
    }
}

/// What to run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    pub method: Option<Method>,
    pub dt: Option<f64>,
    pub steps: u64,
    /// Write every `every`-th tick (and tick 0).
    pub every: u64,
    /// The blow-up guard's energy factor ([`Guard::factor`]); 0 checks only for
    /// non-finite states.
    pub guard_factor: f64,
}

/// Why a run stopped early.
#[derive(Clone, Debug, PartialEq)]
pub enum Failure {
    /// The integrator could not take the step.
    Step(StepError),
    /// The step was taken, and the guard called its result a blow-up.
    Blowup(Blowup),
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Failure::Step(e) => write!(f, "failed: {e}"),
            Failure::Blowup(b) => write!(f, "blew up: {b}"),
        }
    }
}

/// The hard constraints over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DriftSummary {
    pub max: f64,
    pub unprojected: f64,
    pub passes: u64,
    pub cg_iters: u64,
    /// Steps whose projection stopped above its tolerance.
    pub short: u64,
}

/// What a run did.
#[derive(Clone, Debug)]
pub struct Summary {
    pub scene: String,
    pub method: Method,
    pub dt: f64,
    /// Steps taken and kept (a step the guard refused is not counted).
    pub steps: u64,
    /// Time of the last kept state.
    pub t: f64,
    pub deriv_evals: u64,
    pub rejected: u64,
    pub cg_iters: u64,
    /// Newton iterates, line-search backtracks, and steps that ended unconverged (implicit
    /// methods; a marked step is taken, not failed).
    pub newton_iters: u64,
    pub backtracks: u64,
    pub unconverged: u64,
    pub samples: u64,
    pub wall: Duration,
    pub energy_start: f64,
    /// Energy of the last kept state.
    pub energy_end: f64,
    /// Scenes with hard constraints: the largest |C| after any kept step (m), the largest
    /// the integrator left before the projection, and the projection's Newton passes and
    /// CG iterations in all (see `Constraints::stabilize`).
    pub drift: Option<DriftSummary>,
    /// The step that failed or blew up, if one did; the run stops there.
    pub failure: Option<(u64, Failure)>,
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "scene {}: {} at dt = {} s, {} steps to t = {:.6} s",
            self.scene, self.method, self.dt, self.steps, self.t
        )?;
        writeln!(
            f,
            "derivative evaluations {}, rejected substeps {}, CG iterations {}",
            self.deriv_evals, self.rejected, self.cg_iters
        )?;
        if self.method.is_implicit() {
            writeln!(
                f,
                "Newton iterates {} ({:.1} per step), line-search backtracks {}, \
                 steps marked unconverged {}",
                self.newton_iters,
                self.newton_iters as f64 / self.steps.max(1) as f64,
                self.backtracks,
                self.unconverged
            )?;
        }
        writeln!(
            f,
            "wall time {:.3} ms ({:.3} us per step), {} samples written",
            self.wall.as_secs_f64() * 1e3,
            self.wall.as_secs_f64() * 1e6 / self.steps.max(1) as f64,
            self.samples
        )?;
        write!(
            f,
            "energy {:.9e} J at start, {:.9e} J at end",
            self.energy_start, self.energy_end
        )?;
        if let Some(d) = &self.drift {
            write!(
                f,
                "\nconstraints: largest |C| {:.3e} m after the steps ({:.3e} m before their \
                 projection), projection passes {}, projection CG iterations {}, steps it \
                 left short {}",
                d.max, d.unprojected, d.passes, d.cg_iters, d.short
            )?;
        }
        if let Some((tick, e)) = &self.failure {
            write!(f, "\nstep {tick} {e}; stopped before writing it")?;
        }
        Ok(())
    }
}

/// Steps `scene` under a blow-up guard and writes samples to `out`. Timing covers the
/// stepping only. A failed step or a blow-up ends the run (see [`Summary::failure`]); the
/// state it produced is not written, and `t` and `energy_end` are the last kept state's.
pub fn simulate(
    scene: &Scene,
    opts: &RunOptions,
    out: &mut dyn Write,
    format: Format,
) -> io::Result<Summary> {
    let mut sim = scene.build_with(opts.method, opts.dt);
    let mut guard = Guard::new(&sim, opts.guard_factor);
    let every = opts.every.max(1);
    let mut summary = Summary {
        scene: scene.name.clone(),
        method: sim.method(),
        dt: sim.dt(),
        steps: 0,
        t: 0.0,
        deriv_evals: 0,
        rejected: 0,
        cg_iters: 0,
        newton_iters: 0,
        backtracks: 0,
        unconverged: 0,
        samples: 0,
        wall: Duration::ZERO,
        energy_start: sim.energy().total,
        energy_end: 0.0,
        drift: None,
        failure: None,
    };
    let constrained = !sim.system.constraints().is_empty();
    let mut drift = DriftSummary::default();
    let mut kept = (sim.time(), summary.energy_start);
    if format == Format::Csv {
        writeln!(out, "tick,t,particle,x,y,z,vx,vy,vz")?;
    }
    write_sample(out, format, sim.tick(), sim.time(), sim.x(), sim.v())?;
    summary.samples += 1;
    for _ in 0..opts.steps {
        let started = Instant::now();
        let result = sim.step();
        summary.wall += started.elapsed();
        match result {
            Ok(report) => {
                summary.deriv_evals += report.deriv_evals as u64;
                summary.rejected += report.rejected as u64;
                summary.cg_iters += report.cg_iters as u64;
                summary.newton_iters += u64::from(report.newton_iters);
                summary.backtracks += u64::from(report.line_search_backtracks);
                summary.unconverged += u64::from(!report.converged);
            }
            Err(e) => {
                summary.failure = Some((sim.tick() + 1, Failure::Step(e)));
                break;
            }
        }
        if let Err(b) = guard.check(&sim, sim.dt()) {
            summary.failure = Some((sim.tick(), Failure::Blowup(b)));
            break;
        }
        let d = sim.last_report().drift;
        drift.max = drift.max.max(d.max);
        drift.unprojected = drift.unprojected.max(d.unprojected);
        drift.passes += u64::from(d.passes);
        drift.cg_iters += u64::from(d.cg_iters);
        drift.short += u64::from(d.short);
        summary.steps += 1;
        kept = (sim.time(), sim.energy().total);
        if sim.tick() % every == 0 {
            write_sample(out, format, sim.tick(), sim.time(), sim.x(), sim.v())?;
            summary.samples += 1;
        }
    }
    (summary.t, summary.energy_end) = kept;
    summary.drift = constrained.then_some(drift);
    out.flush()?;
    Ok(summary)
}

fn write_sample(
    out: &mut dyn Write,
    format: Format,
    tick: u64,
    t: f64,
    x: &[crate::sim::Vec3],
    v: &[crate::sim::Vec3],
) -> io::Result<()> {
    match format {
        Format::Csv => {
            for (i, (x, v)) in x.iter().zip(v).enumerate() {
                writeln!(
                    out,
                    "{tick},{t},{i},{},{},{},{},{},{}",
                    x.x, x.y, x.z, v.x, v.y, v.z
                )?;
            }
        }
        Format::JsonLines => {
            let xs: Vec<[f64; 3]> = x.iter().map(|p| [p.x, p.y, p.z]).collect();
            let vs: Vec<[f64; 3]> = v.iter().map(|p| [p.x, p.y, p.z]).collect();
            let line = serde_json::json!({ "tick": tick, "t": t, "x": xs, "v": vs });
            writeln!(out, "{line}")?;
        }
    }
    Ok(())
}
