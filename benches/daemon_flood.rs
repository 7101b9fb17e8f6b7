//! Daemon under a command flood: step rate and lateness of particle_on_line at 1 kHz, quiet and
//! while one client sends commands as fast as it can.
//!
//! Run: `cargo bench --bench daemon_flood` (add `-- --seconds 10` to change each phase's
//! length, `-- --client-nice 19` to run the flooding client at a lower priority,
//! `-- --spin-margin-us N` to change the daemon's `pacing.spin_margin_us`, `-- --priority
//! realtime` for its `pacing.priority`). Four phases, one after the other on the same daemon:
//!
//! - quiet: nothing but the measuring client's subscriptions;
//! - CPU load: a process that only spins, on one core, for as long as a flood lasts: what any
//!   busy process on the machine costs the loop, without a message sent;
//! - drag flood: a second client puts mouse-spring updates for one id (a moving target) as fast
//!   as its session lets it (`CongestionControl::Block`, so none is dropped on the way);
//! - drag + param flood: the same client alternates drag updates and `param set`s of
//!   `air.kd`, which are not coalesced and so fill the queue.
//!
//! The flooding client is a separate process (this program, started again with
//! `--flood-client`), as a real client would be; it shares the machine's cores with the daemon.
//! With `-- --python` it is `benches/python_flood.py` instead, run by `$PARTICLED_PYTHON` (or
//! the checkout's `.venv/bin/python`, which `scripts/test` makes): the rate a Python client
//! can produce.
//!
//! During every phase a probe asks `info` every 20 ms, and sends a `pause` and then a `resume`
//! (each an acknowledged `get`) every 250 ms (`-- --control-probe-ms N`; 0: never), and times
//! each reply from its `get`. The real-time factor
//! leaves out the time the probe held the daemon paused (from the `pause` reply to the
//! `resume` reply).
//!
//! For each phase: the real-time factor over the phase (simulated time over wall time, from
//! the ticks and times of the `stats` messages and their arrival), the loop's own `rtf` figure
//! (median over the phase's `stats`), step lateness (median of the p50 and of the p99 of each
//! `stats` message's 1024-step window, and the worst p99), missed deadlines, and what came of
//! the flood: puts sent, `applied` events, refusals (the queue-full ones counted apart; a
//! summary event counts for the refusals it reports) and the `rejected` events published.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use particled::daemon::bus::{free_loopback_port, loopback_config, msgpack};
use particled::daemon::config::{Priority, Settings};
use particled::daemon::{Daemon, DaemonConfig};
use particled::headless::load_scene;
use particled::protocol::{
    self, ControlCmd, Event, EventKind, ForceCmd, ParamCmd, Stats, WireValue,
};
use zenoh::qos::CongestionControl;

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// What the flood sends.
#[derive(Clone, Copy, PartialEq)]
enum Flood {
    Quiet,
    CpuLoad,
    Drags,
    DragsAndParams,
}

impl Flood {
    fn name(self) -> &'static str {
        match self {
            Flood::Quiet => "quiet",
            Flood::CpuLoad => "CPU load",
            Flood::Drags => "drag flood",
            Flood::DragsAndParams => "drag + param flood",
        }
    }

    fn arg(self) -> &'static str {
        match self {
            Flood::Quiet => "quiet",
            Flood::CpuLoad => "cpu",
            Flood::Drags => "drags",
            Flood::DragsAndParams => "drags+params",
        }
    }

    fn from_arg(arg: &str) -> Flood {
        match arg {
            "cpu" => Flood::CpuLoad,
            "drags" => Flood::Drags,
            "drags+params" => Flood::DragsAndParams,
            _ => Flood::Quiet,
        }
    }
}

/// One phase's figures.
struct Figures {
    rtf_measured: f64,
    rtf_running: f64,
    rtf_reported: f64,
    late_p50: f64,
    late_p99: f64,
    late_p99_worst: f64,
    step_p99: f64,
    missed: u64,
    ticks: u64,
    wall: f64,
    puts: u64,
    applied: u64,
    rejected_full: u64,
    rejected_other: u64,
    rejected_events: u64,
    probes: Probes,
}

