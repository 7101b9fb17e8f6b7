//! Why a client request failed, and the exit status the CLI gives each reason.

use crate::daemon::bus::{without_source_locations, BusError};
use crate::protocol::{self, ProtocolError};
use std::time::Duration;

/// Why a client request did not produce what was asked.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The daemon answered with an error (a `reply_err` carrying an [`protocol::Error`]).
    #[error("{0}")]
    Rejected(protocol::Error),

    #[error(transparent)]
    Bus(#[from] BusError),

    #[error("invalid key: {0}")]
    Key(#[from] ProtocolError),

    #[error("no daemon found at {place}: {message}")]
    Unreachable { place: String, message: String },

    #[error("no daemon found at {place} (nothing answered {key})")]
    NoDaemon { place: String, key: String },

    #[error("several simulations answer at {place}: {}; choose one with --sim", names.join(", "))]
    Ambiguous { place: String, names: Vec<String> },

    #[error("nothing answered {key} at {place}: is a daemon simulating '{sim}' running?")]
    NoReply {
        key: String,
        sim: String,
        place: String,
    },

    #[error(
        "no reply on {key} within {} s; the command may still take effect (--timeout gives more time)",
        .timeout.as_secs_f64()
    )]
    Timeout { key: String, timeout: Duration },

    #[error("undecodable reply on {key}: {message}")]
    Decode { key: String, message: String },

    #[error("zenoh: {0}")]
    Zenoh(String),
}

impl ClientError {
    /// The CLI's exit status: 2 when the daemon rejected the request, 1 for everything else
    /// (no session, no daemon, no reply).
    pub fn exit_code(&self) -> i32 {
        match self {
            ClientError::Rejected(_) => 2,
            _ => 1,
        }
    }
}

pub(super) fn zenoh_error(e: impl std::fmt::Display) -> ClientError {
    ClientError::Zenoh(without_source_locations(&e.to_string()))
}
