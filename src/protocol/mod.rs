//! The wire messages of protocol version 1 (PROTOCOL.md) and their MessagePack encoding.
//!
//! One file per message family: `state` (what `P/state` and `P/stats` publish), `packed`
//! (`P/state/packed`, the same states with binary arrays), `event`
//! (`P/events`), the three commands `force`, `param` (with the parameter values) and
//! `control`, `queries` (the replies to `P/info` and `P/snapshot`), `error` (what a
//! `reply_err` carries), `keys` (the key space), and `codec` (how any of them becomes bytes
//! and back). Everything is re-exported here: a client names `protocol::ForceCmd`, never a
//! file.

mod codec;
mod control;
mod error;
mod event;
mod force;
mod keys;
mod packed;
mod param;
mod queries;
mod state;
#[cfg(test)]
mod tests;

pub use codec::{check_size, decode, decode_bounded, encode, encode_into, Message, ProtocolError};
pub use control::ControlCmd;
pub use error::{Code, Error};
pub use event::{Event, EventKind};
pub use force::ForceCmd;
pub use keys::{check_key_prefix, check_key_segment, KeySpace};
pub use packed::{Bin, Dtype, PackedState, Packer, DTYPE_F32, DTYPE_F64};
pub use param::{ParamCmd, WireValue};
pub use queries::{Info, Keys, ParamInfo, ParamKind, Snapshot};
pub use state::{
    CgStats, ConstraintStats, Energy, NewtonStats, Quantiles, QueueStats, State, StateCounts, Stats,
};

/// The protocol version `info` reports.
pub const PROTOCOL_VERSION: u32 = 1;

/// The Zenoh encoding string every payload is sent with.
pub const MSGPACK_ENCODING: &str = "application/msgpack";

/// The protocol additions beyond the core contract that this daemon speaks, as
/// `info.additions` lists them.
pub const ADDITIONS: [&str; 14] = [
    "stats.newton",
    packed::ADDITION,
    packed::ADDITION_F32,
    "info.session",
    "events.stopped",
    "force.ttl_ms",
    "stats.queue",
    "stats.reanchored",
    "stats.constraints",
    "stats.states",
    "error.blowup",
    "info.min_exclusive",
    "stats.constraints.drift",
    "events.warning",
];

/// A vector on the wire: `[x, y, z]`.
pub type Vec3 = [f64; 3];

/// A loosely typed MessagePack value, used where the protocol carries arbitrary data (the
/// command echoed in an [`Event`], an event's `detail`). Non-string map keys and binary blobs
/// do not fit in it.
pub type Document = serde_json::Value;
