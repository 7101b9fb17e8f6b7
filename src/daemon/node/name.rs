//! The daemon's claim to its name: no two daemons simulate under one `<sim>`.
//!
//! Before it declares `<sim>/alive`, a starting daemon asks whether the token is held, and
//! refuses to start if it is ([`holder`]). Two daemons that start in the same instant can
//! both find it free, and Zenoh then shows one token for the two of them: a liveliness
//! subscriber sees no second put for the same key, and sees a delete when either withdraws.
//! So every daemon also asks `info` of every queryable on its name ([`rivals`]): at once
//! after declaring its token, then every [`WATCH`]. Each daemon answers with its session id.
//! When two find each other, the one with the greater session id gives way (both sides
//! apply the same rule): its start fails with `NameTaken`, or, once running, it stops
//! answering `info`, withdraws `<sim>/alive`, says why in a `stopped` event and stops
//! stepping ([`watch`]). The one that stays declares its token again once the other is
//! gone, or whenever it sees a delete of `<sim>/alive` it did not cause, so that clients
//! that took the other's withdrawal for the name's see it alive.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{mpsc, watch as signal};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::ConsolidationMode;
use zenoh::sample::SampleKind;
use zenoh::Session;

use crate::daemon::error::{zenoh_error, DaemonError};
use crate::daemon::stepper::sync::lock;
use crate::daemon::stepper::{Request, Shared};
use crate::protocol::{self, Event, EventKind, KeySpace};

/// How long a daemon waits for the answers to either question.
pub(super) const ASK: Duration = Duration::from_millis(500);

/// How often a running daemon looks for another under its name.
pub(super) const WATCH: Duration = Duration::from_secs(1);

/// Why a daemon stopped by itself, for whoever waits on its handle.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ended {
    /// Another daemon holds the name and stayed: its session.
    GaveWay { holder: String },
    /// The stepping thread panicked, with this message.
    Died(String),
}

/// Whether another daemon already holds `<sim>/alive`, and if so who: its `info.session`
/// when its `info` answers in time, else what it is known by.
pub(super) async fn holder(
    session: &Session,
    keys: &KeySpace,
) -> Result<Option<String>, DaemonError> {
    let replies = session
        .liveliness()
        .get(keys.alive())
        .timeout(ASK)
        .await
        .map_err(zenoh_error)?;
    let mut held = false;
    while let Ok(reply) = replies.recv_async().await {
        held |= reply.result().is_ok();
    }
    if !held {
        return Ok(None);
    }
    let unknown = || "(its info did not answer)".to_string();
    let Ok(replies) = session.get(keys.info()).timeout(ASK).await else {
        return Ok(Some(unknown()));
    };
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        if let Ok(info) = protocol::decode::<protocol::Info>(&sample.payload().to_bytes()) {
            return Ok(Some(info.session.unwrap_or_else(unknown)));
        }
    }
    Ok(Some(unknown()))
}

/// The sessions of the other daemons whose `info` answers under this name.
pub(super) async fn rivals(session: &Session, keys: &KeySpace, own: &str) -> Vec<String> {
    let asked = session
        .get(keys.info())
        .consolidation(ConsolidationMode::None)
        .timeout(ASK)
        .await;
    let Ok(replies) = asked else {
        return Vec::new();
    };
    let mut others = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        let Ok(info) = protocol::decode::<protocol::Info>(&sample.payload().to_bytes()) else {
            continue;
        };
        match info.session {
            Some(s) if s != own && !others.contains(&s) => others.push(s),
            _ => {}
        }
    }
    others
}

/// The daemon `own` gives way to, if any: the least of the rivals, when it is less than
/// `own`. Both sides of a pair reach the same verdict.
pub(super) fn gives_way_to<'r>(own: &str, rivals: &'r [String]) -> Option<&'r String> {
    rivals.iter().filter(|r| r.as_str() < own).min()
}

/// What the watch needs of the daemon it watches for.
pub(super) struct Claim {
    pub session: Session,
    pub keys: KeySpace,
    /// The `<sim>` it claims.
    pub name: String,
    pub own: String,
    pub alive: Arc<tokio::sync::Mutex<Option<LivelinessToken>>>,
    /// Set when this daemon gives way: its `info` stops answering.
    pub withdrawn: Arc<AtomicBool>,
    pub events: mpsc::UnboundedSender<Event>,
    pub shared: Arc<Shared>,
    pub requests: SyncSender<Request>,
    pub ended: signal::Sender<Option<Ended>>,
    /// What this daemon's own liveliness subscriber on `<sim>/alive` saw ([`Deletes`]).
    pub deletes: Arc<Deletes>,
}

/// The deletes of `<sim>/alive` this daemon did not cause: Zenoh shows one token for every
/// holder of the key, so another's withdrawal reads as this one's.
#[derive(Debug)]
pub struct Deletes {
    seen: AtomicBool,
    /// When this daemon withdrew its own token (declaring it again), while the delete that
    /// withdrawal causes has not been seen.
    own: std::sync::Mutex<Option<std::time::Instant>>,
}

/// The first delete this soon after the daemon's own withdrawal is taken for that one; any
/// other is another's. (A withdrawal whose delete never shows, because another session
/// still holds the key, is forgotten after this long.)
const OWN_DELETE: Duration = Duration::from_millis(250);

impl Default for Deletes {
    fn default() -> Deletes {
        Deletes::new()
    }
}

impl Deletes {
    pub fn new() -> Deletes {
        Deletes {
            seen: AtomicBool::new(false),
            own: std::sync::Mutex::new(None),
        }
    }

