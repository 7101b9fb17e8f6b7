//! `P/events`: the event published for every applied or rejected command and every
//! incident (a pause, a blow-up, a released force).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::Document;

/// `P/events`: one per applied or rejected command and per incident.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub tick: u64,
    pub t: f64,
    pub kind: EventKind,
    /// The key the command arrived on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key: Option<String>,
    /// The command as received.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cmd: Option<Document>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<BTreeMap<String, Document>>,
}

/// What an [`Event`] reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    Applied,
    Rejected,
    Paused,
    Resumed,
    Reset,
    Blowup,
    Released,
    /// The stepping thread died (a protocol addition, `events.stopped`): `reason` says why;
    /// the daemon has withdrawn `P/alive` and takes no more commands.
    Stopped,
}

impl Event {
    /// An event with only the time and the kind set.
    pub fn new(tick: u64, t: f64, kind: EventKind) -> Self {
        Event {
            tick,
            t,
            kind,
            key: None,
            cmd: None,
            reason: None,
            detail: None,
        }
    }

    /// The key the command arrived on.
    pub fn with_key(mut self, key: impl Into<String>) -> Self {
        self.key = Some(key.into());
        self
    }

    /// The command as received. A command that cannot be represented as a [`Document`] (a
    /// non-finite float becomes `null`, which is still a value) is left out.
    pub fn with_cmd<T: Serialize + ?Sized>(mut self, cmd: &T) -> Self {
        self.cmd = serde_json::to_value(cmd).ok();
        self
    }

    pub fn with_reason(mut self, reason: impl Into<String>) -> Self {
        self.reason = Some(reason.into());
        self
    }

    pub fn with_detail(mut self, name: impl Into<String>, value: impl Into<Document>) -> Self {
        self.detail
            .get_or_insert_with(BTreeMap::new)
            .insert(name.into(), value.into());
        self
    }
}
