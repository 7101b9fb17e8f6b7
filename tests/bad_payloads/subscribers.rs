//! Subscribers that stop reading (a channel never read, a callback that sleeps) do not stall
//! the stepping loop or the clients that keep up.

use std::future::IntoFuture;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::common_daemon::{within, Rig};
use particled::daemon::config::Settings;
use particled::protocol::{self, State};
use zenoh::handlers::FifoChannel;

/// The scene's step.
const DT: f64 = 0.001;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subscribers_that_stop_reading_do_not_stall_the_loop() {
    let mut settings = Settings::default();
    settings.publish.state_hz = 1000.0;
    let rig = Rig::start_with(settings, false).await;

    // A client with a state channel that holds one sample and is never read, and a callback
    // that sleeps: either blocks the session's receiving side. One stuck client only: Zenoh's
    // receiving threads are shared by every session in a process (two by default), so two
    // stuck sessions here would starve the daemon's session too, which a stuck client in
    // another process cannot do.
    let stuck = rig.connect().await;
    let never_read = within(
        "a state subscriber that never reads",
        stuck
            .declare_subscriber(rig.keys.state())
            .with(FifoChannel::new(1))
            .into_future(),
    )
    .await
    .expect("subscriber");
    let sleeper = within(
        "a state subscriber that sleeps",
        stuck
            .declare_subscriber(rig.keys.state())
            .callback(|_| std::thread::sleep(Duration::from_millis(200))),
    )
    .await
    .expect("subscriber");
    // And one that keeps up.
    let healthy: Arc<Mutex<Vec<u64>>> = Arc::default();
    let sink = healthy.clone();
    let _healthy_sub = within(
        "a state subscriber that keeps up",
        rig.client
            .declare_subscriber(rig.keys.state())
            .callback(move |sample| {
                let state: State =
                    protocol::decode(&sample.payload().to_bytes()).expect("a State decodes");
                sink.lock().unwrap().push(state.tick);
            }),
    )
    .await
    .expect("subscriber");

    // Let the stuck ones clog, then measure.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (t0, s0) = (Instant::now(), rig.snapshot().await);
    healthy.lock().unwrap().clear();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let info = within("info while clogged", rig.info()).await;
    let (t1, s1) = (Instant::now(), rig.snapshot().await);
    let rate = (s1.tick - s0.tick) as f64 / (t1 - t0).as_secs_f64();
    let received = healthy.lock().unwrap().len();
    eprintln!(
        "a client with two stuck subscribers: {rate:.0} ticks/s (1/dt = {:.0}); the one that keeps up got \
         {received} states in 2 s",
        1.0 / DT
    );
    assert_eq!(info.name, rig.daemon.name());
    // Loose: not stalled, not bursting. A loaded 2-core machine may take the core away.
    assert!(
        (0.25 / DT..=1.3 / DT).contains(&rate),
        "the loop should keep about 1/dt steps per second, took {rate:.0}"
    );
    assert!(received > 0, "a subscriber that keeps up still gets states");

    drop(never_read);
    drop(sleeper);
    within("close the stuck client", stuck.close())
        .await
        .expect("closes");
    rig.shutdown().await;
}
