//! The `particled` command line: run the daemon, run scenes headless, talk to a daemon.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use particled::client::{
    outcome_line, parse_assignment, parse_seconds, parse_vec3, value_text, Client, ClientError,
    ConnectArgs, DEFAULT_ENDPOINT,
};
use particled::daemon::protocol::{
    self, ControlCmd, Event, ForceCmd, ParamCmd, State, Stats, Vec3, WireValue,
};
use particled::headless::{self, Format, RunOptions};
use particled::sim::Method;
use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::Duration;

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
    /// Measure every integrator's error against its cost and write the report.
    Bench(BenchArgs),
    /// Re-run a recording (particled run --record) and check its states bit for bit.
    Replay(ReplayArgs),
    /// Show what a running daemon simulates: integrator, keys, and every parameter.
    Info(InfoArgs),
    /// Print a daemon's state, stats or events as they are published, one line each.
    Watch(WatchArgs),
    /// Apply, move or clear user forces on a running daemon.
    Force(ForceArgs),
    /// Set or read a running daemon's parameters.
    Param(ParamArgs),
    /// Run control: pause, resume, reset, step, run until a time.
    Ctl(CtlArgs),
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
    /// Record every applied command, and the state every --record-every ticks, to an
    /// MCAP file that `particled replay` checks bit for bit.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// With --record: write the state every K ticks.
    #[arg(long, value_name = "K", default_value_t = 1, requires = "record")]
    record_every: u64,
}

#[derive(clap::Args)]
struct ReplayArgs {
    /// A recording made with `particled run --record`.
    file: PathBuf,
    /// Replay a recording that lost states (never one that lost commands), checking the
    /// states it has.
    #[arg(long)]
    allow_lost_states: bool,
}

/// Re-runs a recording and checks its states bit for bit; exit status 1 on a mismatch.
fn replay(args: ReplayArgs) -> Result<()> {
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
        let daemon = Daemon::spawn_recording(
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
    /// Integrator (euler, symplectic_euler, midpoint, rk4, dopri5, implicit_euler,
    /// bdf2); the scene's when absent.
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
    if !(args.guard_factor.is_finite() && args.guard_factor >= 0.0) {
        bail!(
            "--guard-factor must be a non-negative number, got {}",
            args.guard_factor
        );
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

#[derive(clap::Args)]
struct BenchArgs {
    /// Output folder.
    #[arg(long, default_value = "report")]
    out: PathBuf,
    /// Fewer, coarser points (a smoke run of under a minute).
    #[arg(long)]
    quick: bool,
    /// Timed runs per point after the warm-up (their median is reported).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    repeats: u64,
    /// Only these scenes, comma-separated (oscillator, particle_on_line, chain_1e4,
    /// chain_1e6, cloth, bouncing).
    #[arg(long, value_delimiter = ',')]
    scenes: Option<Vec<String>>,
}

fn bench(args: BenchArgs) -> Result<()> {
    let command_line = std::env::args()
        .enumerate()
        .map(|(i, a)| if i == 0 { "particled".to_string() } else { a })
        .collect::<Vec<_>>()
        .join(" ");
    let opts = particled::bench::Options {
        out: args.out,
        quick: args.quick,
        repeats: args.repeats as usize,
        scenes: args.scenes,
        command_line,
    };
    let files = particled::bench::run(&opts)?;
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    // The client verbs report their own errors; Zenoh's connection warnings would repeat them.
    let default_filter = match cli.command {
        Command::Run(_) | Command::Simulate(_) | Command::Bench(_) => "info,zenoh=warn",
        _ => "warn,zenoh=error",
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter)),
        )
        .with_writer(std::io::stderr)
        .init();
    match cli.command {
        Command::Run(args) => run(args),
        Command::Replay(args) => replay(args),
        Command::Simulate(args) => simulate(args),
        Command::Bench(args) => bench(args),
        Command::Info(args) => client_verb(args.conn, Verb::Info),
        Command::Watch(args) => client_verb(
            args.conn,
            Verb::Watch {
                stream: args.stream,
                count: args.count,
                seconds: args.seconds,
                json: args.json,
            },
        ),
        Command::Force(args) => client_verb(args.conn, Verb::Force(args.op)),
        Command::Param(args) => {
            if let ParamOp::Set { values } = &args.op {
                check_distinct(values);
            }
            client_verb(args.conn, Verb::Param(args.op))
        }
        Command::Ctl(args) => client_verb(args.conn, Verb::Ctl(args.op)),
    }
}

// ---------------------------------------------------------------------------------------------
// Client verbs: info, watch, force, param, ctl
// ---------------------------------------------------------------------------------------------

const ACKNOWLEDGED: &str = "\
Every command is sent as an acknowledged query: the daemon replies once the command has taken
effect at a step boundary, and the tick is printed (`applied at tick 1234 (t = 1.234 s)`).
A rejected command prints `error: <code>: <message>` and exits with status 2; no session, no
daemon or no reply exits with status 1.";

const CLIENT_TAG: &str = "\
Forces are not tagged by default, so they stay until cleared. `--client C` ties the force to
this command's own liveliness token `P/clients/C`, which vanishes when the command exits: the
daemon then releases the force at once. Add `--hold` to keep the command (and the force) until
Ctrl-C.";

#[derive(clap::Args)]
struct InfoArgs {
    #[command(flatten)]
    conn: ConnectArgs,
}

#[derive(clap::Args)]
#[command(
    after_help = "Stops after --count messages, after --seconds, or at Ctrl-C. \
State is published only when it changes, so a paused daemon sends none."
)]
struct WatchArgs {
    /// What to print: state (tick, t, positions), stats (rtf, step and lateness times,
    /// missed steps, energy, CG) or events (tick, kind, key, reason, command).
    #[arg(value_enum, default_value_t = Stream::State)]
    stream: Stream,
    /// Stop after N messages.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    count: Option<u64>,
    /// Stop after S seconds.
    #[arg(long, value_name = "S", value_parser = parse_seconds)]
    seconds: Option<Duration>,
    /// Print each message as one JSON object per line.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    conn: ConnectArgs,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Stream {
    State,
    Stats,
    Events,
}

