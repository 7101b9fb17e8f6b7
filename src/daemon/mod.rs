//! The daemon layer: owns time and the bus, turns messages into commands and states into messages.

pub mod apply;
pub mod bus;
pub mod clock;
pub mod config;
pub mod drags;
mod inlet;
pub mod name;
pub mod node;
pub mod priority;
pub mod protocol;
pub mod rate;
pub mod record;
pub mod rejections;
mod states;
pub mod stepper;
pub mod sync;

pub use name::Ended;
pub use node::{Daemon, DaemonConfig, DaemonError, DaemonHandle};
