//! `P/state/packed` (the addition `state.packed`): announced in `info`, and carrying the very
//! bits of the state a snapshot reports at the same tick, in the same order as `P/state`; and
//! `P/state/packed/f32` (`state.packed.f32`), carrying those values rounded to `f32`.

use std::sync::{Arc, Mutex};

use crate::common_daemon::{until, within, Rig, PATIENCE, TIMEOUT};
use crate::eventually;
use particled::daemon::config::Settings;
use particled::protocol::{self, ControlCmd, PackedState, State};
use zenoh::pubsub::Subscriber;

fn bits(values: &[[f64; 3]]) -> Vec<u64> {
    values.iter().flatten().map(|c| c.to_bits()).collect()
}

/// Collects what arrives on `key`, decoded as `T`.
async fn collect<T: protocol::Message + Send + 'static>(
    rig: &Rig,
    key: &str,
) -> (Subscriber<()>, Arc<Mutex<Vec<T>>>) {
    let received: Arc<Mutex<Vec<T>>> = Arc::default();
    let sink = received.clone();
    let subscriber = within(
        "subscribe",
        rig.client
            .declare_subscriber(key.to_string())
            .callback(move |sample| {
                let message = protocol::decode(&sample.payload().to_bytes()).expect("decodes");
                sink.lock().unwrap().push(message);
            }),
    )
    .await
    .expect("a subscriber");
    (subscriber, received)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn packed_states_carry_the_snapshot_s_bits_at_its_tick() {
    let chain = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/chain.toml");
    let scene = particled::headless::load_scene(&chain).expect("the chain scene loads");
    let rig = Rig::start_scene(Settings::default(), scene, true).await;

    let info = rig.info().await;
    assert!(
        info.additions.iter().any(|a| a == "state.packed"),
        "{:?}",
        info.additions
    );
    assert_eq!(
        info.keys.state_packed.as_deref(),
        Some(rig.keys.state_packed())
    );
    assert_eq!(rig.keys.state_packed(), "particled/chain/state/packed");
    assert!(info.additions.iter().any(|a| a == "state.packed.f32"));
    assert_eq!(
        info.keys.state_packed_f32.as_deref(),
        Some("particled/chain/state/packed/f32")
    );

    let (_packed_sub, packed) = collect::<PackedState>(&rig, rig.keys.state_packed()).await;
    let (_plain_sub, plain) = collect::<State>(&rig, rig.keys.state()).await;
    let (_f32_sub, f32s) = collect::<PackedState>(&rig, rig.keys.state_packed_f32()).await;
    // The publisher learns of each subscriber a moment after it is declared, and sends a
    // state in the encodings it knows to be wanted when the state is taken; paused, the same
    // state is not sent again. So step until a state has come in all three encodings: from
    // then on, each state goes out in all three.
    until("a state in each encoding", PATIENCE, || async {
        rig.control(ControlCmd::Step { n: 1 })
            .await
            .expect("a step");
        (!packed.lock().unwrap().is_empty()
            && !plain.lock().unwrap().is_empty()
            && !f32s.lock().unwrap().is_empty())
        .then_some(())
    })
    .await;

    for n in [7, 1, 25] {
        rig.control(ControlCmd::Step { n }).await.expect("steps");
        let snapshot = rig.snapshot().await;
        let tick = snapshot.tick;
        let at = |p: &PackedState| p.tick == tick;
        let state = eventually("a packed state at the snapshot's tick", TIMEOUT, || {
            packed.lock().unwrap().iter().find(|p| at(p)).cloned()
        })
        .await;
        assert_eq!(state.n, 20);
        assert_eq!(state.dtype, "f64");
        assert_eq!(state.x.0.len(), 20 * 24);
        let unpacked = state.unpack().expect("unpacks");
        assert_eq!(unpacked.t.to_bits(), snapshot.t.to_bits());
        assert_eq!(bits(&unpacked.x), bits(&snapshot.x), "x at tick {tick}");
        let v = unpacked.v.expect("velocities are published by default");
        assert_eq!(bits(&v), bits(&snapshot.v), "v at tick {tick}");
        // The raw bytes are the little-endian f64 of the snapshot's x, in order.
        let le: Vec<u8> = snapshot
            .x
            .iter()
            .flatten()
            .flat_map(|c| c.to_le_bytes())
            .collect();
        assert_eq!(state.x.0, le);

        // The plain state of the same tick says the same.
        let same = eventually("a plain state at the snapshot's tick", TIMEOUT, || {
            plain
                .lock()
                .unwrap()
                .iter()
                .find(|s| s.tick == tick)
                .cloned()
        })
        .await;
        assert_eq!(same.t.to_bits(), snapshot.t.to_bits());
        assert_eq!(bits(&same.x), bits(&snapshot.x));
        assert_eq!(same.v.as_deref().map(bits), Some(bits(&snapshot.v)));

        // The f32 state of the same tick: each value rounded to nearest, in 12 bytes a
        // particle.
        let single = eventually("an f32 state at the snapshot's tick", TIMEOUT, || {
            f32s.lock().unwrap().iter().find(|p| at(p)).cloned()
        })
        .await;
        assert_eq!((single.dtype.as_str(), single.x.0.len()), ("f32", 20 * 12));
        let rounded = |a: &[[f64; 3]]| -> Vec<u64> {
            a.iter()
                .flatten()
                .map(|&c| f64::from(c as f32).to_bits())
                .collect()
        };
        let widened = single.unpack().expect("unpacks");
        assert_eq!(
            bits(&widened.x),
            rounded(&snapshot.x),
            "f32 x at tick {tick}"
        );
        assert_eq!(widened.v.as_deref().map(bits), Some(rounded(&snapshot.v)));
    }

    // Only finite, ordered states: ticks never go back.
    let ticks: Vec<u64> = packed.lock().unwrap().iter().map(|p| p.tick).collect();
    assert!(ticks.windows(2).all(|w| w[0] < w[1]), "{ticks:?}");
    rig.shutdown().await;
}