#[derive(clap::Args)]
#[command(after_help = format!("{ACKNOWLEDGED}\n\n{CLIENT_TAG}"))]
struct ForceArgs {
    #[command(subcommand)]
    op: ForceOp,
    #[command(flatten)]
    conn: ConnectArgs,
}

#[derive(Subcommand)]
enum ForceOp {
    /// A constant force on each listed particle, every step until cleared or replaced (the
    /// same --id replaces it).
    #[command(after_help = CLIENT_TAG)]
    Set {
        /// The force's id.
        #[arg(long)]
        id: String,
        /// Particle indices (0-based, scene order), comma-separated.
        #[arg(long, value_name = "P,P,...", value_delimiter = ',', required = true)]
        particles: Vec<u32>,
        /// The force on each particle, in newtons.
        #[arg(long, value_name = "FX,FY,FZ", value_parser = parse_vec3, allow_hyphen_values = true)]
        force: Vec3,
        #[command(flatten)]
        tag: ClientTag,
    },
    /// A mouse spring pulling a particle toward a target: f = -m (k (x - target) + 2 zeta
    /// sqrt(k) v); re-sending the same --id moves the target.
    #[command(after_help = CLIENT_TAG)]
    Drag {
        /// The force's id.
        #[arg(long)]
        id: String,
        /// The particle index.
        #[arg(long, value_name = "P")]
        particle: u32,
        /// The point the spring pulls toward.
        #[arg(long, value_name = "X,Y,Z", value_parser = parse_vec3, allow_hyphen_values = true)]
        target: Vec3,
        /// Stiffness per unit mass k, in 1/s^2.
        #[arg(long, value_name = "K")]
        stiffness: f64,
        /// Damping ratio zeta (1 is critical).
        #[arg(long, value_name = "Z", default_value_t = 1.0)]
        damping_ratio: f64,
        #[command(flatten)]
        tag: ClientTag,
    },
    /// A force on each listed particle for exactly one step.
    Impulse {
        /// Particle indices, comma-separated.
        #[arg(long, value_name = "P,P,...", value_delimiter = ',', required = true)]
        particles: Vec<u32>,
        /// The force on each particle, in newtons.
        #[arg(long, value_name = "FX,FY,FZ", value_parser = parse_vec3, allow_hyphen_values = true)]
        force: Vec3,
    },
    /// Remove one force by --id, or every client force.
    Clear {
        /// The force to remove; every client force when absent.
        #[arg(long)]
        id: Option<String>,
    },
}

#[derive(clap::Args)]
struct ClientTag {
    /// Tag the force with client name C. This command holds the liveliness token
    /// P/clients/C, which vanishes when it exits, so the daemon releases the force at once
    /// unless --hold keeps the command running. Untagged by default.
    #[arg(long, value_name = "C")]
    client: Option<String>,
    /// With --client: keep running, and the force on, until Ctrl-C.
    #[arg(long, requires = "client")]
    hold: bool,
}

