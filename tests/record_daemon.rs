//! A recorded interactive session with the real daemon (forces, parameter changes, pauses,
//! steps, a reset) replays bit for bit, and so does the `particled replay` command; its
//! Foxglove channels follow the session.

mod common_daemon;

use common_daemon::{ask, connect, until, within, PATIENCE};
use particled::daemon::bus::{free_loopback_port, loopback_config};
use particled::daemon::config::Settings;
use particled::daemon::record::{Recorder, StatsMessage};
use particled::daemon::{Daemon, DaemonConfig};
use particled::protocol::{self, ControlCmd, Event, ForceCmd, ParamCmd, Snapshot, WireValue};
use particled::sim::Scene;
use std::path::Path;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_interactive_session_replays_bit_for_bit() {
    let scene_file = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/chain.toml");
    let text = std::fs::read_to_string(&scene_file).unwrap();
    let name = scene_file.display().to_string();
    let scene = Scene::parse(&text, &name).unwrap();
    let dir = std::env::temp_dir().join(format!("particled-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("session.mcap");
    let recorder = Recorder::start(&path, &text, &name, 3).unwrap();
    let port = free_loopback_port().unwrap();
    let daemon = Daemon::spawn_recording(
        DaemonConfig {
            settings: Settings::default(),
            scene,
            name: None,
            zenoh: loopback_config(port, &[]).unwrap(),
            paused: false,
        },
        Some(recorder),
    )
    .await
    .unwrap();
    let keys = daemon.keys().clone();
    let client = connect(port).await;
    let send = |key: String, payload: Vec<u8>| {
        let client = client.clone();
        async move {
            ask::<Event>(&client, &key, Some(payload))
                .await
                .expect("command applied")
        }
    };
    let force = |cmd: ForceCmd| send(keys.force().to_string(), protocol::encode(&cmd));
    let param = |pairs: &[(&str, WireValue)]| {
        let cmd = ParamCmd::Set {
            values: pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.clone()))
                .collect(),
        };
        send(keys.param().to_string(), protocol::encode(&cmd))
    };
    let control = |cmd: ControlCmd| send(keys.control().to_string(), protocol::encode(&cmd));
    // Running: waits until the loop has taken `n` steps past `tick`, so that the commands
    // after land at ticks of their own.
    let ran = |tick: u64, n: u64| {
        let (client, key) = (client.clone(), keys.snapshot().to_string());
        async move {
            until("the loop steps on", PATIENCE, || async {
                let snap: Snapshot = ask(&client, &key, None).await.expect("a snapshot");
                (snap.tick >= tick + n).then_some(())
            })
            .await
        }
    };

    // Running in real time: commands land at whatever tick the loop is at.
    let dragged = force(ForceCmd::Drag {
        id: "mouse".into(),
        particle: 19,
        target: [1.0, -0.5, 0.2],
        stiffness: 400.0,
        damping_ratio: 1.0,
        client: None,
        ttl_ms: None,
    })
    .await;
    ran(dragged.tick, 30).await;
    param(&[("chain.ks", WireValue::Float(5e3))]).await;
    let pushed = force(ForceCmd::Set {
        id: "push".into(),
        particles: vec![5, 6],
        force: [0.0, 0.0, 0.3],
        client: None,
    })
    .await;
    ran(pushed.tick, 30).await;
    control(ControlCmd::Pause {}).await;
    param(&[
        ("integrator", WireValue::Str("rk4".into())),
        ("dt", WireValue::Float(0.001)),
    ])
    .await;
    control(ControlCmd::Step { n: 40 }).await;
    force(ForceCmd::Impulse {
        particles: vec![10],
        force: [0.0, 5.0, 0.0],
    })
    .await;
    control(ControlCmd::Step { n: 7 }).await;
    param(&[("integrator", WireValue::Str("dopri5".into()))]).await;
    let resumed = control(ControlCmd::Resume {}).await;
    ran(resumed.tick, 20).await;
    force(ForceCmd::Clear {
        id: Some("mouse".into()),
    })
    .await;
    control(ControlCmd::Reset {}).await;
    let set = param(&[("integrator", WireValue::Str("implicit_euler".into()))]).await;
    ran(set.tick, 20).await;
    let last: Event = control(ControlCmd::Pause {}).await;
    assert!(last.tick > 0);

    drop(client);
    within("shutdown", daemon.shutdown()).await.unwrap();

    let report = particled::replay::replay(&path).expect("the recording replays");
    assert!(report.matched(), "{report}");
    assert!(report.complete, "{report}");
    // A drag, a set, an impulse, a clear, four parameter sets and the reset; pause,
    // resume and step change only when steps run, which the ticks already say.
    assert_eq!(report.commands, 9, "{report}");
    assert!(report.states_matched > 20, "{report}");
    assert_eq!(report.tick, last.tick, "{report}");

    // The command line says the same.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_particled"))
        .arg("replay")
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{}", String::from_utf8_lossy(&out.stdout));

    // The daemon's view frames: a sphere per particle of the chain, and stats that name the
    // integrators the session switched between. The 47 steps under RK4 are 47 ms of
    // simulated time, which hold at least one view frame (1/30 s apart) whatever the
    // machine's pace; the last state always has one, after the switch to implicit Euler.
    let bytes = std::fs::read(&path).unwrap();
    let mut integrators: Vec<String> = Vec::new();
    let (mut frames, mut stats) = (0, 0);
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        match message.channel.topic.as_str() {
            "/scene" => {
                let update: serde_json::Value = serde_json::from_slice(&message.data).unwrap();
                let particles = &update["entities"][0];
                assert_eq!(particles["id"], "particles");
                assert_eq!(particles["spheres"].as_array().unwrap().len(), 20);
                frames += 1;
            }
            "/stats" => {
                let s: StatsMessage = serde_json::from_slice(&message.data).unwrap();
                assert_eq!(s.particles, 20);
                if integrators.last() != Some(&s.integrator) {
                    integrators.push(s.integrator);
                }
                stats += 1;
            }
            _ => {}
        }
    }
    assert!(
        frames >= 3 && frames == stats,
        "{frames} frames, {stats} stats"
    );
    assert_eq!(
        integrators.first().map(String::as_str),
        Some("implicit_euler")
    );
    assert!(integrators.iter().any(|i| i == "rk4"), "{integrators:?}");
    assert_eq!(
        integrators.last().map(String::as_str),
        Some("implicit_euler")
    );
}
