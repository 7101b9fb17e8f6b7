//! A session with one daemon: finding the simulation, acknowledged commands, subscriptions.

use std::collections::BTreeMap;
use std::time::Duration;

use serde::de::DeserializeOwned;
use serde::Serialize;
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::{ConsolidationMode, QueryTarget, ReplyError};
use zenoh::sample::Sample;
use zenoh::Session;

use super::connect::ConnectArgs;
use super::error::{zenoh_error, ClientError};
use crate::daemon::bus::{self, msgpack, BusError};
use crate::protocol::{
    self, ControlCmd, Event, ForceCmd, Info, KeySpace, Message, ParamCmd, Snapshot, WireValue,
};

/// A session with one daemon, addressed by its [`KeySpace`].
pub struct Client {
    session: Session,
    sim: String,
    keys: KeySpace,
    timeout: Duration,
    place: String,
}

impl Client {
    /// Opens a session as `args` say and finds the simulation.
    pub async fn connect(args: &ConnectArgs) -> Result<Client, ClientError> {
        protocol::check_key_prefix(&args.prefix)?;
        if let Some(sim) = &args.sim {
            protocol::check_key_segment(sim)?;
        }
        let place = args.place();
        let session = match bus::open(args.zenoh_config()?).await {
            Ok(session) => session,
            Err(BusError::Open { message }) => {
                return Err(ClientError::Unreachable { place, message })
            }
            Err(e) => return Err(e.into()),
        };
        let sim = match &args.sim {
            Some(sim) => sim.clone(),
            None => match discover_one(&session, &args.prefix, args.timeout, &place).await {
                Ok(sim) => sim,
                Err(e) => {
                    let _ = session.close().await;
                    return Err(e);
                }
            },
        };
        let keys = KeySpace::new(&args.prefix, &sim)?;
        Ok(Client {
            session,
            sim,
            keys,
            timeout: args.timeout,
            place,
        })
    }

    /// A client of simulation `sim` on an open session, for programs that have one.
    pub fn with_session(
        session: Session,
        prefix: &str,
        sim: &str,
        timeout: Duration,
    ) -> Result<Client, ClientError> {
        Ok(Client {
            session,
            sim: sim.to_string(),
            keys: KeySpace::new(prefix, sim)?,
            timeout,
            place: "this session's network".to_string(),
        })
    }

    pub fn keys(&self) -> &KeySpace {
        &self.keys
    }

    /// `P/info`.
    pub async fn info(&self) -> Result<Info, ClientError> {
        let key = self.keys.info().to_string();
        let bytes = self.request(&key, None).await?;
        decode_message(&key, &bytes)
    }

    /// `P/snapshot`.
    pub async fn snapshot(&self) -> Result<Snapshot, ClientError> {
        let key = self.keys.snapshot().to_string();
        let bytes = self.request(&key, None).await?;
        decode_message(&key, &bytes)
    }

    /// Sends `cmd` on `key` as an acknowledged query and returns the reply's payload.
    pub async fn command_bytes<T: Serialize>(
        &self,
        key: &str,
        cmd: &T,
    ) -> Result<Vec<u8>, ClientError> {
        self.request(key, Some(protocol::encode(cmd))).await
    }

    /// Sends `cmd` on `key` as an acknowledged query; the reply is the [`Event`] saying at
    /// which tick it took effect.
    pub async fn command<T: Serialize>(&self, key: &str, cmd: &T) -> Result<Event, ClientError> {
        let bytes = self.command_bytes(key, cmd).await?;
        decode_message(key, &bytes)
    }

    pub async fn force(&self, cmd: &ForceCmd) -> Result<Event, ClientError> {
        self.command(self.keys.force(), cmd).await
    }

    pub async fn param(&self, cmd: &ParamCmd) -> Result<Event, ClientError> {
        self.command(self.keys.param(), cmd).await
    }

    pub async fn control(&self, cmd: &ControlCmd) -> Result<Event, ClientError> {
        self.command(self.keys.control(), cmd).await
    }

    /// Current parameter values: the named ones, or every one when `names` is `None`.
    pub async fn param_get(
        &self,
        names: Option<&[String]>,
    ) -> Result<BTreeMap<String, WireValue>, ClientError> {
        let cmd = ParamCmd::Get {
            names: names.map(<[String]>::to_vec),
        };
        let key = self.keys.param();
        let bytes = self.command_bytes(key, &cmd).await?;
        decode_plain(key, &bytes)
    }

