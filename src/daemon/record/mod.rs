//! Recording a session to an MCAP file off the stepping thread, and reading it back.
//!
//! A recording holds everything replay needs: the scene text, every command the stepping
//! thread applied with the tick it applied it at, every step that failed, and the state at a
//! chosen rate. [`Recorder`] hands records to a writer thread over a bounded queue and never
//! waits: a record that does not fit is dropped and counted, and a gap in the per-topic
//! sequence numbers shows the loss to any reader, even in a file whose end never got written.
//!
//! # File format
//!
//! An MCAP file, profile `particled`. It is unchunked, and the writer flushes whenever its
//! queue runs dry, so each record is in the file (the kernel's, which a `kill -9` does not
//! lose) moments after it was made; MCAP's summary and footer come only at the end, and
//! [`Reader`] does without them: it reads records in order and stops at the first one cut
//! off. The payloads replay reads are MessagePack with field names (message encoding
//! `msgpack`, no schema). Topics, in file order:
//!
//! | topic | payload | when |
//! |---|---|---|
//! | `scene` | [`SceneRecord`] `{format, name, text, every, version}` | once, first |
//! | `command` | [`CommandRecord`] `{tick, t, command: {kind, cmd}}` | every applied command |
//! | `step_failure` | [`StepFailureRecord`] `{tick, t, reason, rolled_back}` | every failed or rolled-back step |
//! | `state` | [`StateRecord`] `{tick, t, x: [[f64;3]], v: [[f64;3]]}` | ticks divisible by `every`, and the last |
//! | `end` | [`Counts`] | once, last, on a clean finish |
//!
//! `tick` is the simulation's tick when the record was made: for a command, the tick at whose
//! boundary it was applied (before the step from `tick` to `tick + 1`). A `reset` sets the tick
//! back to 0, so ticks are not monotone: the file order is the order of events. Floats are
//! MessagePack float64, so they round-trip bit for bit.
//!
//! Message `sequence` numbers count up from 0 per topic, including records that were dropped,
//! so a reader sees a loss as a gap. `log_time` is the simulation time in nanoseconds, kept
//! monotone across resets (each reset continues from the time reached before it) so that
//! tools can plot a whole session; `publish_time` is the wall clock (ns since the Unix epoch)
//! when the record was made.
//!
//! Beside those, for Foxglove, three JSON channels (message encoding `json`, schema encoding
//! `jsonschema`) that replay skips. A recorded state gets a view frame, one message on each,
//! when its `log_time` reaches the next multiple of `1 / view_rate` ([`RecorderOptions`],
//! 30 per simulated second by default), and so does the last state:
//!
//! | topic | schema | payload |
//! |---|---|---|
//! | `/scene` | `foxglove.SceneUpdate` | entities `particles` (spheres), `links` (springs, rods), `colliders` (planes), `wires` (what particles are held to) in frame `world` |
//! | `/tf` | `foxglove.FrameTransform` | `world` in `map`, a quarter turn about x: the scene's +y up |
//! | `/stats` | `particled.Stats` | [`StatsMessage`]: tick, t, dt, energy, rtf, the step's solver figures |
//!
//! A frame's messages have its state's `log_time` and `publish_time`; their sequence numbers
//! count the messages written on each. Numbers are written as the shortest text that reads
//! back as the same `f64` (a non-finite one would be `null`).
//!
//! # Layout
//!
//! `format` holds the records and the names both sides agree on; `recorder` is the stepping
//! thread's side ([`Recorder`]), `writer` the thread that puts records into the file, and
//! `reader` reads a file back ([`Reader`], [`read_all`]). `error` is what both the recorder
//! and the writer report; `look` is how the scene is drawn, worked out once from it, and
//! `foxglove` the JSON messages and schemas of the Foxglove channels.

mod error;
mod format;
mod foxglove;
mod look;
mod reader;
mod recorder;
#[cfg(test)]
mod tests;
mod writer;

pub use crate::daemon::stepper::apply::RecordedCommand;
pub use error::RecordError;
pub use format::{
    topic, CommandRecord, Counts, SceneRecord, StateRecord, StepFailureRecord, FORMAT_VERSION,
    MESSAGE_ENCODING, PROFILE,
};
pub use foxglove::{
    EnergyFigures, JsonSchema, StatsMessage, StepFigures, FRAME_TRANSFORM, JSON, JSON_SCHEMA,
    SCENE_UPDATE, STATS, VIEW_FRAME, WORLD_FRAME,
};
pub use look::{Look, Rgba, PARTICLE, PINNED};
pub use reader::{read_all, read_bytes, Entry, Gaps, ReadError, Reader, Recording};
pub use recorder::{Recorder, RecorderOptions, Stats, DEFAULT_VIEW_RATE, MAX_STATE_BUFFERS};
