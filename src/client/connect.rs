//! The connection options every client verb shares, and the Zenoh configuration they make.

use super::error::ClientError;
use super::parse::parse_seconds;
use crate::daemon::bus::{self, BusOptions, Mode};
use std::path::PathBuf;
use std::time::Duration;

/// The endpoint `particled run` listens on, and clients connect to, by default.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// The default `--prefix`: the first segment(s) of every key.
pub const DEFAULT_PREFIX: &str = "particled";

/// How to reach a daemon: the connection options of every client verb.
///
/// Without `--zenoh`, the session is a Zenoh client of `--connect` (default
/// `tcp/127.0.0.1:7447`, where `particled run` listens), without multicast scouting. With
/// `--zenoh FILE`, the file decides, and `--connect` and `--listen` replace its endpoints.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct ConnectArgs {
    /// Zenoh configuration (JSON5, see config/zenoh/); without it, a Zenoh client of
    /// --connect with multicast scouting off.
    #[arg(long, value_name = "FILE.json5", global = true)]
    pub zenoh: Option<PathBuf>,
    /// Endpoint to connect to (repeatable) [default: tcp/127.0.0.1:7447 without --zenoh].
    #[arg(long, value_name = "ENDPOINT", global = true)]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable); none by default without --zenoh.
    #[arg(long, value_name = "ENDPOINT", global = true)]
    pub listen: Vec<String>,
    /// First segment(s) of every key.
    #[arg(long, default_value = DEFAULT_PREFIX, global = true)]
    pub prefix: String,
    /// The simulation (the <sim> key segment); found with `get <prefix>/*/info` when absent,
    /// which needs exactly one simulation to answer.
    #[arg(long, value_name = "NAME", global = true)]
    pub sim: Option<String>,
    /// How long to wait for each reply, in seconds (`ctl step` and `ctl run-until` reply only
    /// when done: give long runs more).
    #[arg(long, value_name = "SECONDS", default_value = "5", value_parser = parse_seconds, global = true, allow_hyphen_values = true)]
    pub timeout: Duration,
}

impl Default for ConnectArgs {
    fn default() -> Self {
        ConnectArgs {
            zenoh: None,
            connect: Vec::new(),
            listen: Vec::new(),
            prefix: DEFAULT_PREFIX.to_string(),
            sim: None,
            timeout: Duration::from_secs(5),
        }
    }
}

impl ConnectArgs {
    /// The options for [`bus::zenoh_config`]: the defaults above filled in.
    pub fn bus_options(&self) -> BusOptions {
        let mut options = BusOptions {
            config_file: self.zenoh.clone(),
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            ..BusOptions::default()
        };
        if self.zenoh.is_none() {
            // A client of the daemon's peer: it talks to that one session, which routes for
            // it, and opening fails at once when nothing answers there. A peer would also
            // wait to reach every other peer the daemon knows of, such as other clients.
            options.mode = Some(Mode::Client);
            if options.connect.is_empty() {
                options.connect = vec![DEFAULT_ENDPOINT.to_string()];
            }
            options.multicast_scouting = Some(false);
        }
        options
    }

    /// The Zenoh configuration these options describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, ClientError> {
        Ok(bus::zenoh_config(&self.bus_options())?)
    }

    /// Where the daemon is looked for, for messages: the endpoints, or the file.
    pub fn place(&self) -> String {
        let options = self.bus_options();
        match (&options.config_file, options.connect.is_empty()) {
            (_, false) => options.connect.join(", "),
            (Some(file), true) => format!("the network of {}", file.display()),
            (None, true) => DEFAULT_ENDPOINT.to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_a_file_the_client_connects_to_the_default_endpoint_without_scouting() {
        let options = ConnectArgs::default().bus_options();
        assert_eq!(options.connect, vec![DEFAULT_ENDPOINT.to_string()]);
        assert_eq!(options.multicast_scouting, Some(false));
        assert_eq!(options.mode, Some(Mode::Client));
        ConnectArgs::default().zenoh_config().expect("valid");
        assert_eq!(ConnectArgs::default().place(), DEFAULT_ENDPOINT);

        let with_file = ConnectArgs {
            zenoh: Some(PathBuf::from("config/zenoh/client.json5")),
            ..ConnectArgs::default()
        };
        let options = with_file.bus_options();
        assert!(options.connect.is_empty(), "the file's endpoints stay");
        assert_eq!(options.multicast_scouting, None);
    }
}
