//! The secure configuration against the real daemon: no session without credentials,
//! viewers read, only operators command.

use std::future::IntoFuture;
use std::time::{Duration, Instant};

use crate::common_daemon::{ask, particle_on_line, within, Events};
use crate::{set_param, shipped, shipped_config, Ticks};
use particled::daemon::bus::{free_loopback_port, msgpack, open};
use particled::daemon::config::Settings;
use particled::daemon::{Daemon, DaemonConfig};
use particled::protocol::{
    self, ControlCmd, Event, EventKind, ForceCmd, ParamCmd, Snapshot, WireValue,
};
use serde_json::json;
use zenoh::Session;

/// secure.json5 on a loopback port, with the example dictionary.
fn secure_daemon_config(port: u16) -> zenoh::Config {
    let mut config = shipped_config("secure.json5", &[port], &[]);
    let dictionary = shipped("credentials.example.txt");
    config
        .insert_json5(
            "transport/auth/usrpwd/dictionary_file",
            &json!(dictionary.to_string_lossy()).to_string(),
        )
        .expect("dictionary path");
    config
}

/// secure-client.json5 pointed at `port`, logging in as `user`.
fn secure_client(port: u16, user: &str, password: &str) -> zenoh::Config {
    let mut config = shipped_config("secure-client.json5", &[], &[port]);
    for (key, value) in [
        ("transport/auth/usrpwd/user", user),
        ("transport/auth/usrpwd/password", password),
    ] {
        config
            .insert_json5(key, &json!(value).to_string())
            .expect("credentials");
    }
    config
}

/// A get that must reach nobody: no reply, not even an error, before its timeout.
async fn unanswered(session: &Session, key: &str, payload: Vec<u8>) {
    let replies = within(
        "get",
        session
            .get(key)
            .payload(payload)
            .encoding(msgpack())
            .timeout(Duration::from_millis(300))
            .into_future(),
    )
    .await
    .expect("get is sent");
    if let Ok(reply) = within("end of replies", replies.recv_async()).await {
        panic!("a viewer's get on {key} was answered: {:?}", reply.result());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_secure_config_lets_viewers_read_and_only_operators_command() {
    let (daemon, port) = {
        let mut last = None;
        let mut started = None;
        for _ in 0..5 {
            let port = free_loopback_port().expect("a free loopback port");
            let config = DaemonConfig {
                settings: Settings::default(),
                scene: particle_on_line(),
                name: None,
                zenoh: secure_daemon_config(port),
                paused: true,
            };
            match within("start the secure daemon", Daemon::spawn(config)).await {
                Ok(daemon) => {
                    started = Some((daemon, port));
                    break;
                }
                Err(e) => last = Some(e),
            }
        }
        started.unwrap_or_else(|| panic!("the secure daemon did not start: {last:?}"))
    };
    let keys = daemon.keys().clone();

    // No session without a user and password from the dictionary.
    let anonymous = shipped_config("client.json5", &[], &[port]);
    assert!(within("anonymous", open(anonymous)).await.is_err());
    let guess = secure_client(port, "operator", "guess");
    assert!(within("wrong password", open(guess)).await.is_err());
    let nobody = secure_client(port, "nobody", "change-this-viewer-password");
    assert!(within("unknown user", open(nobody)).await.is_err());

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

    // The viewer reads: info, snapshot, events, state.
    let events = Events::subscribe(&viewer, keys.events()).await;
    let states = Ticks::subscribe(&viewer, &keys).await;
    let subscribed = Instant::now();
    let info: protocol::Info = ask(&viewer, "particled/*/info", None).await.expect("info");
    assert_eq!(info.name, daemon.name());
    let before: Snapshot = ask(&viewer, keys.snapshot(), None).await.expect("snapshot");

    // Every command of the viewer's, as a put and as a get, changes nothing.
    let attempts: Vec<(&str, Vec<u8>)> = vec![
        (
            keys.force(),
            protocol::encode(&ForceCmd::Set {
                id: "intruder".into(),
                particles: vec![0],
                force: [0.0, 9.0, 0.0],
                client: None,
            }),
        ),
        (keys.param(), protocol::encode(&set_param("penalty.k", 1.0))),
        (
            keys.param(),
            protocol::encode(&ParamCmd::Get { names: None }),
        ),
        (keys.control(), protocol::encode(&ControlCmd::Step { n: 5 })),
        (keys.control(), protocol::encode(&ControlCmd::Resume {})),
        (keys.control(), protocol::encode(&ControlCmd::Reset {})),
    ];
    for (key, payload) in &attempts {
        within(
            "viewer put",
            viewer
                .put(*key, payload.clone())
                .encoding(msgpack())
                .into_future(),
        )
        .await
        .expect("the put is sent");
        unanswered(&viewer, key, payload.clone()).await;
    }
    // A query after them on the same link: they reached the daemon (and were dropped) first.
    let after: Snapshot = ask(&viewer, keys.snapshot(), None).await.expect("snapshot");
    assert_eq!(after.tick, before.tick, "paused, and no step got through");
    assert_eq!(after.x, before.x);
    assert_eq!(after.params, before.params);
    assert_eq!(after.forces, before.forces);
    assert!(after.forces.is_empty());

    // The operator's commands are acknowledged and applied; as a get and as a put.
    let pull = ForceCmd::Set {
        id: "pull".into(),
        particles: vec![0],
        force: [0.0, 2.0, 0.0],
        client: None,
    };
    let ack: Event = ask(&operator, keys.force(), Some(protocol::encode(&pull)))
        .await
        .expect("the operator's force is set");
    assert_eq!(ack.kind, EventKind::Applied);
    let ack: Event = ask(
        &operator,
        keys.param(),
        Some(protocol::encode(&set_param("penalty.k", 2000.0))),
    )
    .await
    .expect("the operator's parameter is set");
    assert_eq!(ack.kind, EventKind::Applied);
    within(
        "operator put",
        operator
            .put(keys.control(), protocol::encode(&ControlCmd::Step { n: 3 }))
            .encoding(msgpack())
            .into_future(),
    )
    .await
    .expect("the put is sent");

    // Events come in order: the first ones the viewer sees are the operator's.
    let first = events.next().await;
    assert_eq!(first.kind, EventKind::Applied, "{first:?}");
    assert_eq!(first.key.as_deref(), Some(keys.force()), "{first:?}");
    let second = events.next().await;
    assert_eq!(second.key.as_deref(), Some(keys.param()), "{second:?}");
    let third = events.next().await;
    assert_eq!(third.kind, EventKind::Applied, "{third:?}");
    assert_eq!(third.key.as_deref(), Some(keys.control()), "{third:?}");
    let finished = events.next_of(EventKind::Paused).await;
    assert_eq!(finished.tick, before.tick + 3);
    // The steps published states, and the viewer reads them.
    within("a state after the steps", async {
        while !states
            .since(subscribed)
            .iter()
            .any(|(_, t)| *t > before.tick)
        {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await;

    let snap: Snapshot = ask(&viewer, keys.snapshot(), None).await.expect("snapshot");
    assert_eq!(snap.tick, before.tick + 3);
    assert_eq!(snap.params["penalty.k"], WireValue::Float(2000.0));
    assert_eq!(snap.forces, vec![pull]);

    within("close the viewer", viewer.close())
        .await
        .expect("close");
    within("close the operator", operator.close())
        .await
        .expect("close");
    within("daemon shutdown", daemon.shutdown())
        .await
        .expect("the daemon stops cleanly");
}
