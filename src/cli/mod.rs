//! The `particled` command line's verbs, one module per group: the daemon (`run`,
//! `replay`), `simulate`, `bench`, and the client verbs (`info`, `watch`, `force`, `param`,
//! `ctl`). `main` parses and dispatches; the verbs do the work.

pub mod bench;
pub mod daemon;
pub mod simulate;
pub mod verbs;

use clap::{Parser, Subcommand};
use tracing_subscriber::field::RecordFields;
use tracing_subscriber::fmt::format::{DefaultFields, Writer};
use tracing_subscriber::fmt::FormatFields;

#[derive(Parser)]
#[command(
    name = "particled",
    version,
    about = "Particle-dynamics simulation service"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// On an error, print its backtrace after the one-line message (as PARTICLED_BACKTRACE=1
    /// does; RUST_BACKTRACE does not).
    #[arg(long, global = true)]
    pub backtrace: bool,
}

/// The environment variable that asks for an error's backtrace, as `--backtrace` does.
pub const BACKTRACE_ENV: &str = "PARTICLED_BACKTRACE";

/// Whether an error's backtrace is printed: `--backtrace`, or PARTICLED_BACKTRACE set to
/// anything but empty or 0.
pub fn backtrace_wanted(flag: bool) -> bool {
    flag || std::env::var_os(BACKTRACE_ENV).is_some_and(|v| !v.is_empty() && v != "0")
}

/// The line an error ends the process with: `error: ` and its chain of causes, each after a
/// colon (never the backtrace that anyhow's `Debug` adds).
pub fn error_line(e: &anyhow::Error) -> String {
    format!("error: {e:#}")
}

#[derive(Subcommand)]
pub enum Command {
    /// Run the daemon: step a scene at a fixed rate and serve it over Zenoh.
    Run(daemon::RunArgs),
    /// Run a scene headless and write its trajectory.
    Simulate(simulate::SimulateArgs),
    /// Measure every integrator's error against its cost and write the report.
    Bench(bench::BenchArgs),
    /// Re-run a recording (particled run --record) and check its states bit for bit.
    Replay(daemon::ReplayArgs),
    /// Show what a running daemon simulates: integrator, keys, and every parameter.
    Info(verbs::info::InfoArgs),
    /// Print a daemon's state, stats or events as they are published, one line each.
    Watch(verbs::watch::WatchArgs),
    /// Apply, move or clear user forces on a running daemon.
    Force(verbs::force::ForceArgs),
    /// Set or read a running daemon's parameters.
    Param(verbs::param::ParamArgs),
    /// Run control: pause, resume, reset, step, run until a time.
    Ctl(verbs::ctl::CtlArgs),
}

impl Command {
    /// The log filter when RUST_LOG is unset. The client verbs report their own errors;
    /// Zenoh's connection warnings would repeat them.
    pub fn default_log_filter(&self) -> &'static str {
        match self {
            Command::Run(_) | Command::Simulate(_) | Command::Bench(_) => "info,zenoh=warn",
            _ => "warn,zenoh=error",
        }
    }
}

/// Logs to stderr, as RUST_LOG says, else as `default_filter` does; in colour only when
/// stderr is a terminal and NO_COLOR is unset (a file or a pipe gets plain text), and
/// without the locations in Zenoh's source that Zenoh's errors carry.
pub fn init_logging(default_filter: &str) {
    use std::io::IsTerminal;
    let no_color = std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty());
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter)),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal() && !no_color)
        .fmt_fields(WithoutSourceLocations)
        .init();
}

/// A log line's fields as tracing's default formats them, less the ` at <file>.rs:<line>.`
/// that Zenoh appends to the errors it logs (`Unable to open listener ...`).
struct WithoutSourceLocations;

impl<'w> FormatFields<'w> for WithoutSourceLocations {
    fn format_fields<R: RecordFields>(
        &self,
        mut writer: Writer<'w>,
        fields: R,
    ) -> std::fmt::Result {
        let mut text = String::new();
        DefaultFields::new().format_fields(Writer::new(&mut text), fields)?;
        writer.write_str(&particled::daemon::bus::without_source_locations(&text))
    }
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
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
