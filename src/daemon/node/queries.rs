//! `P/info` and `P/snapshot`: answered from what the stepping thread keeps for them, never
//! through the command queue.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use zenoh::query::Queryable;
use zenoh::Session;

use crate::daemon::error::{zenoh_error, DaemonError};
use crate::daemon::intake::inlet::{send_reply, Inlet};
use crate::daemon::stepper::sync::lock;
use crate::daemon::stepper::Shared;
use crate::protocol::{self, KeySpace};

/// Declares `P/info`, answered with the `info` the stepping thread keeps encoded; once
/// `withdrawn` is set (the daemon gave way to another under its name), with an error.
pub(super) async fn declare_info(
    session: &Session,
    keys: &KeySpace,
    shared: &Arc<Shared>,
    withdrawn: &Arc<AtomicBool>,
) -> Result<Queryable<()>, DaemonError> {
    let (shared, key, withdrawn, runtime) = (
        shared.clone(),
        keys.info().to_string(),
        withdrawn.clone(),
        tokio::runtime::Handle::current(),
    );
    session
        .declare_queryable(keys.info())
        .callback(move |query| {
            let answer = if withdrawn.load(Ordering::SeqCst) {
                Err(protocol::Error::incorrect_state(
                    "this daemon gave way to another under its name",
                ))
            } else {
                Ok(lock(&shared.info).clone())
            };
            let key = key.clone();
            runtime.spawn(async move { send_reply(&key, query, answer).await });
        })
        .await
        .map_err(zenoh_error)
}

/// Declares `P/snapshot`, answered with the copy taken at the next step boundary.
pub(super) async fn declare_snapshot(
    session: &Session,
    keys: &KeySpace,
    inlet: &Inlet,
) -> Result<Queryable<()>, DaemonError> {
    let (inlet, key) = (inlet.clone(), keys.snapshot().to_string());
    session
        .declare_queryable(keys.snapshot())
        .callback(move |query| inlet.on_snapshot(key.clone(), query))
        .await
        .map_err(zenoh_error)
}
