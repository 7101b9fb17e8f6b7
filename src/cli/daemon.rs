//! `particled run` (the daemon, serving a scene over Zenoh until a signal stops it) and
//! `particled replay` (re-running what it recorded).

use super::shutdown_signal;
use anyhow::{bail, Context, Result};
use particled::client::DEFAULT_ENDPOINT;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct RunArgs {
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
    /// Record every applied command, and the state every --record-every ticks, to an
    /// MCAP file that `particled replay` checks bit for bit.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// With --record: write the state every K ticks.
    #[arg(
        long,
        value_name = "K",
        default_value_t = 1,
        requires = "record",
        allow_negative_numbers = true
    )]
    record_every: u64,
}

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// A recording made with `particled run --record`.
    file: PathBuf,
    /// Replay a recording that lost states (never one that lost commands), checking the
    /// states it has.
    #[arg(long)]
    allow_lost_states: bool,
}

/// Re-runs a recording and checks its states bit for bit; exit status 1 on a mismatch.
pub fn replay(args: ReplayArgs) -> Result<()> {
    let report = particled::replay::replay_with(
        &args.file,
        particled::replay::ReplayOptions {
            allow_lost_states: args.allow_lost_states,
        },
    )
    .with_context(|| format!("cannot replay {}", args.file.display()))?;
    println!("{report}");
    if !report.matched() {
        std::process::exit(1);
    }
    Ok(())
}

/// Runs the daemon until SIGINT or SIGTERM.
pub fn run(args: RunArgs) -> Result<()> {
    use particled::daemon::bus::{zenoh_config, BusOptions};
    use particled::daemon::config::{Settings, DEFAULT_PATH};
    use particled::daemon::{Daemon, DaemonConfig, Ended};
    let settings = match &args.config {
        Some(path) => Settings::load(path)?,
        None if std::path::Path::new(DEFAULT_PATH).exists() => {
            Settings::load(std::path::Path::new(DEFAULT_PATH))?
        }
        None => Settings::default(),
    };
    let scene_path = args.scene.clone().unwrap_or_else(|| settings.scene.clone());
    let scene_file = scene_path.display().to_string();
    let scene_text = std::fs::read_to_string(&scene_path)
        .with_context(|| format!("{scene_file}: cannot read"))?;
    let scene = particled::sim::Scene::parse(&scene_text, &scene_file)?;
    if args.record_every == 0 {
        bail!("--record-every must be at least 1");
    }
    let recorder = match &args.record {
        Some(path) => Some(
            particled::daemon::record::Recorder::start(
                path,
                &scene_text,
                &scene_file,
                args.record_every,
            )
            .with_context(|| format!("cannot record to {}", path.display()))?,
        ),
        None => None,
    };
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
        let mut daemon = Daemon::spawn_recording(
            DaemonConfig {
                settings,
                scene,
                name: args.name,
                zenoh,
                paused: args.paused,
            },
            recorder,
        )
        .await?;
        println!(
            "particled: simulating '{}' on {}/** (Ctrl-C to stop)",
            daemon.name(),
            daemon.keys().root()
        );
        let ended = tokio::select! {
            _ = shutdown_signal() => None,
            ended = daemon.ended() => Some(ended),
        };
        tracing::info!("stopping");
        let stopped = daemon.shutdown().await;
        match ended {
            None => stopped.map_err(Into::into),
            Some(Ended::GaveWay { holder }) => Err(anyhow::anyhow!(
                "another daemon (session {holder}) simulates under this name; this one gave way"
            )),
            Some(Ended::Died(reason)) => {
                Err(anyhow::anyhow!("the stepping thread panicked: {reason}"))
            }
        }
    })
}
