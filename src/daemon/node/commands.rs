//! The command keys `P/force`, `P/param` and `P/control`: on each, a subscriber for puts and
//! a queryable for acknowledged gets, both handing the payload to the inlet; and the inlet
//! itself, with the limits the settings give.

use std::sync::mpsc::SyncSender;
use std::sync::Arc;

use tokio::sync::mpsc;
use zenoh::Session;

use super::Declarations;
use crate::daemon::config::Settings;
use crate::daemon::error::{zenoh_error, DaemonError};
use crate::daemon::intake::inlet::{decode_control, decode_force, decode_param, Decoder, Inlet};
use crate::daemon::intake::rate::RateLimits;
use crate::daemon::intake::rejections::Rejections;
use crate::daemon::stepper::{Admission, Request, Shared};
use crate::protocol::{Event, KeySpace};

/// The inlet every callback shares: the stepping thread's queue and the events queue, with
/// the rate limits of the command keys and the bound on the `rejected` events.
pub(super) fn inlet(
    settings: &Settings,
    keys: &KeySpace,
    requests: &SyncSender<Request>,
    admission: Arc<Admission>,
    events: mpsc::UnboundedSender<Event>,
    shared: &Arc<Shared>,
) -> Inlet {
    Inlet {
        requests: requests.clone(),
        send_order: Arc::default(),
        admission,
        events,
        shared: shared.clone(),
        rejections: Arc::new(Rejections::new(
            settings.commands.rejection_burst,
            settings.rejection_window(),
        )),
        rates: Arc::new(RateLimits::new(
            settings.commands.rate_hz,
            settings.commands.rate_burst,
            [keys.force(), keys.param()],
        )),
        max_payload: settings.commands.max_payload_bytes,
        runtime: tokio::runtime::Handle::current(),
    }
}

/// Declares a subscriber and a queryable on each command key.
pub(super) async fn declare(
    session: &Session,
    keys: &KeySpace,
    inlet: &Inlet,
    declared: &mut Declarations,
) -> Result<(), DaemonError> {
    let commands: [(&str, Decoder); 3] = [
        (keys.force(), decode_force),
        (keys.param(), decode_param),
        (keys.control(), decode_control),
    ];
    for (key, decode) in commands {
        let (put_inlet, put_key) = (inlet.clone(), key.to_string());
        declared.subscribers.push(
            session
                .declare_subscriber(key)
                .callback(move |sample| put_inlet.on_put(&put_key, decode, &sample))
                .await
                .map_err(zenoh_error)?,
        );
        let (query_inlet, query_key) = (inlet.clone(), key.to_string());
        declared.queryables.push(
            session
                .declare_queryable(key)
                .callback(move |query| query_inlet.on_query(query_key.clone(), decode, query))
                .await
                .map_err(zenoh_error)?,
        );
    }
    Ok(())
}
