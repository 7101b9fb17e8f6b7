//! The state publisher: takes the newest good state from the stepping thread's hand-over
//! when one is due and somebody listens, and sends it on `P/state` (arrays of `[x, y, z]`),
//! `P/state/packed` (little-endian `f64` binaries) and `P/state/packed/f32`, in whichever
//! encodings have subscribers.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use zenoh::pubsub::Publisher;

use super::matching;
use crate::daemon::stepper::{Inbox, Shared};
use crate::protocol::{self, Dtype};

/// The encodings of the states: `P/state` (arrays of `[x, y, z]`), `P/state/packed`
/// (little-endian `f64` binaries, the addition `state.packed`) and `P/state/packed/f32`
/// (the addition `state.packed.f32`).
pub(super) struct StatePublishers {
    pub plain: Publisher<'static>,
    pub packed: Publisher<'static>,
    pub packed_f32: Publisher<'static>,
}

/// Publishes a state at most once per `period`, in each encoding somebody listens to, and
/// asks the stepping thread for nothing while nobody does. It tells the hand-over when the
/// next state is due; the first step scheduled at or after that hands its state over as it
/// ends, and the state is encoded from the publisher's own slot, which the stepping thread
/// never waits for. A state goes out as soon as its step ends, and the steps in between are
/// skipped, not queued.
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
    let packed_publishers = [
        (Dtype::F64, &publishers.packed),
        (Dtype::F32, &publishers.packed_f32),
    ];
    let mut packed: [Option<Vec<u8>>; 2] = [None, None];
    loop {
        let to_plain = matching(&publishers.plain).await;
        let mut to_packed = [false; 2];
        for (to, (_, publisher)) in to_packed.iter_mut().zip(&packed_publishers) {
            *to = matching(publisher).await;
        }
        if !to_plain && !to_packed.contains(&true) {
            inbox.withdraw(&shared.states);
            tokio::time::sleep(period).await;
            due = tokio::time::Instant::now();
            continue;
        }
        // Far behind (a pause, a stall): the schedule starts again from now, without a burst
        // (a state asked for the old schedule is dropped by the hand-over).
        let now = tokio::time::Instant::now();
        if due + period < now {
            let behind = (now - due).as_nanos() / period.as_nanos().max(1);
            shared
                .states_skipped
                .fetch_add(behind as u64, Ordering::Relaxed);
            due = now;
        }
        // A step scheduled within a quarter period before its due time counts: the two
        // schedules have phases of their own, and waiting for the step after the exact time
        // would halve the rate when states are published about as often as steps are taken.
        let asked = due - period / 4;
        due += period;
        plain.clear();
        {
            // The next round is asked for as this one's state is taken, while it is encoded.
            let frame = inbox
                .next(&shared.states, asked, Some(asked + period))
                .await;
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
            for (i, (dtype, _)) in packed_publishers.iter().enumerate() {
                packed[i] = match to_packed[i]
                    .then(|| packer.encode(*dtype, frame.tick, frame.t, &frame.x, v))
                {
                    Some(Ok(bytes)) => Some(bytes.to_vec()),
                    Some(Err(e)) => {
                        tracing::error!("packed state not encoded: {e}");
                        None
                    }
                    None => None,
                };
            }
        }
        if !plain.is_empty() || packed.iter().any(Option::is_some) {
            shared.states_published.fetch_add(1, Ordering::Relaxed);
        }
        if !plain.is_empty() {
            if let Err(e) = publishers.plain.put(plain.clone()).await {
                tracing::warn!("state not published: {e}");
            }
        }
        for (bytes, (_, publisher)) in packed.iter_mut().zip(&packed_publishers) {
            if let Some(bytes) = bytes.take() {
                if let Err(e) = publisher.put(bytes).await {
                    tracing::warn!("packed state not published: {e}");
                }
            }
        }
    }
}
