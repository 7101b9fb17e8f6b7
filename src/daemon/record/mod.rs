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
//! off. Every payload is MessagePack with field names (message encoding `msgpack`, no
//! schema). Topics, in file order:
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
//! # Layout
//!
//! `format` holds the records and the names both sides agree on; `recorder` is the stepping
//! thread's side ([`Recorder`]), `writer` the thread that puts records into the file, and
//! `reader` reads a file back ([`Reader`], [`read_all`]).

mod format;
mod reader;
mod recorder;
#[cfg(test)]
mod tests;
mod writer;

pub use crate::daemon::stepper::apply::RecordedCommand;
pub use format::{
    topic, CommandRecord, Counts, SceneRecord, StateRecord, StepFailureRecord, FORMAT_VERSION,
    MESSAGE_ENCODING, PROFILE,
};
pub use reader::{read_all, read_bytes, Entry, Gaps, ReadError, Reader, Recording};
pub use recorder::{RecordError, Recorder, RecorderOptions, Stats, MAX_STATE_BUFFERS};
