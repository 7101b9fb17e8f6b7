//! The `particled` command line: run the daemon, run scenes headless, talk to a daemon.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use particled::headless::{self, Format, RunOptions};
use particled::sim::Method;
use std::io::BufWriter;
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "particled", version, about = "Particle-dynamics simulation service")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scene headless and write its trajectory.
    Simulate(SimulateArgs),
}

#[derive(clap::Args)]
struct SimulateArgs {
    /// Scene file (TOML).
    #[arg(long)]
    scene: PathBuf,
    /// Integrator (euler, symplectic_euler, midpoint, rk4, dopri5, implicit_euler);
    /// the scene's when absent.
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
}

fn simulate(args: SimulateArgs) -> Result<()> {
    let scene = headless::load_scene(&args.scene)?;
    if let Some(dt) = args.dt {
        if !(dt > 0.0 && dt <= particled::sim::simulation::MAX_DT) {
            bail!("--dt must be in (0, {}] s, got {dt}", particled::sim::simulation::MAX_DT);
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
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut out = BufWriter::new(file);
    let opts = RunOptions {
        method: args.integrator,
        dt: args.dt,
        steps,
        every: args.every,
    };
    let summary = headless::simulate(&scene, &opts, &mut out, Format::for_path(&args.out))
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("{summary}");
    if summary.failure.is_some() {
        std::process::exit(1);
    }
    Ok(())
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Simulate(args) => simulate(args),
    }
}