/// The probe's reply times, in microseconds, and the wall time it held the daemon paused.
#[derive(Clone, Default)]
struct Probes {
    info_us: Vec<f64>,
    pause_us: Vec<f64>,
    resume_us: Vec<f64>,
    failed: u64,
    paused: Duration,
}

#[derive(Default)]
struct EventCounts {
    applied: AtomicU64,
    rejected_full: AtomicU64,
    rejected_other: AtomicU64,
    rejected_events: AtomicU64,
}

fn main() {
    let mut seconds = 5.0;
    let mut client = None;
    let mut client_nice = None;
    let mut spin_margin_us = None;
    let mut priority = Priority::Normal;
    let mut python = false;
    let mut control_probe_ms = 250u64;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seconds" => {
                seconds = args
                    .next()
                    .and_then(|s| s.parse().ok())
                    .expect("--seconds takes a number");
            }
            // Run the flooding client at this niceness, to tell the daemon's own cost from the
            // CPU the client takes on a small machine.
            "--client-nice" => {
                client_nice = Some(
                    args.next()
                        .and_then(|n| n.parse().ok())
                        .expect("--client-nice takes a number"),
                );
            }
            // The daemon's pacing.spin_margin_us.
            "--spin-margin-us" => {
                spin_margin_us = Some(
                    args.next()
                        .and_then(|n| n.parse().ok())
                        .expect("--spin-margin-us takes a number"),
                );
            }
            // The daemon's pacing.priority.
            "--priority" => {
                priority = match args.next().as_deref() {
                    Some("realtime") => Priority::Realtime,
                    Some("normal") => Priority::Normal,
                    other => panic!("--priority takes normal or realtime, got {other:?}"),
                };
            }
            // A Python flooding client.
            "--python" => python = true,
            // How often the probe sends a pause and a resume (0: never).
            "--control-probe-ms" => {
                control_probe_ms = args
                    .next()
                    .and_then(|n| n.parse().ok())
                    .expect("--control-probe-ms takes a number");
            }
            // The flooding client: `--flood-client PORT SIM MODE`.
            "--flood-client" => {
                let port: u16 = args.next().and_then(|p| p.parse().ok()).expect("a port");
                let sim = args.next().expect("a sim name");
                let mode = Flood::from_arg(&args.next().expect("a mode"));
                client = Some((port, sim, mode));
            }
            _ => {}
        }
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    match client {
        Some((_, _, Flood::CpuLoad)) => burn(seconds),
        Some((port, sim, mode)) => runtime.block_on(flood(port, &sim, mode, seconds)),
        None => runtime.block_on(run(Options {
            seconds,
            client_nice,
            spin_margin_us,
            priority,
            python,
            control_probe: Duration::from_millis(control_probe_ms),
        })),
    }
}

/// The CPU load: spins one core for `seconds`, sends nothing (prints 0 puts).
fn burn(seconds: f64) {
    let started = Instant::now();
    let mut x = 0u64;
    while started.elapsed().as_secs_f64() < seconds {
        for _ in 0..10_000 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
    }
    std::hint::black_box(x);
    println!("0");
}

/// The flooding client: sends for `seconds`, then prints how many puts it sent.
async fn flood(port: u16, sim: &str, mode: Flood, seconds: f64) {
    let keys = protocol::KeySpace::new("particled", sim).expect("keys");
    let session = zenoh::open(loopback_config(0, &[port]).expect("config"))
        .await
        .expect("flooding client");
    let force = session
        .declare_publisher(keys.force().to_string())
        .encoding(msgpack())
        .congestion_control(CongestionControl::Block)
        .await
        .expect("force publisher");
    let param = session
        .declare_publisher(keys.param().to_string())
        .encoding(msgpack())
        .congestion_control(CongestionControl::Block)
        .await
        .expect("param publisher");
    let started = Instant::now();
    let (mut i, mut sent) = (0u64, 0u64);
    while started.elapsed().as_secs_f64() < seconds {
        i += 1;
        let angle = i as f64 * 1e-3;
        let drag = ForceCmd::Drag {
            id: "mouse".into(),
            particle: 0,
            target: [0.1 * angle.cos(), 0.01 * angle.sin(), 0.0],
            stiffness: 100.0,
            damping_ratio: 1.0,
            client: None,
            ttl_ms: None,
        };
        if force.put(protocol::encode(&drag)).await.is_ok() {
            sent += 1;
        }
        if mode == Flood::DragsAndParams {
            let kd = if i % 2 == 0 { 1.0 } else { 1.0 + 1e-9 };
            let set = ParamCmd::Set {
                values: [("air.kd".to_string(), WireValue::Float(kd))].into(),
            };
            if param.put(protocol::encode(&set)).await.is_ok() {
                sent += 1;
            }
        }
    }
    println!("{sent}");
    let _ = session.close().await;
}

