//! `P/clients/*`: the clients' liveliness tokens. The daemon keeps the set of clients it
//! sees, and a client's token going away releases the forces it tagged.

use zenoh::pubsub::Subscriber;
use zenoh::sample::SampleKind;
use zenoh::Session;

use crate::daemon::error::{zenoh_error, DaemonError};
use crate::daemon::intake::drags::Scope;
use crate::daemon::intake::inlet::Inlet;
use crate::daemon::stepper::sync::lock;
use crate::daemon::stepper::{Command, Request};
use crate::protocol::KeySpace;

/// Declares the liveliness subscriber on `P/clients/*` (with the tokens already there).
pub(super) async fn declare(
    session: &Session,
    keys: &KeySpace,
    inlet: &Inlet,
) -> Result<Subscriber<()>, DaemonError> {
    let (inlet, tokens) = (inlet.clone(), keys.clone());
    session
        .liveliness()
        .declare_subscriber(keys.clients())
        .history(true)
        .callback(move |sample| {
            let Some(client) = tokens.client_of(sample.key_expr().as_str()) else {
                return;
            };
            let mut clients = lock(&inlet.shared.clients);
            if sample.kind() != SampleKind::Delete {
                clients.insert(client.to_string());
                return;
            }
            clients.remove(client);
            drop(clients);
            let request = Request {
                command: Command::Release {
                    client: client.to_string(),
                },
                key: sample.key_expr().to_string(),
                reply: None,
            };
            // A release must not be lost to a full queue: wait for room off the bus.
            inlet.shared.drags.supersede(Scope::Client(client));
            let requests = inlet.requests.clone();
            inlet.runtime.spawn_blocking(move || {
                let _ = requests.send(request);
            });
        })
        .await
        .map_err(zenoh_error)
}
