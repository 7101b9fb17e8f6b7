//! The `particled` command line: run the daemon, run scenes headless, talk to a daemon.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use particled::headless::{self, Format, RunOptions};
use particled::sim::Method;
use std::io::BufWriter;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "particled",
    version,
    about = "Particle-dynamics simulation service"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the daemon: step a scene at a fixed rate and serve it over Zenoh.
    Run(RunArgs),
    /// Run a scene headless and write its trajectory.
    Simulate(SimulateArgs),
}

#[derive(clap::Args)]
struct RunArgs {
    /// Scene file (TOML); the settings' `scene` when absent.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Daemon settings (TOML); config/particled.toml when it exists, else the defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The <sim> key segment; the scene's name when absent.
    #[arg(long)]
    name: Option<String>,
    /// Zenoh configuration (JSON5, see config/zenoh/); a loopback peer on
    /// tcp/127.0.0.1:7447 when absent.
    #[arg(long, value_name = "FILE.json5")]
    zenoh: Option<PathBuf>,
    /// Endpoint to listen on (repeatable); replaces the Zenoh file's.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Endpoint to connect to (repeatable), e.g. a router's; replaces the Zenoh file's.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Start paused; `particled ctl resume` (or step) starts it.
    #[arg(long)]
    paused: bool,
}

/// The endpoint the daemon listens on, and clients connect to, by default.
const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

fn run(args: RunArgs) -> Result<()> {
    use particled::daemon::bus::{zenoh_config, BusOptions};
    use particled::daemon::config::{Settings, DEFAULT_PATH};
    use particled::daemon::{Daemon, DaemonConfig};
    let settings = match &args.config {
        Some(path) => Settings::load(path)?,
        None if std::path::Path::new(DEFAULT_PATH).exists() => {
            Settings::load(std::path::Path::new(DEFAULT_PATH))?
        }
        None => Settings::default(),
    };
    let scene_path = args.scene.clone().unwrap_or_else(|| settings.scene.clone());
    let scene = headless::load_scene(&scene_path)?;
    let mut options = BusOptions {
        config_file: args.zenoh.clone(),
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        ..BusOptions::default()
    };
    if args.zenoh.is_none() {
        // No file: a peer on loopback that clients on this machine reach directly.
        if options.listen.is_empty() {
            options.listen = vec![DEFAULT_ENDPOINT.to_string()];
        }
        options.multicast_scouting = Some(false);
    }
    let zenoh = zenoh_config(&options)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(async move {
        let daemon = Daemon::spawn(DaemonConfig {
            settings,
            scene,
            name: args.name,
            zenoh,
            paused: args.paused,
        })
        .await?;
        println!(
            "particled: simulating '{}' on {}/** (Ctrl-C to stop)",
            daemon.name(),
            daemon.keys().root()
        );
        shutdown_signal().await;
        tracing::info!("stopping");
        daemon.shutdown().await?;
        Ok(())
    })
}

/// Resolves on SIGINT or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("a SIGTERM handler");
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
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
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Run(args) => run(args),
        Command::Simulate(args) => simulate(args),
    }
}