/// How the bench runs.
struct Options {
    seconds: f64,
    client_nice: Option<i32>,
    spin_margin_us: Option<u64>,
    priority: Priority,
    python: bool,
    control_probe: Duration,
}

/// The Python that runs `benches/python_flood.py`.
fn python() -> std::path::PathBuf {
    match std::env::var_os("PARTICLED_PYTHON").filter(|p| !p.is_empty()) {
        Some(p) => p.into(),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"),
    }
}

/// One acknowledged `get` on `key`: the time to its reply, or `None` without an ok reply.
async fn ask(session: &zenoh::Session, key: &str, payload: Option<Vec<u8>>) -> Option<Duration> {
    let started = Instant::now();
    let mut get = session
        .get(key)
        .priority(zenoh::qos::Priority::InteractiveHigh)
        .timeout(Duration::from_secs(2));
    if let Some(payload) = payload {
        get = get.payload(payload).encoding(msgpack());
    }
    let replies = get.await.ok()?;
    let reply = replies.recv_async().await.ok()?;
    reply.result().ok()?;
    Some(started.elapsed())
}

/// Asks `info` every 20 ms, and sends `pause` and then `resume` every `control` (none when
/// zero), until `stop` is set.
async fn probe(
    session: zenoh::Session,
    keys: protocol::KeySpace,
    control: Duration,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> Probes {
    let mut probes = Probes::default();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    let pause = protocol::encode(&ControlCmd::Pause {});
    let resume = protocol::encode(&ControlCmd::Resume {});
    let mut tick = tokio::time::interval(Duration::from_millis(20));
    let mut last_pause = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        tick.tick().await;
        match ask(&session, keys.info(), None).await {
            Some(d) => probes.info_us.push(us(d)),
            None => probes.failed += 1,
        }
        if control.is_zero() || last_pause.elapsed() < control {
            continue;
        }
        last_pause = Instant::now();
        let Some(d) = ask(&session, keys.control(), Some(pause.clone())).await else {
            probes.failed += 1;
            continue;
        };
        probes.pause_us.push(us(d));
        let paused_at = Instant::now();
        // Resume until it is acknowledged: a paused daemon would spoil the phase.
        loop {
            if let Some(d) = ask(&session, keys.control(), Some(resume.clone())).await {
                probes.resume_us.push(us(d));
                break;
            }
            probes.failed += 1;
        }
        probes.paused += paused_at.elapsed();
    }
    probes
}

