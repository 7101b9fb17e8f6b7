//! A scene with a constraint through the daemon: its parameters in `info` and settable, a
//! mouse spring pulling against it, and the constraint force in the stats.

use std::path::Path;

use crate::common_daemon::{within, Rig};
use crate::set_params;
use particled::daemon::config::Settings;
use particled::protocol::{self, Code, ControlCmd, ForceCmd, Stats, WireValue};

fn constrained() -> particled::sim::Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/scenes/particle_on_line_constrained.toml");
    particled::headless::load_scene(&path).expect("the shipped scene loads")
}

/// A mouse spring pulls the particle towards (0.5, 0.3): the constraint cancels the pull's
/// off-axis part exactly (k (0.3 - y) = 30 N, since nothing moves off the axis), so the
/// particle slides along the axis and never leaves it, and the stats carry that force.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mouse_spring_pulls_against_the_constraint_and_the_stats_carry_its_force() {
    let mut settings = Settings::default();
    settings.publish.stats_hz = 50.0;
    let rig = Rig::start_scene(settings, constrained(), true).await;
    let info = rig.info().await;
    for addition in [
        "stats.constraints",
        "stats.constraints.drift",
        "events.warning",
    ] {
        assert!(
            info.additions.iter().any(|a| a == addition),
            "{addition} in {:?}",
            info.additions
        );
    }
    let names: Vec<&str> = info.params.iter().map(|p| p.name.as_str()).collect();
    for name in ["constraints.ks", "constraints.kd", "rail.alpha"] {
        assert!(names.contains(&name), "{name} in {names:?}");
    }
    let stats = rig.stats().await;
    rig.force(&ForceCmd::Drag {
        id: "mouse".into(),
        particle: 0,
        target: [0.5, 0.3, 0.0],
        stiffness: 100.0,
        damping_ratio: 1.0,
        client: None,
        ttl_ms: None,
    })
    .await
    .expect("the drag is applied");
    const STEPS: u64 = 60; // one second at 60 Hz
    rig.control(ControlCmd::Step { n: STEPS })
        .await
        .expect("the steps run");
    let snap = rig.snapshot().await;
    assert_eq!(snap.tick, STEPS);
    let [x, y, z] = snap.x[0];
    assert!(
        y.abs() < 1e-6 && z.abs() < 1e-9,
        "off the axis: {:?}",
        snap.x[0]
    );
    assert!(x > 0.1 && x < 0.5, "slid towards the target: {x}");
    let constraints = within("stats after the steps", async {
        loop {
            let sample = stats.recv_async().await.expect("stats");
            let stats: Stats = protocol::decode(&sample.payload().to_bytes()).expect("Stats");
            if stats.tick == STEPS {
                return stats.constraints.expect("stats.constraints");
            }
        }
    })
    .await;
    assert!(
        (constraints.force - 30.0).abs() < 1e-3,
        "the constraint force cancels the pull's 30 N across the axis: {constraints:?}"
    );
    assert_eq!(constraints.degraded, 0);
    // A line is linear: the constraint force holds it exactly, with nothing to project.
    assert_eq!(
        (constraints.drift, constraints.projection_passes),
        (0.0, 0),
        "{constraints:?}"
    );
    rig.shutdown().await;
}

/// The constraint's parameters are set at run time like any other, and a bad value is refused
/// and changes nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_constraint_parameters_are_set_at_run_time_and_bad_ones_are_refused() {
    let rig = Rig::start_scene(Settings::default(), constrained(), true).await;
    rig.param(&set_params(&[
        ("constraints.ks", WireValue::Float(100.0)),
        ("rail.alpha", WireValue::Float(1e-3)),
    ]))
    .await
    .expect("applied");
    let bad = rig
        .param(&set_params(&[("rail.alpha", WireValue::Float(-1.0))]))
        .await
        .expect_err("a negative compliance");
    assert_eq!(bad.code, Code::OutOfRange, "{bad:?}");
    let snap = rig.snapshot().await;
    assert_eq!(snap.params["constraints.ks"], WireValue::Float(100.0));
    assert_eq!(snap.params["rail.alpha"], WireValue::Float(1e-3));
    rig.shutdown().await;
}