#[derive(clap::Args)]
#[command(after_help = ACKNOWLEDGED)]
struct ParamArgs {
    #[command(subcommand)]
    op: ParamOp,
    #[command(flatten)]
    conn: ConnectArgs,
}

#[derive(Subcommand)]
enum ParamOp {
    /// Set parameters, all together at one step boundary, or none if one is rejected.
    ///
    /// VALUE is read as: true/false a bool; an integer an int; a number a float; [x,y,z] or
    /// x,y,z a vector; anything else a string.
    Set {
        #[arg(value_name = "NAME=VALUE", required = true, value_parser = parse_assignment)]
        values: Vec<(String, WireValue)>,
    },
    /// Print current values as NAME = VALUE: the named parameters, or every one.
    Get { names: Vec<String> },
}

#[derive(clap::Args)]
#[command(after_help = ACKNOWLEDGED)]
struct CtlArgs {
    #[command(subcommand)]
    op: CtlOp,
    #[command(flatten)]
    conn: ConnectArgs,
}

#[derive(Subcommand)]
enum CtlOp {
    /// Stop stepping.
    Pause,
    /// Start stepping again.
    Resume,
    /// Back to the scene's t = 0.
    Reset,
    /// Run N steps (only while paused); replies after they ran, with the final tick.
    Step {
        #[arg(default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
        n: u64,
    },
    /// Run, then pause at the first tick with time >= T (seconds); replies when reached.
    RunUntil {
        #[arg(value_name = "T", allow_hyphen_values = true)]
        t: f64,
    },
}

/// What a client verb does once connected.
enum Verb {
    Info,
    Watch {
        stream: Stream,
        count: Option<u64>,
        seconds: Option<Duration>,
        json: bool,
    },
    Force(ForceOp),
    Param(ParamOp),
    Ctl(CtlOp),
}

/// Rejects `param set a=1 a=2` as a usage error (status 2), before connecting.
fn check_distinct(values: &[(String, WireValue)]) {
    let mut seen = std::collections::BTreeSet::new();
    for (name, _) in values {
        if !seen.insert(name) {
            eprintln!("error: parameter '{name}' is given twice");
            std::process::exit(2);
        }
    }
}

/// Connects, runs `verb`, closes the session, and exits with the verb's status.
fn client_verb(conn: ConnectArgs, verb: Verb) -> Result<()> {
    // Zenoh panics inside a current-thread runtime.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let status = runtime.block_on(async move {
        let client = match Client::connect(&conn).await {
            Ok(client) => client,
            Err(e) => return report(&e),
        };
        let outcome = match verb {
            Verb::Info => info(&client).await,
            Verb::Watch {
                stream,
                count,
                seconds,
                json,
            } => watch(&client, stream, count, seconds, json).await,
            Verb::Force(op) => force(&client, op).await,
            Verb::Param(op) => param(&client, op).await,
            Verb::Ctl(op) => ctl(&client, op).await,
        };
        let closed = client.close().await;
        match outcome.and(closed) {
            Ok(()) => 0,
            Err(e) => report(&e),
        }
    });
    drop(runtime);
    if status != 0 {
        std::process::exit(status);
    }
    Ok(())
}

/// Prints `error: ...` (for a rejection, `error: <code>: <message>`) and returns the status.
fn report(e: &ClientError) -> i32 {
    eprintln!("error: {e}");
    e.exit_code()
}

/// Prints `text` to stdout; false when stdout is gone (a closed pipe).
fn emit(text: &str) -> bool {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{text}").and_then(|_| out.flush()).is_ok()
}

async fn info(client: &Client) -> Result<(), ClientError> {
    let info = client.info().await?;
    if info.protocol != protocol::PROTOCOL_VERSION {
        eprintln!(
            "warning: the daemon speaks protocol {}, this client {}",
            info.protocol,
            protocol::PROTOCOL_VERSION
        );
    }
    emit(particled::client::info_text(&info).trim_end());
    Ok(())
}

