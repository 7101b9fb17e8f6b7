//! A large state through the daemon in real time: the 100 x 100 cloth stepped by xpbd at
//! 60 Hz (config/scenes/cloth_xpbd.toml resized as the scale section resizes cloth.toml:
//! 10 000 particles, 39 402 compliant rods), publishing every step's state to one
//! subscriber, for 60 s.
//!
//! Run: `cargo bench --bench daemon_cloth` (`-- --seconds N` to change the length, `--plain`
//! to subscribe to `P/state` instead of `P/state/packed`, `--f32` to `P/state/packed/f32`).
//!
//! Prints the real-time factor over the run (simulated time over wall time, from the first
//! and last `stats`), the loop's own figure (median and lowest of the `stats`), the states
//! received against the steps taken, bytes a second received, the step's compute time,
//! missed deadlines and re-anchored steps.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use particled::daemon::bus::{free_loopback_port, loopback_config};
use particled::daemon::config::Settings;
use particled::daemon::{Daemon, DaemonConfig};
use particled::protocol::{self, Stats};

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

fn main() {
    let mut seconds = 60.0;
    let mut key = Key::Packed;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seconds" => {
                seconds = args
                    .next()
                    .and_then(|s| s.parse().ok())
                    .expect("--seconds takes a number");
            }
            "--plain" => key = Key::Plain,
            "--f32" => key = Key::F32,
            _ => {}
        }
    }
    let _ = Path::new(env!("CARGO_MANIFEST_DIR"));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(run(seconds, key));
}

/// Which encoding of the states the subscriber takes.
#[derive(Clone, Copy)]
enum Key {
    Plain,
    Packed,
    F32,
}

async fn run(seconds: f64, which: Key) {
    const SIDE: usize = 100;
    let scene = particled::bench::scale::cloth_xpbd(SIDE);
    let dt = scene.dt;
    let mut settings = Settings::default();
    settings.publish.state_hz = 1.0 / dt;
    settings.publish.stats_hz = 10.0;
    let port = free_loopback_port().expect("port");
    let daemon = Daemon::spawn(DaemonConfig {
        settings,
        scene,
        name: None,
        zenoh: loopback_config(port, &[]).expect("config"),
        paused: false,
    })
    .await
    .expect("daemon");
    let keys = daemon.keys().clone();
    let client = zenoh::open(loopback_config(0, &[port]).expect("config"))
        .await
        .expect("client");
    let stats: Arc<Mutex<Vec<(Instant, Stats)>>> = Arc::default();
    let sink = stats.clone();
    let _stats_sub = client
        .declare_subscriber(keys.stats())
        .callback(move |s| {
            if let Ok(st) = protocol::decode::<Stats>(&s.payload().to_bytes()) {
                sink.lock().unwrap().push((Instant::now(), st));
            }
        })
        .await
        .expect("stats subscriber");
    let (states, bytes) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
    let (states_in, bytes_in) = (states.clone(), bytes.clone());
    let key = match which {
        Key::Plain => keys.state(),
        Key::Packed => keys.state_packed(),
        Key::F32 => keys.state_packed_f32(),
    };
    let _state_sub = client
        .declare_subscriber(key)
        .callback(move |s| {
            states_in.fetch_add(1, Ordering::Relaxed);
            bytes_in.fetch_add(s.payload().len() as u64, Ordering::Relaxed);
        })
        .await
        .expect("state subscriber");
    // Let the first states and stats arrive, then measure from a clean start.
    tokio::time::sleep(Duration::from_secs(2)).await;
    stats.lock().unwrap().clear();
    let (states0, bytes0) = (
        states.load(Ordering::Relaxed),
        bytes.load(Ordering::Relaxed),
    );
    let started = Instant::now();
    tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
    let wall = started.elapsed().as_secs_f64();
    let received = states.load(Ordering::Relaxed) - states0;
    let received_bytes = bytes.load(Ordering::Relaxed) - bytes0;
    let phase = stats.lock().unwrap().clone();
    let (first_at, first) = phase.first().expect("stats arrived");
    let (last_at, last) = phase.last().expect("stats arrived");
    let stats_wall = last_at.duration_since(*first_at).as_secs_f64();
    let mut reported: Vec<f64> = phase.iter().map(|(_, s)| s.rtf).collect();
    reported.sort_by(f64::total_cmp);
    let mut step_p50: Vec<f64> = phase.iter().map(|(_, s)| s.step_us.p50).collect();
    let mut step_p99: Vec<f64> = phase.iter().map(|(_, s)| s.step_us.p99).collect();
    step_p50.sort_by(f64::total_cmp);
    step_p99.sort_by(f64::total_cmp);
    println!(
        "{SIDE} x {SIDE} cloth, xpbd ({} particles), dt = {dt:.6} s at rtf 1, publishing P/{} \
         every step to one subscriber, {seconds} s",
        last.particles,
        &key[keys.root().len() + 1..],
    );
    println!(
        "rtf over the run (sim time / wall time between the first and last stats): {:.4}",
        (last.t - first.t) / stats_wall
    );
    println!(
        "rtf the loop reports: median {:.4}, lowest {:.4}",
        quantile(&reported, 0.5),
        reported.first().copied().unwrap_or(f64::NAN)
    );
    let steps = last.tick - first.tick;
    println!(
        "states received: {received} in {wall:.1} s ({:.1} a second) for {steps} steps in \
         {stats_wall:.1} s ({:.1} a second)",
        received as f64 / wall,
        steps as f64 / stats_wall
    );
    println!(
        "bytes received: {:.2} MB a second ({:.0} bytes a state)",
        received_bytes as f64 / wall / 1e6,
        received_bytes as f64 / received.max(1) as f64
    );
    println!(
        "step compute time: p50 {:.2} ms, p99 {:.2} ms (medians over the stats windows)",
        quantile(&step_p50, 0.5) / 1e3,
        quantile(&step_p99, 0.5) / 1e3
    );
    println!(
        "missed deadlines: {}, re-anchored: {} in {steps} steps",
        last.missed - first.missed,
        last.reanchored - first.reanchored
    );
    let _ = client.close().await;
    daemon.shutdown().await.expect("shutdown");
}
