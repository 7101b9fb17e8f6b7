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
        // Ask for a fresh energy figure for the next round; it is computed between steps.
        shared.energy_wanted.store(true, Ordering::Relaxed);
        if !matching(&publisher).await {
            continue;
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
