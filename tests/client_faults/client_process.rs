//! A client in another process: `scripts/drag.py --client NAME` holding a mouse spring, killed
//! (released at once) or frozen (released when its lease expires).

use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::python;
use crate::common_daemon::{Events, Rig, TIMEOUT};
use crate::{detail, drag_of, root, within_for};
use particled::daemon::bus::loopback_endpoint;
use particled::protocol::{Event, EventKind, ForceCmd};
use serde_json::json;

/// Kill to release: the socket closes with the process.
const KILL_BOUND: Duration = Duration::from_secs(3);
/// Freeze to release: the client's default lease (10 s) after its last keep-alive (every
/// 2.5 s), with slack either side for a loaded machine.
const FROZEN_RANGE: (Duration, Duration) = (Duration::from_millis(6500), Duration::from_secs(13));

/// `scripts/drag.py --client NAME` holding a mouse spring; killed when dropped.
struct DragScript {
    child: Child,
    log: PathBuf,
}

impl DragScript {
    fn spawn(port: u16, sim: &str, client: &str, id: &str) -> DragScript {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let log = std::env::temp_dir().join(format!(
            "particled-client-faults-{}-{client}-{nanos}.log",
            std::process::id()
        ));
        let out = std::fs::File::create(&log).expect("create the script's log");
        let err = out.try_clone().expect("share the log");
        let endpoint = loopback_endpoint(port);
        let child = Command::new(python())
            .arg("scripts/drag.py")
            .args(["--connect", &endpoint, "--mode", "client", "--sim", sim])
            .args(["--client", client, "--id", id])
            .args(["--target", "0,0.5,0", "--stiffness", "50"])
            .current_dir(root())
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run scripts/drag.py with {:?}: {e}", python()));
        DragScript { child, log }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Panics with the script's output if it has exited.
    fn assert_running(&mut self) {
        if let Some(status) = self.child.try_wait().expect("poll the script") {
            panic!("drag.py exited early ({status}):\n{}", self.log());
        }
    }

    /// Waits until the daemon holds the script's spring.
    async fn wait_for_force(&mut self, rig: &Rig, id: &str, client: &str) -> ForceCmd {
        let start = Instant::now();
        loop {
            self.assert_running();
            let snap = rig.snapshot().await;
            if let Some(force) = drag_of(&snap, id) {
                assert_eq!(force.client(), Some(client), "{force:?}");
                return force.clone();
            }
            assert!(
                start.elapsed() < Duration::from_secs(15),
                "drag.py's force never arrived:\n{}",
                self.log()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Sends a signal with kill(1) (the crate has no libc binding of its own).
    fn signal(&self, name: &str) {
        let status = Command::new("kill")
            .args([format!("-{name}"), self.pid().to_string()])
            .status()
            .expect("run kill");
        assert!(status.success(), "kill -{name} {}", self.pid());
    }
}

impl Drop for DragScript {
    fn drop(&mut self) {
        // SIGKILL ends a stopped process too.
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.log);
    }
}

/// Polls the snapshot until force `id` is gone; the instant it was first seen gone.
async fn force_gone(rig: &Rig, id: &str, limit: Duration) -> Instant {
    let start = Instant::now();
    loop {
        let snap = rig.snapshot().await;
        if drag_of(&snap, id).is_none() {
            return Instant::now();
        }
        assert!(
            start.elapsed() < limit,
            "force {id} still held after {limit:?}"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// The `released` event for `client`, and when it arrived (to within the polling period;
/// polled, because `Events` waits at most `TIMEOUT` for one event).
async fn released(events: &Events, client: &str, limit: Duration) -> (Instant, Event) {
    within_for(limit, "a released event", async {
        loop {
            let found = events.pending().into_iter().find(|e| {
                e.kind == EventKind::Released && detail(e, "client") == Some(&json!(client))
            });
            if let Some(event) = found {
                return (Instant::now(), event);
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_client_s_force_is_released_at_once() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    let mut script = DragScript::spawn(rig.port, rig.daemon.name(), "victim", "grab");
    let force = script.wait_for_force(&rig, "grab", "victim").await;
    assert_eq!(
        force,
        ForceCmd::Drag {
            id: "grab".into(),
            particle: 0,
            target: [0.0, 0.5, 0.0],
            stiffness: 50.0,
            damping_ratio: 1.0,
            client: Some("victim".into()),
            ttl_ms: None,
        }
    );

    let killed = Instant::now();
    script.child.kill().expect("SIGKILL");
    let status = script.child.wait().expect("reap the script");
    assert_eq!(status.signal(), Some(9), "killed, not exited: {status}");
    let (gone, (event_at, event)) = tokio::join!(
        force_gone(&rig, "grab", KILL_BOUND + TIMEOUT),
        released(&events, "victim", KILL_BOUND + TIMEOUT)
    );
    let (gone, event_at) = (gone - killed, event_at - killed);
    eprintln!(
        "SIGKILL to release: force gone from the snapshot after {gone:?}, \
         released event after {event_at:?}"
    );
    assert!(gone <= KILL_BOUND, "force held {gone:?} after the kill");
    assert!(
        event_at <= KILL_BOUND,
        "released event {event_at:?} after the kill"
    );
    assert_eq!(detail(&event, "ids"), Some(&json!(["grab"])));
    assert!(event.reason.unwrap_or_default().contains("victim"));
    assert!(rig.snapshot().await.forces.is_empty());

    rig.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frozen_client_s_force_is_released_when_its_lease_expires() {
    let rig = Rig::start(true).await;
    let events = rig.events().await;
    let mut script = DragScript::spawn(rig.port, rig.daemon.name(), "sleeper", "hold");
    script.wait_for_force(&rig, "hold", "sleeper").await;

    let frozen = Instant::now();
    script.signal("STOP");
    let limit = FROZEN_RANGE.1 + TIMEOUT;
    let (gone, (event_at, event)) = tokio::join!(
        force_gone(&rig, "hold", limit),
        released(&events, "sleeper", limit)
    );
    let (gone, event_at) = (gone - frozen, event_at - frozen);
    eprintln!(
        "SIGSTOP to release (the client's 10 s lease): force gone after {gone:?}, \
         released event after {event_at:?}"
    );
    assert!(
        (FROZEN_RANGE.0..=FROZEN_RANGE.1).contains(&gone),
        "a frozen client's force went after {gone:?}, expected the lease ({FROZEN_RANGE:?})"
    );
    assert!(
        event_at <= FROZEN_RANGE.1,
        "released event after {event_at:?}"
    );
    assert_eq!(detail(&event, "ids"), Some(&json!(["hold"])));

    rig.shutdown().await;
}
