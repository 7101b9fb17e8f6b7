//! `particled simulate`: a scene run headless, its trajectory written to a file.

use anyhow::{bail, Context, Result};
use particled::headless::{self, Format, RunOptions};
use particled::sim::Method;
use std::io::BufWriter;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct SimulateArgs {
    /// Scene file (TOML).
    #[arg(long)]
    scene: PathBuf,
    /// Integrator (euler, symplectic_euler, midpoint, rk4, dopri5, dop853,
    /// implicit_euler, bdf2, xpbd); the scene's when absent.
    #[arg(long)]
    integrator: Option<Method>,
    /// Step size in seconds; the scene's when absent.
    #[arg(long, allow_hyphen_values = true)]
    dt: Option<f64>,
    /// Simulated time in seconds.
    #[arg(long, conflicts_with = "steps", allow_hyphen_values = true)]
    duration: Option<f64>,
    /// Number of steps.
    #[arg(long, allow_negative_numbers = true)]
    steps: Option<u64>,
    /// Write every K-th step (and the start).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    every: u64,
    /// Output file: CSV, or JSON lines when it ends in .jsonl.
    #[arg(long)]
    out: PathBuf,
    /// The blow-up guard's energy factor, as the daemon's `guard.energy_factor`: a run
    /// stops (exit status 1) when its energy passes the reference plus the external work by
    /// more than this many times the scene's energy scale; 0 checks only for non-finite
    /// states.
    #[arg(long, value_name = "F", allow_hyphen_values = true, default_value_t = particled::daemon::config::GuardSettings::default().energy_factor)]
    guard_factor: f64,
}

/// Runs the scene and writes its trajectory; an error (exit status 1) when a step fails or
/// the guard stops the run, after the summary of what was written.
pub fn simulate(args: SimulateArgs) -> Result<()> {
    let scene = headless::load_scene(&args.scene)?;
    if let Some(dt) = args.dt {
        if !(dt > 0.0 && dt <= particled::sim::simulation::MAX_DT) {
            bail!(
                "--dt must be in (0, {}] s, got {dt}",
                particled::sim::simulation::MAX_DT
            );
        }
    }
    let dt = args.dt.unwrap_or(scene.dt);
    let steps = match (args.duration, args.steps) {
        (Some(t), None) => {
            if !(t.is_finite() && t >= 0.0) {
                bail!("--duration must be a non-negative number of seconds, got {t}");
            }
            (t / dt).round() as u64
        }
        (None, Some(n)) => n,
        (None, None) => bail!("give --duration T or --steps N"),
        (Some(_), Some(_)) => unreachable!("clap rejects both"),
    };
    if args.every == 0 {
        bail!("--every must be at least 1");
    }
    if !(args.guard_factor.is_finite() && args.guard_factor >= 0.0) {
        bail!(
            "--guard-factor must be a non-negative number, got {}",
            args.guard_factor
        );
    }
    if let Some(warning) = scene.build_with(args.integrator, args.dt).warning() {
        eprintln!("warning: {}: {warning}", scene.name);
    }
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut out = BufWriter::new(file);
    let opts = RunOptions {
        method: args.integrator,
        dt: args.dt,
        steps,
        every: args.every,
        guard_factor: args.guard_factor,
    };
    let mut summary = headless::simulate(&scene, &opts, &mut out, Format::for_path(&args.out))
        .with_context(|| format!("writing {}", args.out.display()))?;
    // The summary of what was kept goes to stdout; why the run stopped is an error.
    let failure = summary.failure.take();
    println!("{summary}");
    if let Some((tick, why)) = failure {
        bail!("step {tick} {why}; stopped before writing it");
    }
    Ok(())
}
