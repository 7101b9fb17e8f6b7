//! The state publisher: takes the newest good state from the stepping thread's hand-over
//! when one is due and somebody listens, and sends it on `P/state` (arrays of `[x, y, z]`)
//! and `P/state/packed` (little-endian binaries), in whichever encodings have subscribers.

use std::sync::atomic::Ordering;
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

/// Publishes a state at most once per `period`, in each encoding somebody listens to, and
/// asks the stepping thread for nothing while nobody does. It tells the hand-over when the
/// next state is due; the first step to end after that hands its state over, and the state
/// is encoded from the publisher's own slot, which the stepping thread never waits for. A
/// state goes out as soon as its step ends, and the steps in between are skipped, not
/// queued.
pub(super) async fn publish_state(
    publishers: StatePublishers,
    shared: Arc<Shared>,
    period: Duration,
    velocities: bool,
) {
    let mut inbox = Inbox::default();
    let mut sent = u64::MAX;
    // States are due on a fixed schedule, one period apart, not a period after the last one
    // went out: a publisher woken late (encoding, a busy core) would otherwise push every
    // later due time back, past the step that should have answered it, and skip a state.
    let mut due = tokio::time::Instant::now();
    let (mut plain, mut packer) = (Vec::new(), protocol::Packer::default());
    loop {
        let to_plain = matching(&publishers.plain).await;
        let to_packed = matching(&publishers.packed).await;
        if !to_plain && !to_packed {
            tokio::time::sleep(period).await;
            due = tokio::time::Instant::now();
            continue;
        }
        // A step that ends within a quarter period before its due time counts: steps land
        // where they land, and waiting for the one after the exact time would halve the
        // rate when states are published about as often as steps are taken.
        let asked = due - period / 4;
        due += period;
        // Far behind (a pause, a stall): the schedule starts again from now, without a burst.
        let now = tokio::time::Instant::now();
        if due + period < now {
            let behind = (now - due).as_nanos() / period.as_nanos().max(1);
            shared
                .states_skipped
                .fetch_add(behind as u64, Ordering::Relaxed);
            due = now;
        }
        plain.clear();
        let packed = {
            let frame = inbox.next(&shared.states, asked).await;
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
        if !plain.is_empty() || packed.is_some() {
            shared.states_published.fetch_add(1, Ordering::Relaxed);
        }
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
