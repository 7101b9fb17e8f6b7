//! Daemon pacing and command latency: particle_on_line stepped at 1 kHz over loopback Zenoh.
//!
//! Reports the measured real-time factor, step lateness (p50/p99), missed deadlines, and the
//! latency from a `put` on `cmd/force` to the first `state` that reflects it.
//!
//! Run: `cargo bench --bench daemon_latency` (add `-- --seconds 30` to change the length).
//!
//! Latency probe: the client puts a constant force with a value of its own (so its echo on
//! `events` can be told apart), learns from that echo the tick the daemon applied it at, and
//! measures from the put to the arrival of the first state of a later tick (the first state
//! computed with the force). States are published as each step ends (publish.state_hz = 1000).
//! Beside it, in the same run and taking turns with it: Zenoh's own latency from a put to a
//! subscriber in a second client session (one hop, as a command's way in and a state's way
//! out each are), and the goal (one period plus twice its p99). Both are measured under the
//! same load, so the goal moves with the machine's noise as the latency does. Also counted:
//! probes whose first state after the apply was not the very next tick (a state the
//! publisher skipped).
//!
//! Each probe is 5 ms after the last plus a pseudo-random 0 to 1000 us, spun rather than
//! slept: the runtime's timer has millisecond ticks, so probes on it alone would all arrive at
//! one phase of the 1 kHz step cycle (the same wait for the next boundary every time) instead
//! of at every phase, as a client's commands do. `-- --no-jitter` leaves that out;
//! `-- --spin-margin-us N` sets the daemon's `pacing.spin_margin_us`.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use particled::daemon::bus::{free_loopback_port, loopback_config, msgpack};
use particled::daemon::config::Settings;
use particled::daemon::{Daemon, DaemonConfig};
use particled::headless::load_scene;
use particled::protocol::{self, ForceCmd, State, Stats};

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

fn main() {
    let mut seconds = 10.0;
    let mut jitter = true;
    let mut spin_margin_us = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--no-jitter" {
            jitter = false;
        }
        if a == "--spin-margin-us" {
            spin_margin_us = args.next().and_then(|s| s.parse().ok());
            assert!(spin_margin_us.is_some(), "--spin-margin-us takes a number");
        }
        if a == "--seconds" {
            seconds = args
                .next()
                .and_then(|s| s.parse().ok())
                .expect("--seconds takes a number");
        }
    }
    // The daemon has a runtime of its own, as `particled run` does in its own process: the
    // probe's spinning and its subscribers' tasks do not hold up the daemon's workers.
    let runtime = || {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("runtime")
    };
    let (daemon_runtime, client_runtime) = (runtime(), runtime());
    client_runtime.block_on(run(
        daemon_runtime.handle().clone(),
        seconds,
        jitter,
        spin_margin_us,
    ));
}

