//! The shipped secure configuration, end to end on loopback: a daemon with access control
//! and clients logging in as operator or viewer.

use std::time::Duration;

use super::config::{json_string, set};
use super::testing::{shipped, within};
use super::{free_loopback_port, loopback_endpoint, open, zenoh_config, BusOptions};
use crate::protocol::{decode, encode, ControlCmd, KeySpace};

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
