//! The stepping thread, started at its scheduling class, and its supervisor: a thread that
//! dies is said to have died, on `P/events`, and `P/alive` goes with it.

use std::sync::Arc;

use tokio::sync::{mpsc, oneshot};
use zenoh::liveliness::LivelinessToken;

use super::name::Ended;
use crate::daemon::config::Priority;
use crate::daemon::error::DaemonError;
use crate::daemon::stepper::sync::lock;
use crate::daemon::stepper::{priority, Shared, Stepper};
use crate::protocol::{Event, EventKind};

/// Starts `stepper` on a thread of its own, `step-<name>`, at `priority` if the OS allows.
/// The receiver gets the panic's message if the thread dies.
pub(super) fn start(
    stepper: Stepper,
    name: &str,
    priority: Priority,
) -> Result<(std::thread::JoinHandle<()>, oneshot::Receiver<String>), DaemonError> {
    let (died, death) = oneshot::channel();
    let thread = std::thread::Builder::new()
        .name(format!("step-{name}"))
        .spawn(move || {
            if let Err(e) = priority::apply_to_current_thread(priority) {
                tracing::warn!("stepping thread at normal priority: {e}");
            }
            let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| stepper.run()));
            if let Err(panic) = run {
                let _ = died.send(panic_message(panic.as_ref()));
                std::panic::resume_unwind(panic);
            }
        })
        .map_err(DaemonError::Thread)?;
    Ok((thread, death))
}

/// What a panic carried, as text.
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".to_string())
}

/// Watches the stepping thread: if it dies, a `stopped` event says why and `P/alive` is
/// withdrawn, so that nobody takes the daemon for a running one. (A thread that ends
/// normally, at shutdown, drops `death` unsent.)
pub(super) async fn supervise(
    death: oneshot::Receiver<String>,
    alive: Arc<tokio::sync::Mutex<Option<LivelinessToken>>>,
    events: mpsc::UnboundedSender<Event>,
    shared: Arc<Shared>,
    ended: tokio::sync::watch::Sender<Option<Ended>>,
) {
    let Ok(reason) = death.await else {
        return;
    };
    tracing::error!("the stepping thread died: {reason}");
    let (tick, t) = {
        let board = lock(&shared.board);
        (board.tick, board.t)
    };
    let event = Event::new(tick, t, EventKind::Stopped)
        .with_reason(format!("the stepping thread panicked: {reason}"));
    let _ = events.send(event);
    if let Some(token) = alive.lock().await.take() {
        if let Err(e) = token.undeclare().await {
            tracing::warn!("P/alive not withdrawn: {e}");
        }
    }
    // Last: whoever waits on `ended` shuts down, and the event must be on its way by then.
    let _ = ended.send(Some(Ended::Died(reason)));
}
