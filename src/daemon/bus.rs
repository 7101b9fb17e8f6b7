//! Zenoh configurations and sessions for the daemon and its clients, in one place.

use std::path::PathBuf;
use std::str::FromStr;

use zenoh::bytes::Encoding;
use zenoh::config::EndPoint;

use super::protocol::MSGPACK_ENCODING;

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
}

/// Builds the configuration `options` describe.
pub fn zenoh_config(options: &BusOptions) -> Result<zenoh::Config, BusError> {
    let mut config = match &options.config_file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| BusError::ConfigFile {
            path: path.clone(),
            message: e.to_string(),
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

/// Opens a session. Zenoh needs a multi-thread tokio runtime: inside a current-thread one it
/// panics.
pub async fn open(config: zenoh::Config) -> Result<zenoh::Session, BusError> {
    zenoh::open(config).await.map_err(|e| BusError::Open {
        message: e.to_string(),
    })
}

/// The encoding every payload is sent with (`application/msgpack`; Zenoh has no constant
/// for it).
pub fn msgpack() -> Encoding {
    Encoding::from(MSGPACK_ENCODING)
}

/// Whether a sample or query payload says it is MessagePack. Clients that send no encoding
/// (Zenoh's default, `zenoh/bytes`) are accepted too: the payload decides.
pub fn is_msgpack_or_unset(encoding: &Encoding) -> bool {
    *encoding == msgpack() || *encoding == Encoding::default()
}

/// The endpoints as a JSON array, each checked by Zenoh's parser.
fn endpoints(list: &[String]) -> Result<String, BusError> {
    let mut checked = Vec::with_capacity(list.len());
    for endpoint in list {
        let parsed = EndPoint::from_str(endpoint).map_err(|e| BusError::Endpoint {
            endpoint: endpoint.clone(),
            message: e.to_string(),
        })?;
        checked.push(parsed.to_string());
    }
    Ok(serde_json::Value::from(checked).to_string())
}

fn json_string(s: &str) -> String {
    serde_json::Value::from(s).to_string()
}

fn set(config: &mut zenoh::Config, key: &'static str, json5: &str) -> Result<(), BusError> {
    config
        .insert_json5(key, json5)
        .map_err(|e| BusError::Setting {
            key,
            message: e.to_string(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::protocol::{
        decode, encode, Code, ControlCmd, Error, Info, KeySpace, Keys, State, PROTOCOL_VERSION,
    };
    use std::path::Path;
    use std::time::Duration;
    use zenoh::sample::SampleKind;

    const TIMEOUT: Duration = Duration::from_secs(10);

    fn shipped(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config/zenoh")
            .join(name)
    }

    fn json(config: &zenoh::Config, key: &str) -> serde_json::Value {
        let text = config.get_json(key).expect("key exists");
        serde_json::from_str(&text).expect("Zenoh returns JSON")
    }

    /// Runs `f` with a deadline, so that a broken network fails the test instead of hanging.
    async fn within<F: std::future::IntoFuture>(what: &str, f: F) -> F::Output {
        match tokio::time::timeout(TIMEOUT, f.into_future()).await {
            Ok(out) => out,
            Err(_) => panic!("timed out: {what}"),
        }
    }

    /// A peer listening on a free loopback port, and the port.
    async fn listening_peer() -> (zenoh::Session, u16) {
        let port = free_loopback_port().expect("a free port");
        let session = within("open", open(loopback_config(port, &[]).expect("config")))
            .await
            .expect("open the listening peer");
        (session, port)
    }

    /// A peer connected to `port`. Opening returns once the other side's declarations have
    /// arrived, so what was declared there before is known here.
    async fn connected_peer(port: u16) -> zenoh::Session {
        within("open", open(loopback_config(0, &[port]).expect("config")))
            .await
            .expect("open the connected peer")
    }

    /// A listening peer and a peer connected to it, on loopback.
    async fn pair() -> (zenoh::Session, zenoh::Session) {
        let (a, port) = listening_peer().await;
        (a, connected_peer(port).await)
    }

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
    fn payloads_without_an_encoding_count_as_msgpack() {
        assert!(is_msgpack_or_unset(&msgpack()));
        assert!(is_msgpack_or_unset(&Encoding::default()));
        assert!(!is_msgpack_or_unset(&Encoding::APPLICATION_JSON));
        assert_eq!(msgpack().to_string(), "application/msgpack");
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

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn two_loopback_sessions_exchange_a_put_and_a_query() {
        let (daemon, port) = listening_peer().await;
        let keys = KeySpace::new("particled", "bus_test").expect("valid");
        // The daemon declares before the client connects, as a real daemon does at start-up:
        // a declaration made later reaches the other session a moment later, and a get sent
        // in that moment finds no queryable and returns no reply.
        let commands = within("subscribe", daemon.declare_subscriber(keys.control()))
            .await
            .expect("subscriber");
        let queryable = within("queryable", daemon.declare_queryable(keys.info()))
            .await
            .expect("queryable");
        let client = connected_peer(port).await;

        // Put, fire-and-forget.
        let publisher = within(
            "publisher",
            client.declare_publisher(keys.control()).encoding(msgpack()),
        )
        .await
        .expect("publisher");
        assert!(
            publisher
                .matching_status()
                .await
                .expect("status")
                .matching(),
            "the subscriber was known when the session opened"
        );
        within("put", publisher.put(encode(&ControlCmd::Step { n: 3 })))
            .await
            .expect("put");
        let sample = within("receive", commands.recv_async())
            .await
            .expect("a sample");
        assert_eq!(sample.key_expr().as_str(), keys.control());
        assert_eq!(*sample.encoding(), msgpack());
        let cmd: ControlCmd = decode(&sample.payload().to_bytes()).expect("decodes");
        assert_eq!(cmd, ControlCmd::Step { n: 3 });

        // Get with a payload, replied on the daemon's concrete key; a bad payload gets
        // reply_err with an Error.
        let info = Info {
            protocol: PROTOCOL_VERSION,
            name: "bus_test".into(),
            version: "test".into(),
            particles: 1,
            integrators: vec!["euler".into()],
            integrator: "euler".into(),
            dt: 0.01,
            rtf_target: 1.0,
            params: vec![],
            keys: keys.keys(),
            additions: vec![],
        };
        let replier = {
            let info = info.clone();
            let key = keys.info().to_owned();
            tokio::spawn(async move {
                for _ in 0..2 {
                    let query = queryable.recv_async().await.expect("a query");
                    let payload = query.payload().map(|p| p.to_bytes().into_owned());
                    match payload.as_deref().map(decode::<ControlCmd>) {
                        None => query
                            .reply(key.as_str(), encode(&info))
                            .encoding(msgpack())
                            .await
                            .expect("reply"),
                        Some(Ok(_)) => unreachable!("the test sends no valid command"),
                        Some(Err(e)) => query
                            .reply_err(encode(&Error::from(e)))
                            .encoding(msgpack())
                            .await
                            .expect("reply_err"),
                    }
                }
            })
        };

        let replies = within("get", client.get("particled/*/info"))
            .await
            .expect("get");
        let reply = within("reply", replies.recv_async())
            .await
            .expect("one reply");
        let sample = reply.result().expect("a successful reply");
        assert_eq!(sample.key_expr().as_str(), "particled/bus_test/info");
        let got: Info = decode(&sample.payload().to_bytes()).expect("decodes");
        assert_eq!(got, info);
        assert_eq!(
            got.keys,
            Keys {
                state: "particled/bus_test/state".into(),
                stats: "particled/bus_test/stats".into(),
                events: "particled/bus_test/events".into(),
                force: "particled/bus_test/cmd/force".into(),
                param: "particled/bus_test/cmd/param".into(),
                control: "particled/bus_test/cmd/control".into(),
                snapshot: "particled/bus_test/snapshot".into(),
            }
        );
        assert!(
            within("end of replies", replies.recv_async())
                .await
                .is_err(),
            "the channel closes after the final reply"
        );

        let replies = within("get", client.get(keys.info()).payload(b"\xc1".to_vec()))
            .await
            .expect("get");
        let reply = within("reply", replies.recv_async())
            .await
            .expect("one reply");
        let err = reply.result().expect_err("an error reply");
        let err: Error = decode(&err.payload().to_bytes()).expect("an Error");
        assert_eq!(err.code, Code::BadRequest);
        assert!(err.message.starts_with("malformed ControlCmd"), "{err}");
        within("replier", replier).await.expect("replier finished");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn matching_status_follows_subscribers() {
        let (daemon, client) = pair().await;
        let keys = KeySpace::new("particled", "matching_test").expect("valid");
        let publisher = within("publisher", daemon.declare_publisher(keys.state()))
            .await
            .expect("publisher");
        let listener = within("listener", publisher.matching_listener())
            .await
            .expect("listener");
        assert!(!publisher
            .matching_status()
            .await
            .expect("status")
            .matching());

        let subscriber = within("subscribe", client.declare_subscriber("particled/*/state"))
            .await
            .expect("subscriber");
        let status = within("matched", listener.recv_async())
            .await
            .expect("status");
        assert!(status.matching());
        let state = State {
            tick: 1,
            t: 0.01,
            x: vec![[0.0, 1.0, 0.0]],
            v: None,
        };
        within("put", publisher.put(encode(&state)))
            .await
            .expect("put");
        let sample = within("receive", subscriber.recv_async())
            .await
            .expect("sample");
        assert_eq!(
            decode::<State>(&sample.payload().to_bytes()).expect("decodes"),
            state
        );

        within("undeclare", subscriber.undeclare())
            .await
            .expect("undeclare");
        let status = within("unmatched", listener.recv_async())
            .await
            .expect("status");
        assert!(!status.matching());
    }

    /// The daemon side of secure.json5, on a free loopback port, with the example dictionary.
    async fn secure_daemon() -> (zenoh::Session, u16) {
        let port = free_loopback_port().expect("a free port");
        let mut config = zenoh_config(&BusOptions {
            config_file: Some(shipped("secure.json5")),
            listen: vec![loopback_endpoint(port)],
            ..BusOptions::default()
        })
        .expect("secure.json5 loads");
        let dictionary = shipped("credentials.example.txt");
        set(
            &mut config,
            "transport/auth/usrpwd/dictionary_file",
            &json_string(&dictionary.to_string_lossy()),
        )
        .expect("dictionary path");
        let session = within("open the secure daemon", open(config))
            .await
            .expect("secure daemon opens");
        (session, port)
    }

    /// secure-client.json5 pointed at `port`, logging in as `user`.
    fn secure_client(port: u16, user: &str, password: &str) -> zenoh::Config {
        let mut config = zenoh_config(&BusOptions {
            config_file: Some(shipped("secure-client.json5")),
            connect: vec![loopback_endpoint(port)],
            ..BusOptions::default()
        })
        .expect("secure-client.json5 loads");
        set(
            &mut config,
            "transport/auth/usrpwd/user",
            &json_string(user),
        )
        .expect("user");
        set(
            &mut config,
            "transport/auth/usrpwd/password",
            &json_string(password),
        )
        .expect("password");
        config
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_secure_config_lets_only_operators_command() {
        let (daemon, port) = secure_daemon().await;
        let keys = KeySpace::new("particled", "secure_test").expect("valid");
        let commands = within("subscribe", daemon.declare_subscriber(keys.control()))
            .await
            .expect("subscriber");
        let clients = within(
            "liveliness subscriber",
            daemon.liveliness().declare_subscriber(keys.clients()),
        )
        .await
        .expect("liveliness subscriber");
        let state = within("publisher", daemon.declare_publisher(keys.state()))
            .await
            .expect("publisher");
        let info = within("queryable", daemon.declare_queryable(keys.info()))
            .await
            .expect("queryable");
        let control = within("queryable", daemon.declare_queryable(keys.control()))
            .await
            .expect("queryable");
        for (queryable, key) in [(info, keys.info()), (control, keys.control())] {
            let key = key.to_owned();
            tokio::spawn(async move {
                while let Ok(query) = queryable.recv_async().await {
                    let _ = query.reply(key.as_str(), b"ack".to_vec()).await;
                }
            });
        }

        // Without credentials, or with a wrong password, there is no session at all.
        let anonymous = zenoh_config(&BusOptions {
            config_file: Some(shipped("client.json5")),
            connect: vec![loopback_endpoint(port)],
            ..BusOptions::default()
        })
        .expect("client config");
        assert!(within("anonymous", open(anonymous)).await.is_err());
        let intruder = secure_client(port, "operator", "guess");
        assert!(within("wrong password", open(intruder)).await.is_err());

        let viewer = within(
            "viewer",
            open(secure_client(port, "viewer", "change-this-viewer-password")),
        )
        .await
        .expect("the viewer logs in");
        let operator = within(
            "operator",
            open(secure_client(
                port,
                "operator",
                "change-this-operator-password",
            )),
        )
        .await
        .expect("the operator logs in");

        // A viewer may query info and read state...
        let replies = within("viewer get", viewer.get("particled/*/info"))
            .await
            .expect("get");
        let reply = within("info reply", replies.recv_async())
            .await
            .expect("a reply");
        assert!(reply.result().is_ok());
        let viewer_state = within("viewer subscribes", viewer.declare_subscriber(keys.state()))
            .await
            .expect("subscriber");
        let snooper = within(
            "viewer subscribes to commands",
            viewer.declare_subscriber("particled/*/cmd/**"),
        )
        .await
        .expect("the declaration is accepted locally, and dropped by the daemon");

        // ...but its commands and tokens are dropped by the daemon. The info query that
        // follows on the same link proves they arrived (and were dropped) before it.
        within(
            "viewer put",
            viewer.put(keys.control(), encode(&ControlCmd::Step { n: 1 })),
        )
        .await
        .expect("put is sent");
        let _viewer_token = within(
            "viewer token",
            viewer
                .liveliness()
                .declare_token(keys.client("viewer").expect("valid")),
        )
        .await
        .expect("token is declared locally");
        let denied = within(
            "viewer command query",
            viewer
                .get(keys.control())
                .payload(encode(&ControlCmd::Pause {}))
                .timeout(Duration::from_millis(300)),
        )
        .await
        .expect("get");
        assert!(
            within("no reply", denied.recv_async()).await.is_err(),
            "a viewer's command query reaches nobody"
        );
        let replies = within("viewer get", viewer.get(keys.info()))
            .await
            .expect("get");
        within("info reply", replies.recv_async())
            .await
            .expect("a reply");

        // The operator's command and token arrive; they are the first ones the daemon sees.
        let publisher = within(
            "operator publisher",
            operator.declare_publisher(keys.control()),
        )
        .await
        .expect("publisher");
        within("operator matches", async {
            let listener = publisher.matching_listener().await.expect("listener");
            while !publisher
                .matching_status()
                .await
                .expect("status")
                .matching()
            {
                let _ = listener.recv_async().await;
            }
        })
        .await;
        within(
            "operator put",
            publisher.put(encode(&ControlCmd::Step { n: 2 })),
        )
        .await
        .expect("put");
        let sample = within("command", commands.recv_async())
            .await
            .expect("a command");
        let cmd: ControlCmd = decode(&sample.payload().to_bytes()).expect("decodes");
        assert_eq!(
            cmd,
            ControlCmd::Step { n: 2 },
            "the viewer's step never arrived"
        );

        let _operator_token = within(
            "operator token",
            operator
                .liveliness()
                .declare_token(keys.client("op1").expect("valid")),
        )
        .await
        .expect("token");
        let token = within("token", clients.recv_async())
            .await
            .expect("a token");
        assert_eq!(keys.client_of(token.key_expr().as_str()), Some("op1"));

        let replies = within(
            "operator command query",
            operator
                .get(keys.control())
                .payload(encode(&ControlCmd::Pause {})),
        )
        .await
        .expect("get");
        let reply = within("ack", replies.recv_async()).await.expect("a reply");
        assert!(
            reply.result().is_ok(),
            "an operator's command query is answered"
        );

        // The daemon's state reaches the viewer, and the operator's command did not.
        within("state matches", async {
            let listener = state.matching_listener().await.expect("listener");
            while !state.matching_status().await.expect("status").matching() {
                let _ = listener.recv_async().await;
            }
        })
        .await;
        within("state put", state.put(b"state".to_vec()))
            .await
            .expect("put");
        within("viewer state", viewer_state.recv_async())
            .await
            .expect("the viewer reads state");
        // The snooper holds the viewer's own put (delivered locally, without the network)
        // and nothing else.
        let snooped: Vec<ControlCmd> = snooper
            .drain()
            .map(|s| decode(&s.payload().to_bytes()).expect("decodes"))
            .collect();
        assert_eq!(
            snooped,
            vec![ControlCmd::Step { n: 1 }],
            "the operator's command is not forwarded to viewers"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_client_token_disappears_when_its_session_closes() {
        let (daemon, client) = pair().await;
        let keys = KeySpace::new("particled", "liveliness_test").expect("valid");
        let tokens = within(
            "liveliness subscriber",
            daemon
                .liveliness()
                .declare_subscriber(keys.clients())
                .history(true),
        )
        .await
        .expect("liveliness subscriber");

        let token_key = keys.client("alice").expect("valid");
        let _token = within("token", client.liveliness().declare_token(&token_key))
            .await
            .expect("token");
        let sample = within("token appears", tokens.recv_async())
            .await
            .expect("sample");
        assert_eq!(sample.kind(), SampleKind::Put);
        assert_eq!(keys.client_of(sample.key_expr().as_str()), Some("alice"));

        within("close", client.close()).await.expect("close");
        let sample = within("token disappears", tokens.recv_async())
            .await
            .expect("sample");
        assert_eq!(sample.kind(), SampleKind::Delete);
        assert_eq!(keys.client_of(sample.key_expr().as_str()), Some("alice"));
    }
}
