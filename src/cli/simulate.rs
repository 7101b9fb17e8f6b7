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
    #[arg(long)]
    dt: Option<f64>,
    /// Simulated time in seconds.
    #[arg(long, conflicts_with = "steps")]
    duration: Option<f64>,
    /// Number of steps.
    #[arg(long)]
    steps: Option<u64>,
    /// Write every K-th step (and the start).
    #[arg(long, default_value_t = 1)]
    every: u64,
    /// Output file: CSV, or JSON lines when it ends in .jsonl.
    #[arg(long)]
    out: PathBuf,
    /// The blow-up guard's energy factor, as the daemon's `guard.energy_factor`: a run
    /// stops (exit status 1) when its energy passes the reference plus the external work by
    /// more than this many times the scene's energy scale; 0 checks only for non-finite
    /// states.
    #[arg(long, value_name = "F", default_value_t = particled::daemon::config::Guard::default().energy_factor)]
    guard_factor: f64,
}

/// Runs the scene and writes its trajectory; exit status 1 when the guard stops the run.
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
    let summary = headless::simulate(&scene, &opts, &mut out, Format::for_path(&args.out))
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("{summary}");
    if summary.failure.is_some() {
        std::process::exit(1);
    }
    Ok(())
}
