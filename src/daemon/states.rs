//! The state publisher: takes the newest good state from the stepping thread's hand-over
//! when one is due and somebody listens, and sends it on `P/state` (arrays of `[x, y, z]`)
//! and `P/state/packed` (little-endian binaries), in whichever encodings have subscribers.

use std::sync::Arc;
use std::time::Duration;

use zenoh::pubsub::Publisher;

use super::node::matching;
use super::protocol;
use super::stepper::{Inbox, Shared};

/// The two encodings of the states: `P/state` (arrays of `[x, y, z]`) and `P/state/packed`
/// (little-endian binaries, the addition `state.packed`).
pub(super) struct StatePublishers {
    pub plain: Publisher<'static>,
    pub packed: Publisher<'static>,
}

/// Publishes the newest state at most once per `period`, in each encoding somebody listens
/// to, and asks the stepping thread for nothing while nobody does. When a state is due it
/// asks for the next good one and encodes it from its own slot of the hand-over, which the
/// stepping thread never waits for: a state is at most one step old when it goes out, and
/// the steps in between are skipped, not queued.
pub(super) async fn publish_state(
    publishers: StatePublishers,
    shared: Arc<Shared>,
    period: Duration,
    velocities: bool,
) {
    let mut inbox = Inbox::default();
    let mut sent = u64::MAX;
    let mut last = tokio::time::Instant::now() - period;
    let (mut plain, mut packer) = (Vec::new(), protocol::Packer::default());
    loop {
        // Within a quarter period of due counts as due: the timer's millisecond granularity
        // would otherwise add a whole millisecond to half the states at high rates.
        let due = last + period - period / 4;
        if tokio::time::Instant::now() < due {
            tokio::time::sleep_until(due).await;
        }
        let to_plain = matching(&publishers.plain).await;
        let to_packed = matching(&publishers.packed).await;
        if !to_plain && !to_packed {
            tokio::time::sleep(period).await;
            continue;
        }
        plain.clear();
        let packed = {
            let frame = inbox.next(&shared.states).await;
            if frame.version == sent {
                continue;
            }
            sent = frame.version;
            if to_plain {
                if let Err(e) = protocol::encode_into(&frame.view(velocities), &mut plain) {
                    tracing::error!("state not encoded: {e}");
                    plain.clear();
                }
            }
            let v = velocities.then_some(&frame.v[..]);
            match to_packed.then(|| packer.encode(frame.tick, frame.t, &frame.x, v)) {
                Some(Ok(bytes)) => Some(bytes.to_vec()),
                Some(Err(e)) => {
                    tracing::error!("packed state not encoded: {e}");
                    None
                }
                None => None,
            }
        };
        last = tokio::time::Instant::now();
        if !plain.is_empty() {
            if let Err(e) = publishers.plain.put(plain.clone()).await {
                tracing::warn!("state not published: {e}");
            }
        }
        if let Some(packed) = packed {
            if let Err(e) = publishers.packed.put(packed).await {
                tracing::warn!("packed state not published: {e}");
            }
        }
    }
}
