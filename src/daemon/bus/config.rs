//! Zenoh configurations: from the command line's options and a file, or loopback-only for
//! tests.

use std::str::FromStr;

use zenoh::config::EndPoint;

use super::{without_source_locations, BusError, BusOptions, Mode};

/// Builds the configuration `options` describe.
pub fn zenoh_config(options: &BusOptions) -> Result<zenoh::Config, BusError> {
    let mut config = match &options.config_file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| BusError::ConfigFile {
            path: path.clone(),
            message: without_source_locations(&e.to_string()),
        })?,
        None => {
            let mut config = zenoh::Config::default();
            set(&mut config, "mode", &json_string(Mode::Peer.as_str()))?;
            config
        }
    };
    if let Some(mode) = options.mode {
        set(&mut config, "mode", &json_string(mode.as_str()))?;
    }
    if !options.listen.is_empty() {
        set(
            &mut config,
            "listen/endpoints",
            &endpoints(&options.listen)?,
        )?;
    }
    if !options.connect.is_empty() {
        set(
            &mut config,
            "connect/endpoints",
            &endpoints(&options.connect)?,
        )?;
    }
    if let Some(enabled) = options.multicast_scouting {
        set(
            &mut config,
            "scouting/multicast/enabled",
            if enabled { "true" } else { "false" },
        )?;
    }
    Ok(config)
}

/// A peer that listens on `tcp/127.0.0.1:<listen_port>` (0 picks any free port) and connects
/// to the given loopback ports, with multicast scouting off. Gossip stays on, so sessions that
/// connect to a common peer also find each other.
pub fn loopback_config(listen_port: u16, connect_ports: &[u16]) -> Result<zenoh::Config, BusError> {
    let mut config = zenoh::Config::default();
    set(&mut config, "mode", &json_string(Mode::Peer.as_str()))?;
    set(
        &mut config,
        "listen/endpoints",
        &endpoints(&[loopback_endpoint(listen_port)])?,
    )?;
    let connect: Vec<String> = connect_ports
        .iter()
        .map(|&p| loopback_endpoint(p))
        .collect();
    set(&mut config, "connect/endpoints", &endpoints(&connect)?)?;
    set(&mut config, "scouting/multicast/enabled", "false")?;
    Ok(config)
}

/// `tcp/127.0.0.1:<port>`.
pub fn loopback_endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A loopback TCP port that was free a moment ago (bound, read, released). Another process
/// may take it before it is used; tests accept that small race for an explicit endpoint.
pub fn free_loopback_port() -> std::io::Result<u16> {
    let listener = std::net::TcpListener::bind(("127.0.0.1", 0))?;
    Ok(listener.local_addr()?.port())
}

/// The endpoints as a JSON array, each checked by Zenoh's parser.
fn endpoints(list: &[String]) -> Result<String, BusError> {
    let mut checked = Vec::with_capacity(list.len());
    for endpoint in list {
        let parsed = EndPoint::from_str(endpoint).map_err(|e| BusError::Endpoint {
            endpoint: endpoint.clone(),
            message: without_source_locations(&e.to_string()),
        })?;
        checked.push(parsed.to_string());
    }
    Ok(serde_json::Value::from(checked).to_string())
}

pub(super) fn json_string(s: &str) -> String {
    serde_json::Value::from(s).to_string()
}

pub(super) fn set(
    config: &mut zenoh::Config,
    key: &'static str,
    json5: &str,
) -> Result<(), BusError> {
    config
        .insert_json5(key, json5)
        .map_err(|e| BusError::Setting {
            key,
            message: without_source_locations(&e.to_string()),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::bus::testing::{json, shipped};
    use std::path::PathBuf;

    #[test]
    fn without_a_file_the_session_is_a_multicast_peer() {
        let config = zenoh_config(&BusOptions::default()).expect("defaults");
        assert_eq!(json(&config, "mode"), serde_json::json!("peer"));
        // Unset means Zenoh's default, which is on.
        assert_eq!(
            json(&config, "scouting/multicast/enabled"),
            serde_json::Value::Null
        );
    }

    #[test]
    fn command_line_endpoints_replace_the_files() {
        let options = BusOptions {
            config_file: Some(shipped("client.json5")),
            mode: Some(Mode::Peer),
            listen: vec!["tcp/127.0.0.1:7999".into()],
            connect: vec!["tcp/127.0.0.1:7001".into(), "tcp/[::1]:7002".into()],
            multicast_scouting: Some(false),
        };
        let config = zenoh_config(&options).expect("valid");
        assert_eq!(json(&config, "mode"), serde_json::json!("peer"));
        assert_eq!(
            json(&config, "listen/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:7999"])
        );
        assert_eq!(
            json(&config, "connect/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:7001", "tcp/[::1]:7002"])
        );
        assert_eq!(
            json(&config, "scouting/multicast/enabled"),
            serde_json::json!(false)
        );
    }

    #[test]
    fn bad_options_are_reported_precisely() {
        let options = BusOptions {
            connect: vec!["127.0.0.1:7447".into()],
            ..BusOptions::default()
        };
        let err = zenoh_config(&options).expect_err("no protocol");
        assert!(
            matches!(&err, BusError::Endpoint { endpoint, .. } if endpoint == "127.0.0.1:7447"),
            "{err}"
        );

        let options = BusOptions {
            config_file: Some(PathBuf::from("/nonexistent/zenoh.json5")),
            ..BusOptions::default()
        };
        let err = zenoh_config(&options).expect_err("no file");
        assert!(
            err.to_string().starts_with("/nonexistent/zenoh.json5: "),
            "{err}"
        );

        assert!(matches!("broker".parse::<Mode>(), Err(BusError::Mode(_))));
        assert_eq!("client".parse::<Mode>().ok(), Some(Mode::Client));
    }

    #[test]
    fn every_shipped_config_loads() {
        for (name, mode) in [
            ("peer.json5", "peer"),
            ("client.json5", "client"),
            ("secure.json5", "peer"),
            ("secure-client.json5", "client"),
        ] {
            let options = BusOptions {
                config_file: Some(shipped(name)),
                ..BusOptions::default()
            };
            let config = zenoh_config(&options).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(json(&config, "mode"), serde_json::json!(mode), "{name}");
        }
        let secure = zenoh_config(&BusOptions {
            config_file: Some(shipped("secure.json5")),
            ..BusOptions::default()
        })
        .expect("loads");
        assert_eq!(
            json(&secure, "access_control/enabled"),
            serde_json::json!(true)
        );
        assert_eq!(
            json(&secure, "access_control/default_permission"),
            serde_json::json!("deny")
        );
    }

    #[test]
    fn the_loopback_config_stays_on_loopback() {
        let config = loopback_config(7000, &[7001]).expect("valid");
        assert_eq!(
            json(&config, "listen/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:7000"])
        );
        assert_eq!(
            json(&config, "connect/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:7001"])
        );
        assert_eq!(
            json(&config, "scouting/multicast/enabled"),
            serde_json::json!(false)
        );
    }
}
