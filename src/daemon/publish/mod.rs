//! States, stats and events out: the publisher tasks, which take what the stepping thread
//! hands over and encode and send it, so that the thread never waits on the bus.
//!
//! `states` publishes the states in their three encodings, `stats` the figures, `events` the
//! outcomes and the summaries of counted refusals. Here: how each key's messages travel
//! ([`Qos`]), the declaration of the publishers, and the start of their tasks.

mod events;
mod states;
mod stats;

use std::sync::Arc;

use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Session;

use crate::daemon::bus::msgpack;
use crate::daemon::config::Settings;
use crate::daemon::error::{zenoh_error, DaemonError};
use crate::daemon::intake::rejections::Rejections;
use crate::daemon::stepper::{Admission, Shared};
use crate::protocol::{Event, KeySpace};
use states::StatePublishers;

/// How a publisher's messages travel.
#[derive(Clone, Copy)]
enum Qos {
    /// A value the next one replaces (state, stats): dropped under congestion, at the
    /// data priority, and express (its batch goes out at once): a state carries a command's
    /// effect. (The session's own batching is `publish.batching`.)
    Latest,
    /// An outcome (events): never dropped (blocking congestion control), at a priority
    /// above the states'.
    Outcome,
}

async fn declare_publisher(
    session: &Session,
    key: &str,
    qos: Qos,
) -> Result<Publisher<'static>, DaemonError> {
    let publisher = session
        .declare_publisher(key.to_string())
        .encoding(msgpack());
    let publisher = match qos {
        Qos::Latest => publisher
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::Data)
            .express(true),
        Qos::Outcome => publisher
            .congestion_control(CongestionControl::Block)
            .priority(Priority::InteractiveLow),
    };
    publisher.await.map_err(zenoh_error)
}

/// Whether anybody subscribes to `publisher`'s key (if Zenoh cannot say, assume so).
async fn matching(publisher: &Publisher<'_>) -> bool {
    publisher
        .matching_status()
        .await
        .map(|s| s.matching())
        .unwrap_or(true)
}

/// The daemon's publishers: `P/state` in its three encodings, `P/stats` and `P/events`.
pub(crate) struct Publishers {
    states: StatePublishers,
    stats: Publisher<'static>,
    events: Publisher<'static>,
}

/// The publisher tasks once started: the events publisher apart, since at shutdown it sends
/// what is queued before it ends.
pub(crate) struct Tasks {
    pub states_and_stats: Vec<JoinHandle<()>>,
    pub events: JoinHandle<()>,
}

impl Publishers {
    /// Declares them. States may be dropped under congestion (a newer one follows); events
    /// never are, and go ahead of states.
    pub(crate) async fn declare(
        session: &Session,
        keys: &KeySpace,
    ) -> Result<Publishers, DaemonError> {
        let state = declare_publisher(session, keys.state(), Qos::Latest).await?;
        let state_packed = declare_publisher(session, keys.state_packed(), Qos::Latest).await?;
        let state_packed_f32 =
            declare_publisher(session, keys.state_packed_f32(), Qos::Latest).await?;
        let stats = declare_publisher(session, keys.stats(), Qos::Latest).await?;
        let events = declare_publisher(session, keys.events(), Qos::Outcome).await?;
        Ok(Publishers {
            states: StatePublishers {
                plain: state,
                packed: state_packed,
                packed_f32: state_packed_f32,
            },
            stats,
            events,
        })
    }

    /// Starts a task per publisher: states and stats at the periods `settings` give, events
    /// as `events` delivers them.
    pub(crate) fn start(
        self,
        settings: &Settings,
        shared: &Arc<Shared>,
        admission: Arc<Admission>,
        events: mpsc::UnboundedReceiver<Event>,
        rejections: Arc<Rejections>,
    ) -> Tasks {
        let states_and_stats = vec![
            tokio::spawn(states::publish_state(
                self.states,
                shared.clone(),
                settings.state_period(),
                settings.publish.velocities,
            )),
            tokio::spawn(stats::publish_stats(
                self.stats,
                shared.clone(),
                admission,
                settings.stats_period(),
            )),
        ];
        let events = tokio::spawn(events::publish_events(
            self.events,
            events,
            rejections,
            shared.clone(),
        ));
        Tasks {
            states_and_stats,
            events,
        }
    }
}