async fn watch(
    client: &Client,
    stream: Stream,
    count: Option<u64>,
    seconds: Option<Duration>,
    json: bool,
) -> Result<(), ClientError> {
    let key = match stream {
        Stream::State => client.keys().state(),
        Stream::Stats => client.keys().stats(),
        Stream::Events => client.keys().events(),
    }
    .to_string();
    let subscriber = client.subscribe(&key).await?;
    let deadline = seconds.map(|s| tokio::time::Instant::now() + s);
    let mut stop = std::pin::pin!(shutdown_signal());
    let mut printed = 0;
    while count.is_none_or(|n| printed < n) {
        let expired = async {
            match deadline {
                Some(at) => tokio::time::sleep_until(at).await,
                None => std::future::pending().await,
            }
        };
        let sample = tokio::select! {
            sample = subscriber.recv_async() => match sample {
                Ok(sample) => sample,
                Err(_) => break,
            },
            _ = expired => break,
            _ = &mut stop => break,
        };
        let payload = sample.payload().to_bytes();
        let line = match stream {
            Stream::State => message_line::<State>(&payload, json, particled::client::state_line),
            Stream::Stats => message_line::<Stats>(&payload, json, particled::client::stats_line),
            Stream::Events => message_line::<Event>(&payload, json, particled::client::event_line),
        };
        match line {
            Ok(line) => {
                if !emit(&line) {
                    break;
                }
                printed += 1;
            }
            Err(e) => eprintln!("warning: ignoring a message on {key}: {e}"),
        }
    }
    Ok(())
}

/// One message as a line of text, or as JSON.
fn message_line<T: protocol::Message>(
    payload: &[u8],
    json: bool,
    text: fn(&T) -> String,
) -> Result<String, String> {
    let message: T = protocol::decode(payload).map_err(|e| e.to_string())?;
    if json {
        serde_json::to_string(&message).map_err(|e| e.to_string())
    } else {
        Ok(text(&message))
    }
}

async fn force(client: &Client, op: ForceOp) -> Result<(), ClientError> {
    let (cmd, tag) = match op {
        ForceOp::Set {
            id,
            particles,
            force,
            tag,
        } => (
            ForceCmd::Set {
                id,
                particles,
                force,
                client: tag.client.clone(),
            },
            Some(tag),
        ),
        ForceOp::Drag {
            id,
            particle,
            target,
            stiffness,
            damping_ratio,
            tag,
        } => (
            ForceCmd::Drag {
                id,
                particle,
                target,
                stiffness,
                damping_ratio,
                client: tag.client.clone(),
            },
            Some(tag),
        ),
        ForceOp::Impulse { particles, force } => (ForceCmd::Impulse { particles, force }, None),
        ForceOp::Clear { id } => (ForceCmd::Clear { id }, None),
    };
    // The token goes first, so that it exists when the force arrives.
    let token = match tag.as_ref().and_then(|t| t.client.as_deref()) {
        Some(name) => Some(client.declare_client(name).await?),
        None => None,
    };
    let event = client.force(&cmd).await?;
    emit(&outcome_line(&event));
    if let (Some(tag), Some(name)) = (&tag, cmd.client()) {
        if tag.hold {
            eprintln!("holding the force as client '{name}'; Ctrl-C releases it");
            shutdown_signal().await;
        } else {
            eprintln!(
                "note: the force is released now that client '{name}' exits (--hold keeps it)"
            );
        }
    }
    drop(token);
    Ok(())
}

async fn param(client: &Client, op: ParamOp) -> Result<(), ClientError> {
    match op {
        ParamOp::Set { values } => {
            let values: BTreeMap<String, WireValue> = values.into_iter().collect();
            let event = client.param(&ParamCmd::Set { values }).await?;
            emit(&outcome_line(&event));
        }
        ParamOp::Get { names } => {
            let names = (!names.is_empty()).then_some(names);
            let values = client.param_get(names.as_deref()).await?;
            let width = values.keys().map(|n| n.len()).max().unwrap_or(0);
            for (name, value) in &values {
                if !emit(&format!("{name:<width$} = {}", value_text(value))) {
                    break;
                }
            }
        }
    }
    Ok(())
}

async fn ctl(client: &Client, op: CtlOp) -> Result<(), ClientError> {
    let cmd = match op {
        CtlOp::Pause => ControlCmd::Pause {},
        CtlOp::Resume => ControlCmd::Resume {},
        CtlOp::Reset => ControlCmd::Reset {},
        CtlOp::Step { n } => ControlCmd::Step { n },
        CtlOp::RunUntil { t } => ControlCmd::RunUntil { t },
    };
    let event = client.control(&cmd).await?;
    emit(&outcome_line(&event));
    Ok(())
}
