//! Zenoh configurations and sessions for the daemon and its clients, in one place: what the
//! command line says about the network here, the configurations built from it in `config`,
//! sessions and the payload encoding in `session`.

mod config;
#[cfg(test)]
mod secure;
mod session;

use std::path::PathBuf;
use std::str::FromStr;

pub use config::{free_loopback_port, loopback_config, loopback_endpoint, zenoh_config};
pub use session::listen_endpoints;
pub use session::{is_msgpack_or_unset, msgpack, open};

/// Where a session sits in the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// Talks directly to other peers; the default, and what the daemon normally is.
    Peer,
    /// Talks to one router or peer, which routes for it.
    Client,
    /// Routes for others.
    Router,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

impl FromStr for Mode {
    type Err = BusError;

    fn from_str(s: &str) -> Result<Self, BusError> {
        match s {
            "peer" => Ok(Mode::Peer),
            "client" => Ok(Mode::Client),
            "router" => Ok(Mode::Router),
            _ => Err(BusError::Mode(s.to_owned())),
        }
    }
}

/// What the command line says about the network: a JSON5 file, a mode, endpoints.
///
/// [`zenoh_config`] turns it into a `zenoh::Config`. Everything left empty comes from the
/// file, or from Zenoh's defaults (peer mode, multicast scouting) when there is no file. Tests
/// use [`loopback_config`] instead: loopback TCP only, no multicast, so that sessions in one
/// process find each other by explicit `connect` and never see anything else on the machine.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BusOptions {
    /// A Zenoh JSON5 configuration file (see `config/zenoh/`).
    pub config_file: Option<PathBuf>,
    pub mode: Option<Mode>,
    /// Endpoints to listen on (`tcp/127.0.0.1:7447`); replace the file's when not empty.
    pub listen: Vec<String>,
    /// Endpoints to connect to; replace the file's when not empty.
    pub connect: Vec<String>,
    /// Turns multicast scouting on or off, whatever the file says.
    pub multicast_scouting: Option<bool>,
}

/// Why a Zenoh configuration could not be built or a session opened.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("{}: not a usable Zenoh configuration: {message}", path.display())]
    ConfigFile { path: PathBuf, message: String },

    #[error("invalid endpoint `{endpoint}`: {message}")]
    Endpoint { endpoint: String, message: String },

    #[error("invalid Zenoh mode `{0}`, expected peer, client or router")]
    Mode(String),

    #[error("cannot set `{key}` in the Zenoh configuration: {message}")]
    Setting { key: &'static str, message: String },

    #[error("cannot open a Zenoh session: {message}")]
    Open { message: String },

    #[error(
        "cannot listen on {endpoint}: the address is in use, most likely by another particled \
         daemon; stop that one, or listen elsewhere with `--listen tcp/127.0.0.1:<another \
         port>` (and clients' `--connect` to match)"
    )]
    AddressInUse { endpoint: String },
}

/// A Zenoh error's message as users see it: without the ` at /path/to/file.rs:123.` that
/// Zenoh appends to every error it makes (nested ones included), which names a file in
/// Zenoh's source and says nothing to a user.
pub fn without_source_locations(message: &str) -> String {
    const MARK: &str = ".rs:";
    const AT: &str = " at ";
    let mut out = String::with_capacity(message.len());
    let mut rest = message;
    while let Some(i) = rest.find(MARK) {
        let after = i + MARK.len();
        let digits = rest[after..].bytes().take_while(u8::is_ascii_digit).count();
        // The path runs from the last ` at ` to `.rs:`; it may hold blanks, not the
        // punctuation of a message.
        let location = rest[..i].rfind(AT).filter(|&at| {
            let path = &rest[at + AT.len()..i];
            !path.is_empty() && !path.contains(": ") && !path.contains(['\n', '[', ']', '{', '}'])
        });
        match location {
            Some(at) if digits > 0 => {
                out.push_str(rest[..at].trim_end());
                let mut end = after + digits;
                if rest[end..].starts_with('.') {
                    end += 1;
                }
                rest = &rest[end..];
            }
            _ => {
                out.push_str(&rest[..after]);
                rest = &rest[after..];
            }
        }
    }
    out.push_str(rest);
    out.trim_end().to_string()
}

/// Helpers for the bus's tests: the shipped configurations, deadlines, loopback peers.
#[cfg(test)]
mod testing {
    use super::*;
    use std::path::Path;
    use std::time::Duration;

    const TIMEOUT: Duration = Duration::from_secs(10);

    pub(super) fn shipped(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config/zenoh")
            .join(name)
    }

    pub(super) fn json(config: &zenoh::Config, key: &str) -> serde_json::Value {
        let text = config.get_json(key).expect("key exists");
        serde_json::from_str(&text).expect("Zenoh returns JSON")
    }

    /// Runs `f` with a deadline, so that a broken network fails the test instead of hanging.
    pub(super) async fn within<F: std::future::IntoFuture>(what: &str, f: F) -> F::Output {
        match tokio::time::timeout(TIMEOUT, f.into_future()).await {
            Ok(out) => out,
            Err(_) => panic!("timed out: {what}"),
        }
    }

    /// A peer listening on a free loopback port, and the port.
    pub(super) async fn listening_peer() -> (zenoh::Session, u16) {
        let port = free_loopback_port().expect("a free port");
        let session = within("open", open(loopback_config(port, &[]).expect("config")))
            .await
            .expect("open the listening peer");
        (session, port)
    }

    /// A peer connected to `port`. Opening returns once the other side's declarations have
    /// arrived, so what was declared there before is known here.
    pub(super) async fn connected_peer(port: u16) -> zenoh::Session {
        within("open", open(loopback_config(0, &[port]).expect("config")))
            .await
            .expect("open the connected peer")
    }

    /// A listening peer and a peer connected to it, on loopback.
    pub(super) async fn pair() -> (zenoh::Session, zenoh::Session) {
        let (a, port) = listening_peer().await;
        (a, connected_peer(port).await)
    }
}
