//! The daemon end to end: started in-process through `Daemon::spawn`, on loopback Zenoh, with
//! a client session of the test's own. This file holds the scene's constants and the helpers
//! the modules share; the tests are in the modules, by theme.

#[path = "../common_daemon/mod.rs"]
mod common_daemon;

mod blowups;
mod constraints;
mod control;
mod forces;
mod identity;
mod load;
mod packed;
mod publishing;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use particled::protocol::{ForceCmd, ParamCmd, WireValue};

/// The scene's step.
const DT: f64 = 0.001;
/// particle_on_line: unit mass, penalty k = 1000 and kd = 20 across the line, air drag kd = 1.
const MASS: f64 = 1.0;
const PENALTY_K: f64 = 1000.0;
const DAMPING: f64 = 20.0 + 1.0;

fn values(pairs: &[(&str, WireValue)]) -> BTreeMap<String, WireValue> {
    pairs
        .iter()
        .map(|(name, value)| (name.to_string(), value.clone()))
        .collect()
}

fn set_params(pairs: &[(&str, WireValue)]) -> ParamCmd {
    ParamCmd::Set {
        values: values(pairs),
    }
}

fn constant(id: &str, particles: Vec<u32>, force: [f64; 3], client: Option<&str>) -> ForceCmd {
    ForceCmd::Set {
        id: id.into(),
        particles,
        force,
        client: client.map(Into::into),
    }
}

/// Polls `f` every few milliseconds until it returns something, for at most `limit`.
async fn eventually<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(out) = f() {
            return out;
        }
        assert!(start.elapsed() < limit, "timed out after {limit:?}: {what}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}
