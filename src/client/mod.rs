//! A client of a running daemon: the shared connection options, acknowledged commands, and the CLI's output lines.
//!
//! [`ConnectArgs`] is the one set of connection options every client verb of the `particled`
//! binary flattens into its arguments; [`ConnectArgs::zenoh_config`] is the one place they
//! become a `zenoh::Config`. [`Client::connect`] opens the session and finds the simulation
//! (by `get <prefix>/*/info` unless `--sim` names it); its methods send commands as
//! acknowledged queries (PROTOCOL.md: the payload of a `get`), so each returns the [`Event`]
//! saying at which tick the command took effect, or the daemon's [`protocol::Error`].
//!
//! The `*_line` and `*_text` functions format what the verbs print; they are here, not in
//! `main`, so that other programs and the unit tests can use them.
//!
//! Files: `connect` (the connection options), `session` (the [`Client`] and discovery),
//! `error` ([`ClientError`] and its exit statuses), `parse` (command-line values), `text`
//! (what the verbs print).
//!
//! [`Event`]: crate::protocol::Event
//! [`protocol::Error`]: crate::protocol::Error

mod connect;
mod error;
mod parse;
mod session;
mod text;

pub use connect::{ConnectArgs, DEFAULT_ENDPOINT, DEFAULT_PREFIX};
pub use error::ClientError;
pub use parse::{parse_assignment, parse_seconds, parse_value, parse_vec3};
pub use session::{discover, Client};
pub use text::{
    event_line, info_text, kind_name, number_text, outcome_line, param_kind_name, range_text,
    seconds, state_line, stats_line, value_text,
};
