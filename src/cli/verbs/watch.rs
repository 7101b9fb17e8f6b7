//! `particled watch`: a daemon's state, stats or events, one line (or JSON object) each.

use super::emit;
use crate::cli::shutdown_signal;
use clap::ValueEnum;
use particled::client::{parse_seconds, Client, ClientError, ConnectArgs};
use particled::protocol::{self, Event, State, Stats};
use std::time::Duration;

#[derive(clap::Args)]
#[command(
    after_help = "Stops after --count messages, after --seconds, or at Ctrl-C. \
State is published only when it changes, so a paused daemon sends none."
)]
pub struct WatchArgs {
    /// What to print: state (tick, t, positions), stats (rtf, step and lateness times,
    /// missed steps, energy, CG) or events (tick, kind, key, reason, command).
    #[arg(value_enum, default_value_t = Stream::State)]
    pub stream: Stream,
    /// Stop after N messages.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
    pub count: Option<u64>,
    /// Stop after S seconds.
    #[arg(long, value_name = "S", value_parser = parse_seconds, allow_hyphen_values = true)]
    pub seconds: Option<Duration>,
    /// Print each message as one JSON object per line.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub conn: ConnectArgs,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Stream {
    State,
    Stats,
    Events,
}

/// Prints what `stream` publishes until `count` messages, `seconds`, Ctrl-C or a closed
/// stdout.
pub async fn watch(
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