async fn run(options: Options) {
    let Options {
        seconds,
        client_nice,
        spin_margin_us,
        priority,
        python: use_python,
        control_probe,
    } = options;
    let scene = load_scene(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/particle_on_line.toml"),
    )
    .expect("scene");
    let dt = scene.dt;
    let mut settings = Settings::default();
    if let Some(us) = spin_margin_us {
        settings.pacing.spin_margin_us = us;
    }
    settings.pacing.priority = priority;
    let spin = settings.pacing.spin_margin_us;
    let (capacity, per_step) = (
        settings.commands.queue_capacity,
        settings.commands.max_per_step,
    );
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
    let watcher = zenoh::open(loopback_config(0, &[port]).expect("config"))
        .await
        .expect("watching client");

    let stats: Arc<Mutex<Vec<(Instant, Stats)>>> = Arc::default();
    let sink = stats.clone();
    let _stats_sub = watcher
        .declare_subscriber(keys.stats())
        .callback(move |s| {
            if let Ok(st) = protocol::decode::<Stats>(&s.payload().to_bytes()) {
                sink.lock().unwrap().push((Instant::now(), st));
            }
        })
        .await
        .expect("stats subscriber");
    let counts: Arc<EventCounts> = Arc::default();
    let counts_in = counts.clone();
    let _events_sub = watcher
        .declare_subscriber(keys.events())
        .callback(move |s| {
            let Ok(event) = protocol::decode::<Event>(&s.payload().to_bytes()) else {
                return;
            };
            let full = event
                .reason
                .as_deref()
                .is_some_and(|r| r.contains("queue is full"));
            // A summary event stands for the refusals it counts.
            let refusals = event
                .detail
                .as_ref()
                .and_then(|d| d.get("suppressed"))
                .and_then(|n| n.as_u64())
                .unwrap_or(1);
            let (counter, n) = match (event.kind, full) {
                (EventKind::Applied, _) => (&counts_in.applied, 1),
                (EventKind::Rejected, true) => (&counts_in.rejected_full, refusals),
                (EventKind::Rejected, false) => (&counts_in.rejected_other, refusals),
                _ => return,
            };
            counter.fetch_add(n, Ordering::Relaxed);
            if event.kind == EventKind::Rejected {
                counts_in.rejected_events.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .expect("events subscriber");
    tokio::time::sleep(Duration::from_millis(1500)).await;

    let mut results = Vec::new();
    for flood in [
        Flood::Quiet,
        Flood::CpuLoad,
        Flood::Drags,
        Flood::DragsAndParams,
    ] {
        stats.lock().unwrap().clear();
        for c in [
            &counts.applied,
            &counts.rejected_full,
            &counts.rejected_other,
            &counts.rejected_events,
        ] {
            c.store(0, Ordering::Relaxed);
        }
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let prober = tokio::spawn(probe(
            watcher.clone(),
            keys.clone(),
            control_probe,
            stop.clone(),
        ));
        let child = (flood != Flood::Quiet).then(|| {
            let (program, script): (std::path::PathBuf, Option<std::path::PathBuf>) = if use_python
                && flood != Flood::CpuLoad
            {
                let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/python_flood.py");
                (python(), Some(script))
            } else {
                (std::env::current_exe().expect("this program"), None)
            };
            let mut command = match client_nice {
                Some(n) => {
                    let mut c = std::process::Command::new("nice");
                    c.args(["-n", &n.to_string()]).arg(&program);
                    c
                }
                None => std::process::Command::new(&program),
            };
            match script {
                Some(script) => command.arg(script).args([
                    &port.to_string(),
                    daemon.name(),
                    flood.arg(),
                    &seconds.to_string(),
                ]),
                None => command
                    .args([
                        "--flood-client",
                        &port.to_string(),
                        daemon.name(),
                        flood.arg(),
                    ])
                    .args(["--seconds", &seconds.to_string()]),
            };
            command
                .stdout(std::process::Stdio::piped())
                .spawn()
                .unwrap_or_else(|e| panic!("the flooding client {program:?} starts: {e}"))
        });
        let puts = match child {
            Some(child) => tokio::task::spawn_blocking(move || {
                let out = child.wait_with_output().expect("the flooding client ends");
                String::from_utf8_lossy(&out.stdout)
                    .trim()
                    .parse::<u64>()
                    .expect("the flooding client prints its count")
            })
            .await
            .expect("joined"),
            None => {
                tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
                0
            }
        };
        stop.store(true, Ordering::Relaxed);
        let probes = prober.await.expect("the probe ends");
        // Let the queue drain and the last events and stats arrive.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let phase = stats.lock().unwrap().clone();
        results.push((flood, figures(&phase, puts, &counts, probes)));
    }

    println!(
        "particle_on_line at {:.0} Hz (dt = {dt} s, rtf target 1), {seconds} s per phase; \
         queue_capacity {capacity}, max_per_step {per_step}, spin margin {spin} us, \
         priority {priority:?}; flooding client {} at nice {}",
        1.0 / dt,
        if use_python { "python" } else { "rust" },
        client_nice.unwrap_or(0)
    );
    let row = |label: &str, cell: &dyn Fn(&Figures) -> String| {
        let mut line = format!("{label:<40}");
        for (_, f) in &results {
            line.push_str(&format!("{:>20}", cell(f)));
        }
        println!("{line}");
    };
    let mut header = format!("{:<40}", "");
    for (flood, _) in &results {
        header.push_str(&format!("{:>20}", flood.name()));
    }
    println!("{header}");
    row("rtf, sim time / wall time over phase", &|f| {
        format!("{:.4}", f.rtf_measured)
    });
    row("rtf, leaving out probe pauses", &|f| {
        format!("{:.4}", f.rtf_running)
    });
    row("rtf the loop reports (median)", &|f| {
        format!("{:.4}", f.rtf_reported)
    });
    row("ticks / wall s (1/dt = 1000)", &|f| {
        format!("{:.0}", f.ticks as f64 / f.wall)
    });
    row("step lateness p50, us (median)", &|f| {
        format!("{:.1}", f.late_p50)
    });
    row("step lateness p99, us (median)", &|f| {
        format!("{:.1}", f.late_p99)
    });
    row("step lateness p99, us (worst window)", &|f| {
        format!("{:.1}", f.late_p99_worst)
    });
    row("step compute p99, us (median)", &|f| {
        format!("{:.1}", f.step_p99)
    });
    row("missed deadlines", &|f| format!("{}", f.missed));
    row("puts sent by the flood", &|f| format!("{}", f.puts));
    row("puts sent per second", &|f| {
        format!("{:.0}", f.puts as f64 / f.wall)
    });
    row("applied events", &|f| format!("{}", f.applied));
    row("rejected: queue full", &|f| format!("{}", f.rejected_full));
    row("rejected: other", &|f| format!("{}", f.rejected_other));
    row("rejected events published", &|f| {
        format!("{}", f.rejected_events)
    });

    let probe_row = |label: &str, pick: &dyn Fn(&Probes) -> &Vec<f64>, q: f64| {
        row(label, &|f| {
            format!("{:.0}", quantile(&sorted(pick(&f.probes).clone()), q))
        })
    };
    probe_row("info reply p50, us", &|p| &p.info_us, 0.5);
    probe_row("info reply p99, us", &|p| &p.info_us, 0.99);
    probe_row("pause reply p50, us", &|p| &p.pause_us, 0.5);
    probe_row("pause reply p99, us", &|p| &p.pause_us, 0.99);
    probe_row("resume reply p99, us", &|p| &p.resume_us, 0.99);
    row("probes (info + pause), failed", &|f| {
        format!(
            "{} + {}, {}",
            f.probes.info_us.len(),
            f.probes.pause_us.len(),
            f.probes.failed
        )
    });

    let _ = watcher.close().await;
    daemon.shutdown().await.expect("shutdown");
}

fn figures(phase: &[(Instant, Stats)], puts: u64, counts: &EventCounts, probes: Probes) -> Figures {
    let (first_at, first) = phase.first().expect("stats arrived");
    let (last_at, last) = phase.last().expect("stats arrived");
    let wall = last_at.duration_since(*first_at).as_secs_f64();
    let reported = sorted(phase.iter().map(|(_, s)| s.rtf).collect());
    let p50 = sorted(phase.iter().map(|(_, s)| s.late_us.p50).collect());
    let p99 = sorted(phase.iter().map(|(_, s)| s.late_us.p99).collect());
    let step = sorted(phase.iter().map(|(_, s)| s.step_us.p99).collect());
    Figures {
        rtf_measured: (last.t - first.t) / wall,
        rtf_running: (last.t - first.t) / (wall - probes.paused.as_secs_f64()),
        rtf_reported: quantile(&reported, 0.5),
        late_p50: quantile(&p50, 0.5),
        late_p99: quantile(&p99, 0.5),
        late_p99_worst: p99.last().copied().unwrap_or(f64::NAN),
        step_p99: quantile(&step, 0.5),
        missed: last.missed - first.missed,
        ticks: last.tick - first.tick,
        wall,
        puts,
        applied: counts.applied.load(Ordering::Relaxed),
        rejected_full: counts.rejected_full.load(Ordering::Relaxed),
        rejected_other: counts.rejected_other.load(Ordering::Relaxed),
        rejected_events: counts.rejected_events.load(Ordering::Relaxed),
        probes,
    }
}
