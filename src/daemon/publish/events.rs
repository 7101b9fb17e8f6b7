//! The events publisher: every outcome on `P/events` in the order it was queued, never
//! dropped, and the summaries of counted refusals as their windows close.

use std::sync::Arc;

use tokio::sync::mpsc;
use zenoh::pubsub::Publisher;

use crate::daemon::intake::rejections::Rejections;
use crate::daemon::stepper::sync::lock;
use crate::daemon::stepper::Shared;
use crate::protocol::{self, Event};

/// Publishes events in order, and the summaries of counted refusals as their windows close.
pub(super) async fn publish_events(
    publisher: Publisher<'static>,
    mut events: mpsc::UnboundedReceiver<Event>,
    rejections: Arc<Rejections>,
    shared: Arc<Shared>,
) {
    let mut windows = tokio::time::interval(rejections.window());
    windows.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        // Queued events first: a summary never overtakes the refusals admitted before it.
        let batch = tokio::select! {
            biased;
            event = events.recv() => match event {
                Some(event) => vec![event],
                None => break,
            },
            _ = windows.tick() => {
                let closed = rejections.flush(std::time::Instant::now());
                if closed.is_empty() {
                    continue;
                }
                let (tick, t) = {
                    let frame = lock(&shared.frame);
                    (frame.tick, frame.t)
                };
                closed.iter().map(|s| s.event(tick, t)).collect()
            }
        };
        for event in batch {
            if let Err(e) = publisher.put(protocol::encode(&event)).await {
                tracing::warn!("event not published: {e}");
            }
        }
    }
}
