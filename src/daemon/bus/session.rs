//! Opening sessions, and the encoding every payload is sent with.

use zenoh::bytes::Encoding;

use super::{without_source_locations, BusError};
use crate::protocol::MSGPACK_ENCODING;

/// Opens a session. Zenoh needs a multi-thread tokio runtime: inside a current-thread one it
/// panics. An endpoint to listen on that is taken is [`BusError::AddressInUse`], naming it;
/// any other failure is [`BusError::Open`], with Zenoh's message less its source locations.
pub async fn open(config: zenoh::Config) -> Result<zenoh::Session, BusError> {
    let listen = listen_endpoints(&config);
    zenoh::open(config)
        .await
        .map_err(|e| opening_error(&e.to_string(), &listen))
}

/// The endpoints `config` listens on, whether given as a list or per mode.
pub fn listen_endpoints(config: &zenoh::Config) -> Vec<String> {
    fn strings(value: &serde_json::Value, out: &mut Vec<String>) {
        match value {
            serde_json::Value::String(s) => out.push(s.clone()),
            serde_json::Value::Array(items) => items.iter().for_each(|v| strings(v, out)),
            serde_json::Value::Object(map) => map.values().for_each(|v| strings(v, out)),
            _ => {}
        }
    }
    let mut out = Vec::new();
    if let Some(value) = config
        .get_json("listen/endpoints")
        .ok()
        .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
    {
        strings(&value, &mut out);
    }
    out.dedup();
    out
}

/// What a failed `zenoh::open` means to a user: an address in use names the endpoint.
fn opening_error(message: &str, listen: &[String]) -> BusError {
    let message = without_source_locations(message);
    let lower = message.to_ascii_lowercase();
    if lower.contains("addrinuse") || lower.contains("address already in use") {
        let endpoint = listen
            .iter()
            .find(|e| message.contains(e.as_str()))
            .cloned()
            .unwrap_or_else(|| listen.join(", "));
        return BusError::AddressInUse { endpoint };
    }
    BusError::Open { message }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::bus::testing::{connected_peer, listening_peer, pair, within};
    use crate::protocol::{
        decode, encode, Code, ControlCmd, Error, Info, KeySpace, Keys, State, PROTOCOL_VERSION,
    };
    use zenoh::sample::SampleKind;

    #[test]
    fn zenoh_messages_lose_their_source_locations() {
        use crate::daemon::bus::without_source_locations as clean;
        assert_eq!(
            clean(
                "Unable to connect to any of [Single(tcp/127.0.0.1:1)]!  at /root/x/orchestrator.rs:447."
            ),
            "Unable to connect to any of [Single(tcp/127.0.0.1:1)]!"
        );
        // Nested, as Zenoh's listener errors are, with a relative path and a cause.
        assert_eq!(
            clean(
                "Can not create a new TCP listener bound to tcp/127.0.0.1:7447: [Can not bind \
                 TCP socket 127.0.0.1:7447: Os { code: 98 } at src/unicast.rs:300.] at \
                 /home/a b/.cargo/zenoh-link-tcp-1.10.2/src/unicast.rs:339. - Caused by x at \
                 C:\\zenoh\\lib.rs:1."
            ),
            "Can not create a new TCP listener bound to tcp/127.0.0.1:7447: [Can not bind \
             TCP socket 127.0.0.1:7447: Os { code: 98 }] - Caused by x"
        );
        // Only a location goes: a file named in the message itself stays.
        assert_eq!(
            clean("cannot read main.rs:3 here"),
            "cannot read main.rs:3 here"
        );
        assert_eq!(clean("plain"), "plain");
    }

    /// An endpoint of a protocol nobody speaks: Zenoh's own error names a file of its
    /// source, the bus's does not.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_unknown_endpoint_is_refused_without_zenohs_source_location() {
        let options = crate::daemon::bus::BusOptions {
            listen: vec!["foo/bar".into()],
            multicast_scouting: Some(false),
            ..Default::default()
        };
        let config = crate::daemon::bus::zenoh_config(&options).expect("the endpoint parses");
        let raw = within("zenoh::open", zenoh::open(config.clone()))
            .await
            .expect_err("no such protocol")
            .to_string();
        assert!(
            raw.contains(".rs:"),
            "Zenoh's own message has a location: {raw}"
        );
        let err = within("open", open(config))
            .await
            .expect_err("no such protocol");
        let text = err.to_string();
        assert!(matches!(err, BusError::Open { .. }), "{text}");
        assert!(!text.contains(".rs:"), "{text}");
        assert!(text.contains("foo"), "{text}");
    }

    /// A second session listening where a first one does: the error names the endpoint and
    /// says what to do, without Zenoh's source locations.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_taken_endpoint_is_named_with_what_to_do() {
        let (_first, port) = listening_peer().await;
        let config = crate::daemon::bus::loopback_config(port, &[]).expect("config");
        assert_eq!(
            listen_endpoints(&config),
            [crate::daemon::bus::loopback_endpoint(port)]
        );
        let err = within("open", open(config))
            .await
            .expect_err("the port is taken");
        let text = err.to_string();
        assert!(
            matches!(&err, BusError::AddressInUse { endpoint }
                if *endpoint == crate::daemon::bus::loopback_endpoint(port)),
            "{text}"
        );
        assert!(text.contains("another particled daemon"), "{text}");
        assert!(text.contains("--listen"), "{text}");
        assert!(!text.contains(".rs:"), "{text}");
    }

    #[test]
    fn payloads_without_an_encoding_count_as_msgpack() {
        assert!(is_msgpack_or_unset(&msgpack()));
        assert!(is_msgpack_or_unset(&Encoding::default()));
        assert!(!is_msgpack_or_unset(&Encoding::APPLICATION_JSON));
        assert_eq!(msgpack().to_string(), "application/msgpack");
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
            session: None,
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
                state_packed: Some("particled/bus_test/state/packed".into()),
                state_packed_f32: Some("particled/bus_test/state/packed/f32".into()),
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