    /// Declares the liveliness token `P/clients/<name>`: forces tagged with `name` are
    /// released when it goes (when this session closes, at the latest).
    pub async fn declare_client(&self, name: &str) -> Result<LivelinessToken, ClientError> {
        let key = self.keys.client(name)?;
        self.session
            .liveliness()
            .declare_token(key)
            .await
            .map_err(zenoh_error)
    }

    /// Subscribes to `key` (one of [`KeySpace::state`], `stats`, `events`).
    pub async fn subscribe(
        &self,
        key: &str,
    ) -> Result<Subscriber<FifoChannelHandler<Sample>>, ClientError> {
        self.session
            .declare_subscriber(key.to_string())
            .await
            .map_err(zenoh_error)
    }

    /// Closes the session (and with it every token this client declared).
    pub async fn close(self) -> Result<(), ClientError> {
        self.session.close().await.map_err(zenoh_error)
    }

    /// A `get` on `key`, with `payload` if any: the first reply's payload, or why there is none.
    async fn request(&self, key: &str, payload: Option<Vec<u8>>) -> Result<Vec<u8>, ClientError> {
        let mut get = self.session.get(key).timeout(self.timeout);
        if let Some(payload) = payload {
            get = get.payload(payload).encoding(msgpack());
        }
        let replies = get.await.map_err(zenoh_error)?;
        let Ok(reply) = replies.recv_async().await else {
            return Err(ClientError::NoReply {
                key: key.to_string(),
                sim: self.sim.clone(),
                place: self.place.clone(),
            });
        };
        match reply.into_result() {
            Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
            Err(e) => Err(reply_error(key, self.timeout, &e)),
        }
    }
}

/// Every simulation that answers `get <prefix>/*/info` within `timeout`.
pub async fn discover(
    session: &Session,
    prefix: &str,
    timeout: Duration,
) -> Result<Vec<Info>, ClientError> {
    protocol::check_key_prefix(prefix)?;
    let key = format!("{prefix}/*/info");
    let replies = session
        .get(&key)
        .timeout(timeout)
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .await
        .map_err(zenoh_error)?;
    let mut found: Vec<Info> = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else {
            continue;
        };
        let replied_on = sample.key_expr().to_string();
        match protocol::decode::<Info>(&sample.payload().to_bytes()) {
            Ok(info) if !found.iter().any(|i| i.name == info.name) => found.push(info),
            Ok(_) => {}
            Err(e) => tracing::warn!("ignoring the reply on {replied_on}: {e}"),
        }
    }
    found.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(found)
}

/// The one simulation that answers at `place`.
async fn discover_one(
    session: &Session,
    prefix: &str,
    timeout: Duration,
    place: &str,
) -> Result<String, ClientError> {
    let mut found = discover(session, prefix, timeout).await?;
    match found.len() {
        0 => Err(ClientError::NoDaemon {
            place: place.to_string(),
            key: format!("{prefix}/*/info"),
        }),
        1 => Ok(found.remove(0).name),
        _ => Err(ClientError::Ambiguous {
            place: place.to_string(),
            names: found.into_iter().map(|i| i.name).collect(),
        }),
    }
}

/// A `reply_err`: the daemon's [`protocol::Error`] when it is one, else Zenoh's reason
/// (a timeout, most often).
fn reply_error(key: &str, timeout: Duration, e: &ReplyError) -> ClientError {
    let bytes = e.payload().to_bytes();
    if *e.encoding() == msgpack() {
        return match protocol::decode::<protocol::Error>(&bytes) {
            Ok(error) => ClientError::Rejected(error),
            Err(error) => ClientError::Decode {
                key: key.to_string(),
                message: error.to_string(),
            },
        };
    }
    let text = String::from_utf8_lossy(&bytes);
    if text == "Timeout" {
        ClientError::Timeout {
            key: key.to_string(),
            timeout,
        }
    } else {
        ClientError::Zenoh(format!("error reply on {key}: {text}"))
    }
}

fn decode_message<T: Message>(key: &str, bytes: &[u8]) -> Result<T, ClientError> {
    protocol::decode(bytes).map_err(|e| ClientError::Decode {
        key: key.to_string(),
        message: e.to_string(),
    })
}

/// Decodes a reply that is not a protocol [`Message`] (the map `param get` returns).
fn decode_plain<T: DeserializeOwned>(key: &str, bytes: &[u8]) -> Result<T, ClientError> {
    rmp_serde::from_slice(bytes).map_err(|e| ClientError::Decode {
        key: key.to_string(),
        message: e.to_string(),
    })
}
