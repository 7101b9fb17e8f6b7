//! The stats publisher: the stepping thread's figures, the queue's and the states', on
//! `P/stats` at a fixed period while somebody listens.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use zenoh::pubsub::Publisher;

use super::matching;
use crate::daemon::stepper::sync::lock;
use crate::daemon::stepper::{Admission, Shared};
use crate::protocol;

/// How long the stats publisher waits for the stepping thread to compute the energy it
/// asked for: more than a paused loop's poll (20 ms), less than a stats period.
const ENERGY_PATIENCE: Duration = Duration::from_millis(40);

/// Publishes `Stats` at `period` when somebody listens.
pub(super) async fn publish_stats(
    publisher: Publisher<'static>,
    shared: Arc<Shared>,
    admission: Arc<Admission>,
    period: Duration,
) {
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        interval.tick().await;
        // Ask for a fresh energy figure; it is computed between steps.
        shared.energy_wanted.store(true, Ordering::Relaxed);
        if !matching(&publisher).await {
            continue;
        }
        // Wait for it (the next step boundary, or the paused loop's next poll), so that the
        // energy sent is this moment's, not the last round's: a state that blew up to
        // megajoules must not go out beside the energy it had before.
        let asked = tokio::time::Instant::now();
        let patience = (period / 2).min(ENERGY_PATIENCE);
        while shared.energy_wanted.load(Ordering::Relaxed) && asked.elapsed() < patience {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        let mut stats = lock(&shared.board).stats();
        stats.queue = Some(admission.figures());
        stats.states = Some(protocol::StateCounts {
            published: shared.states_published.load(Ordering::Relaxed),
            skipped: shared.states_skipped.load(Ordering::Relaxed),
        });
        if let Err(e) = publisher.put(protocol::encode(&stats)).await {
            tracing::warn!("stats not published: {e}");
        }
    }
}
