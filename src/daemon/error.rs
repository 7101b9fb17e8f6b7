//! Why a daemon could not start or stop cleanly: the one error its node, its name claim and
//! its publishers return.

use crate::daemon::clock::ClockError;
use crate::protocol::ProtocolError;

/// Why a daemon could not start or stop cleanly.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error("invalid key: {0}")]
    Key(#[from] ProtocolError),
    #[error("cannot pace the scene: {0}")]
    Pacing(#[from] ClockError),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error(transparent)]
    Bus(#[from] crate::daemon::bus::BusError),
    #[error("the stepping thread could not start: {0}")]
    Thread(std::io::Error),
    #[error("the stepping thread panicked")]
    Panicked,
    #[error(
        "another daemon already simulates '{name}': {key} is held (session {holder}); \
         stop it or start this one with another name"
    )]
    NameTaken {
        name: String,
        key: String,
        holder: String,
    },
}

/// A Zenoh error as a [`DaemonError`].
pub(crate) fn zenoh_error(e: impl std::fmt::Display) -> DaemonError {
    DaemonError::Zenoh(crate::daemon::bus::without_source_locations(&e.to_string()))
}
