//! The client verbs (`info`, `watch`, `force`, `param`, `ctl`): each connects to a running
//! daemon, does its one thing, and exits with its status (0; 1 for no session, no daemon
//! or no reply; 2 for a rejected command).

pub mod ctl;
pub mod force;
pub mod info;
pub mod param;
pub mod watch;

use anyhow::{Context, Result};
use particled::client::{Client, ClientError, ConnectArgs};
use std::io::Write;
use std::time::Duration;

/// The after-help of the verbs that send commands: how they are acknowledged.
pub const ACKNOWLEDGED: &str = "\
Every command is sent as an acknowledged query: the daemon replies once the command has taken
effect at a step boundary, and the tick is printed (`applied at tick 1234 (t = 1.234 s)`).
A rejected command prints `error: <code>: <message>` and exits with status 2; no session, no
daemon or no reply exits with status 1.";

/// The after-help of the force verbs that can tag a force with a client name.
pub const CLIENT_TAG: &str = "\
Forces are not tagged by default, so they stay until cleared. `--client C` ties the force to
this command's own liveliness token `P/clients/C`, which vanishes when the command exits: the
daemon then releases the force at once. Add `--hold` to keep the command (and the force) until
Ctrl-C.";

/// What a client verb does once connected.
pub enum Verb {
    Info,
    Watch {
        stream: watch::Stream,
        count: Option<u64>,
        seconds: Option<Duration>,
        json: bool,
    },
    Force(force::ForceOp),
    Param(param::ParamOp),
    Ctl(ctl::CtlOp),
}

/// Connects, runs `verb`, closes the session, and exits with the verb's status.
pub fn run(conn: ConnectArgs, verb: Verb) -> Result<()> {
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
            Verb::Info => info::info(&client).await,
            Verb::Watch {
                stream,
                count,
                seconds,
                json,
            } => watch::watch(&client, stream, count, seconds, json).await,
            Verb::Force(op) => force::force(&client, op).await,
            Verb::Param(op) => param::param(&client, op).await,
            Verb::Ctl(op) => ctl::ctl(&client, op).await,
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
pub fn emit(text: &str) -> bool {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{text}").and_then(|_| out.flush()).is_ok()
}
