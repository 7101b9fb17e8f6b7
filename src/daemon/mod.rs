//! The daemon layer: owns time and the bus, turns messages into commands and states into messages.
//!
//! - `intake`: commands in, decoded in the bus's callbacks, coalesced, shed, refused within bounds.
//! - `stepper`: the stepping thread, which alone touches the simulation.
//! - `publish`: states, stats and events out, encoded off the stepping thread.
//! - `node`: the daemon on the bus (every key it declares), its claim to its name, its handle.
//! - `bus`: Zenoh configurations and sessions, shared with the client.
//! - `error`: why a daemon could not start or stop.
//! - `clock`: pacing and the real-time-factor meter; `record`: recordings for replay;
//!   `config`: the daemon's settings file.

pub mod bus;
pub mod clock;
pub mod config;
mod error;
pub mod intake;
pub mod node;
pub mod publish;
pub mod record;
pub mod stepper;

pub use error::DaemonError;
pub use node::name::Ended;
pub use node::{Daemon, DaemonConfig, DaemonHandle};
