//! Subscribers that stop reading (a channel never read, a callback that sleeps) do not stall
//! the stepping loop or the clients that keep up.

use std::future::IntoFuture;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::common_daemon::{until, within, Rig, PATIENCE};
use particled::daemon::config::Settings;
use particled::protocol::{self, State};
use zenoh::handlers::FifoChannel;

/// The scene's step.
const DT: f64 = 0.001;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subscribers_that_stop_reading_do_not_stall_the_loop() {
    let mut settings = Settings::default();
    settings.publish.state_hz = 1000.0;
    let since = Instant::now();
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
    let slept = Arc::new(AtomicU64::new(0));
    let sleeps = slept.clone();
    let sleeper = within(
        "a state subscriber that sleeps",
        stuck
            .declare_subscriber(rig.keys.state())
            .callback(move |_| {
                sleeps.fetch_add(1, Ordering::SeqCst);
                std::thread::sleep(Duration::from_millis(200))
            }),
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

    // Clogged: the channel full (the next state blocks the thread that delivers it), the
    // callback asleep.
    until("the stuck subscribers clogged", PATIENCE, || async {
        (!never_read.is_empty() && slept.load(Ordering::SeqCst) >= 1).then_some(())
    })
    .await;
    let s0 = rig.snapshot().await;
    healthy.lock().unwrap().clear();
    // Meanwhile the loop steps on (a thousand steps, a simulated second), and the client that
    // keeps up gets states.
    let s1 = until("a thousand steps while clogged", PATIENCE, || async {
        let s = rig.snapshot().await;
        (s.tick >= s0.tick + 1000).then_some(s)
    })
    .await;
    until("states to the one that keeps up", PATIENCE, || async {
        (healthy.lock().unwrap().len() >= 10).then_some(())
    })
    .await;
    let info = within("info while clogged", rig.info()).await;
    assert_eq!(info.name, rig.daemon.name());
    eprintln!(
        "a client with two stuck subscribers: tick {} -> {} in {:.2} s (1/dt = {:.0})",
        s0.tick,
        s1.tick,
        since.elapsed().as_secs_f64(),
        1.0 / DT
    );
    // Still paced: never ahead of the wall clock since the daemon started.
    let wall = since.elapsed().as_secs_f64();
    assert!(
        s1.t <= wall + 2.0 * DT,
        "t = {} after {wall:.3} s of wall time: the loop ran ahead of real time",
        s1.t
    );

    drop(never_read);
    drop(sleeper);
    within("close the stuck client", stuck.close())
        .await
        .expect("closes");
    rig.shutdown().await;
}