    /// From the liveliness subscriber: a delete of `<sim>/alive`.
    pub fn saw_delete(&self) {
        let own = lock(&self.own).take();
        if own.is_none_or(|own| own.elapsed() > OWN_DELETE) {
            self.seen.store(true, Ordering::SeqCst);
        }
    }

    fn withdrawing(&self) {
        *lock(&self.own) = Some(std::time::Instant::now());
    }

    fn withdrawal_failed(&self) {
        *lock(&self.own) = None;
    }
}

/// Declares this daemon's own liveliness subscriber on `<sim>/alive`, which notes every
/// delete of it in the [`Deletes`] it returns.
pub(super) async fn watch_deletes(
    session: &Session,
    keys: &KeySpace,
) -> Result<(Subscriber<()>, Arc<Deletes>), DaemonError> {
    let deletes = Arc::new(Deletes::new());
    let seen = deletes.clone();
    let subscriber = session
        .liveliness()
        .declare_subscriber(keys.alive())
        .callback(move |sample| {
            if sample.kind() == SampleKind::Delete {
                seen.saw_delete();
            }
        })
        .await
        .map_err(zenoh_error)?;
    Ok((subscriber, deletes))
}

impl Claim {
    /// Gives way to `holder`: no more `info`, `<sim>/alive` withdrawn, a `stopped` event,
    /// and the stepping thread stopped.
    pub(super) async fn give_way(&self, holder: &str) {
        let (tick, t) = {
            let board = lock(&self.shared.board);
            (board.tick, board.t)
        };
        let reason = format!(
            "another daemon (session {holder}) simulates under the name '{}'; this one \
             (session {}) gives way",
            self.name, self.own
        );
        tracing::error!("{reason}");
        let _ = self
            .events
            .send(Event::new(tick, t, EventKind::Stopped).with_reason(reason));
        // The token first, then `info`: a survivor that no longer sees this daemon must not
        // declare its own token again before this one's withdrawal has reached its clients.
        if let Some(token) = self.alive.lock().await.take() {
            if let Err(e) = token.undeclare().await {
                tracing::warn!("P/alive not withdrawn: {e}");
            }
        }
        self.withdrawn.store(true, Ordering::SeqCst);
        super::handle::ask_shutdown(&self.requests).await;
        let _ = self.ended.send(Some(Ended::GaveWay {
            holder: holder.to_string(),
        }));
    }
}

/// Looks for another daemon under the name every [`WATCH`], for as long as this one runs.
/// `rival_seen`: the check at start found one, which gives way to this daemon.
pub(super) async fn watch(claim: Claim, mut rival_seen: bool) {
    loop {
        tokio::time::sleep(WATCH).await;
        if claim.withdrawn.load(Ordering::SeqCst) || claim.alive.lock().await.is_none() {
            return;
        }
        let rivals = rivals(&claim.session, &claim.keys, &claim.own).await;
        if let Some(holder) = gives_way_to(&claim.own, &rivals) {
            claim.give_way(holder).await;
            return;
        }
        if !rivals.is_empty() {
            rival_seen = true;
            continue;
        }
        let deleted = claim.deletes.seen.swap(false, Ordering::SeqCst);
        if std::mem::take(&mut rival_seen) || deleted {
            redeclare(&claim).await;
        }
    }
}

/// Declares `<sim>/alive` again (withdrawn first): after a rival gave way, Zenoh's one token
/// for the two of them went with it.
async fn redeclare(claim: &Claim) {
    let mut alive = claim.alive.lock().await;
    let Some(token) = alive.take() else { return };
    claim.deletes.withdrawing();
    if let Err(e) = token.undeclare().await {
        // No delete of its own comes: the next one is another's.
        claim.deletes.withdrawal_failed();
        tracing::warn!("P/alive not withdrawn: {e}");
    }
    match claim
        .session
        .liveliness()
        .declare_token(claim.keys.alive())
        .await
    {
        Ok(token) => *alive = Some(token),
        Err(e) => tracing::error!("P/alive not declared again: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_delete_after_the_daemon_s_own_withdrawal_is_its_own_and_any_other_is_another_s() {
        let deletes = Deletes::new();
        deletes.saw_delete();
        assert!(
            deletes.seen.swap(false, Ordering::SeqCst),
            "nothing withdrawn: another's"
        );
        deletes.withdrawing();
        deletes.saw_delete();
        assert!(!deletes.seen.load(Ordering::SeqCst), "the daemon's own");
        // A second delete right after is another's, however soon it comes.
        deletes.saw_delete();
        assert!(deletes.seen.swap(false, Ordering::SeqCst), "another's");
        // A withdrawal whose delete never showed is forgotten once its window has passed.
        *lock(&deletes.own) = Some(std::time::Instant::now() - 2 * OWN_DELETE);
        deletes.saw_delete();
        assert!(deletes.seen.load(Ordering::SeqCst), "another's");
    }

    #[test]
    fn of_two_daemons_under_one_name_the_greater_session_gives_way_on_both_sides() {
        let (a, b) = ("3f2a".to_string(), "a901".to_string());
        assert_eq!(gives_way_to(&b, std::slice::from_ref(&a)), Some(&a));
        assert_eq!(gives_way_to(&a, std::slice::from_ref(&b)), None);
        let three = ["c1".to_string(), "07".to_string(), "b2".to_string()];
        assert_eq!(gives_way_to("d0", &three), Some(&three[1]));
        assert_eq!(gives_way_to("00", &three), None);
        assert_eq!(gives_way_to("x", &[]), None);
    }
}