async fn run(
    daemon_runtime: tokio::runtime::Handle,
    seconds: f64,
    jitter: bool,
    spin_margin_us: Option<u64>,
) {
    let scene = load_scene(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/particle_on_line.toml"),
    )
    .expect("scene");
    let dt = scene.dt;
    let mut settings = Settings::default();
    settings.publish.state_hz = 1000.0;
    settings.publish.stats_hz = 10.0;
    if let Some(us) = spin_margin_us {
        settings.pacing.spin_margin_us = us;
    }
    let port = free_loopback_port().expect("port");
    let daemon = daemon_runtime
        .spawn(Daemon::spawn(DaemonConfig {
            settings,
            scene,
            name: None,
            zenoh: loopback_config(port, &[]).expect("config"),
            paused: false,
        }))
        .await
        .expect("the daemon's task")
        .expect("daemon");
    let keys = daemon.keys().clone();
    let client = zenoh::open(loopback_config(0, &[port]).expect("config"))
        .await
        .expect("client");

    let stats: Arc<Mutex<Vec<Stats>>> = Arc::default();
    let sink = stats.clone();
    let _stats_sub = client
        .declare_subscriber(keys.stats())
        .callback(move |s| {
            if let Ok(st) = protocol::decode::<Stats>(&s.payload().to_bytes()) {
                sink.lock().unwrap().push(st);
            }
        })
        .await
        .expect("stats subscriber");
    // When each state tick arrived, and the tick each probe force was applied at.
    let arrivals: Arc<Mutex<Vec<(u64, Instant)>>> = Arc::default();
    let applied: Arc<Mutex<Vec<(f64, u64)>>> = Arc::default();
    // Woken by the probe's `applied` event and by the first state after it, so a probe sees
    // its answer without polling a timer, and is not woken by the states before it (a wake a
    // millisecond on the client would compete for the cores with the path being measured).
    let wake = Arc::new(tokio::sync::Notify::new());
    let awaited = Arc::new(AtomicU64::new(u64::MAX));
    let awaited_state = awaited.clone();
    let arrivals_in = arrivals.clone();
    let wake_state = wake.clone();
    let _state_sub = client
        .declare_subscriber(keys.state())
        .callback(move |s| {
            let at = Instant::now();
            if let Ok(state) = protocol::decode::<State>(&s.payload().to_bytes()) {
                arrivals_in.lock().unwrap().push((state.tick, at));
                if state.tick > awaited_state.load(Ordering::SeqCst) {
                    wake_state.notify_one();
                }
            }
        })
        .await
        .expect("state subscriber");
    let applied_in = applied.clone();
    let wake_event = wake.clone();
    let awaited_event = awaited.clone();
    let _events_sub = client
        .declare_subscriber(keys.events())
        .callback(move |s| {
            let Ok(event) = protocol::decode::<protocol::Event>(&s.payload().to_bytes()) else {
                return;
            };
            let fy = event
                .cmd
                .as_ref()
                .and_then(|c| c.get("force"))
                .and_then(|f| f.get(1))
                .and_then(|y| y.as_f64());
            if let (protocol::EventKind::Applied, Some(fy)) = (event.kind, fy) {
                applied_in.lock().unwrap().push((fy, event.tick));
                awaited_event.store(event.tick, Ordering::SeqCst);
                wake_event.notify_one();
            }
        })
        .await
        .expect("events subscriber");
    let force = client
        .declare_publisher(keys.force())
        .encoding(msgpack())
        .await
        .expect("publisher");
    tokio::time::sleep(Duration::from_millis(500)).await;
    stats.lock().unwrap().clear();

    let mut echo = Loopback::new(&client, port).await;
    let started = Instant::now();
    let mut latencies = Vec::new();
    let mut loopback = Vec::new();
    let mut gaps = Vec::new();
    let mut timeouts = 0;
    let mut probe = 0u64;
    while started.elapsed().as_secs_f64() < seconds {
        probe += 1;
        // Alternate the pull so the particle stays near the line; the value names the probe.
        let sign = if probe % 2 == 0 { 1.0 } else { -1.0 };
        let fy = sign * (1.0 + probe as f64 * 1e-6);
        if jitter {
            spin_phase(2 * probe);
        }
        arrivals.lock().unwrap().clear();
        awaited.store(u64::MAX, Ordering::SeqCst);
        let sent = Instant::now();
        force
            .put(protocol::encode(&ForceCmd::Set {
                id: "probe".into(),
                particles: vec![0],
                force: [0.0, fy, 0.0],
                client: None,
            }))
            .await
            .expect("put");
        let deadline = sent + Duration::from_millis(500);
        loop {
            let tick = applied
                .lock()
                .unwrap()
                .iter()
                .find(|(f, _)| *f == fy)
                .map(|&(_, t)| t);
            let first = tick.and_then(|tick| {
                arrivals
                    .lock()
                    .unwrap()
                    .iter()
                    .find(|(t, _)| *t > tick)
                    .map(|&(t, at)| (t - tick, at))
            });
            if let Some((gap, at)) = first {
                gaps.push(gap);
                latencies.push((at - sent).as_secs_f64() * 1e6);
                break;
            }
            let now = Instant::now();
            if now > deadline {
                timeouts += 1;
                break;
            }
            let _ = tokio::time::timeout(deadline - now, wake.notified()).await;
        }
        applied.lock().unwrap().clear();
        tokio::time::sleep(PROBE_GAP).await;
        // Zenoh's own hop, under the same load, at a phase of its own.
        if jitter {
            spin_phase(2 * probe + 1);
        }
        if let Some(us) = echo.probe(probe).await {
            loopback.push(us);
        }
        tokio::time::sleep(PROBE_GAP).await;
    }
    drop(echo);
    loopback.sort_by(f64::total_cmp);
    let stats = stats.lock().unwrap().clone();
    latencies.sort_by(f64::total_cmp);
    let mut rtf: Vec<f64> = stats.iter().filter(|s| !s.paused).map(|s| s.rtf).collect();
    rtf.sort_by(f64::total_cmp);
    let mut late_p50: Vec<f64> = stats.iter().map(|s| s.late_us.p50).collect();
    let mut late_p99: Vec<f64> = stats.iter().map(|s| s.late_us.p99).collect();
    late_p50.sort_by(f64::total_cmp);
    late_p99.sort_by(f64::total_cmp);
    let last = stats.last().expect("stats arrived");
    println!(
        "particle_on_line at {:.0} Hz (dt = {dt} s, rtf target 1) for {seconds} s",
        1.0 / dt
    );
    println!(
        "measured rtf (per stats message, over the last second): median {:.4}, min {:.4}",
        quantile(&rtf, 0.5),
        rtf.first().copied().unwrap_or(f64::NAN)
    );
    println!(
        "step lateness over each 1024-step window: p50 median {:.1} us, p99 median {:.1} us (worst window p99 {:.1} us)",
        quantile(&late_p50, 0.5),
        quantile(&late_p99, 0.5),
        late_p99.last().copied().unwrap_or(f64::NAN)
    );
    println!(
        "step compute time: p50 {:.2} us, p99 {:.2} us (last window)",
        last.step_us.p50, last.step_us.p99
    );
    println!("missed deadlines: {} in {} ticks", last.missed, last.tick);
    println!(
        "put -> first state reflecting it: {} probes, p50 {:.0} us, p99 {:.0} us, max {:.0} us, {} timed out (step period {:.0} us)",
        latencies.len(),
        quantile(&latencies, 0.5),
        quantile(&latencies, 0.99),
        latencies.last().copied().unwrap_or(f64::NAN),
        timeouts,
        dt * 1e6
    );
    println!(
        "probes whose first state after the apply was a later tick than the next: {}",
        gaps.iter().filter(|&&g| g > 1).count()
    );
    println!(
        "zenoh's own put -> subscriber in another session (one hop), taking turns with the probes: {} probes, p50 {:.0} us, p99 {:.0} us, max {:.0} us",
        loopback.len(),
        quantile(&loopback, 0.5),
        quantile(&loopback, 0.99),
        loopback.last().copied().unwrap_or(f64::NAN)
    );
    println!(
        "goal: put -> state p99 at most one period plus twice zenoh's p99 = {:.0} us",
        dt * 1e6 + 2.0 * quantile(&loopback, 0.99)
    );
    drop(client);
    daemon_runtime
        .spawn(daemon.shutdown())
        .await
        .expect("the daemon's task")
        .expect("shutdown");
}

/// How long a probe waits after the last one's answer, before its phase.
const PROBE_GAP: Duration = Duration::from_millis(5);

/// Spins for a pseudo-random 0 to 1000 us, the `k`-th of one sequence: a 64-bit LCG
/// (Knuth's MMIX constants), so every run probes the same phases.
fn spin_phase(k: u64) {
    let r = k
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let until = Instant::now() + Duration::from_micros((r >> 33) % 1000);
    while Instant::now() < until {
        std::hint::spin_loop();
    }
}

/// Zenoh's own latency for one hop on loopback, as a command takes to the daemon and a state
/// back: puts from the client to a subscriber in a second session. It connects to the
/// daemon's port and, the sessions being peers, learns of the client from it and connects to
/// it directly, so the puts go client to subscriber. Each is timed from the put to the
/// callback.
struct Loopback {
    _echo: zenoh::Session,
    _sub: zenoh::pubsub::Subscriber<()>,
    publisher: zenoh::pubsub::Publisher<'static>,
    rx: tokio::sync::mpsc::UnboundedReceiver<(u64, Instant)>,
}

impl Loopback {
    async fn new(client: &zenoh::Session, port: u16) -> Loopback {
        let echo = zenoh::open(loopback_config(0, &[port]).expect("config"))
            .await
            .expect("echo session");
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        let key = "particled/bench/loopback";
        let sub = echo
            .declare_subscriber(key)
            .callback(move |s| {
                let at = Instant::now();
                let bytes = s.payload().to_bytes();
                let seq = u64::from_le_bytes(bytes[..8].try_into().unwrap_or([0; 8]));
                let _ = tx.send((seq, at));
            })
            .await
            .expect("echo subscriber");
        let publisher = client.declare_publisher(key).await.expect("publisher");
        tokio::time::sleep(Duration::from_millis(300)).await;
        Loopback {
            _echo: echo,
            _sub: sub,
            publisher,
            rx,
        }
    }

    /// One put's way to the echo, in microseconds; `None` if it did not arrive in 500 ms.
    async fn probe(&mut self, seq: u64) -> Option<f64> {
        let sent = Instant::now();
        self.publisher
            .put(seq.to_le_bytes().to_vec())
            .await
            .expect("put");
        while let Ok(Some((got, at))) =
            tokio::time::timeout(Duration::from_millis(500), self.rx.recv()).await
        {
            if got == seq {
                return Some((at - sent).as_secs_f64() * 1e6);
            }
        }
        None
    }
}
