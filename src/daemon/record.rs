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

use std::collections::HashMap;
use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError, TrySendError};
use std::thread::JoinHandle;
use std::time::{SystemTime, UNIX_EPOCH};

use mcap::records::MessageHeader;
use mcap::sans_io::LinearReaderOptions;
use serde::{Deserialize, Serialize};

pub use super::apply::RecordedCommand;
use crate::sim::{Scene, SceneError, Simulation, Vec3};

/// The version of the layout above, in [`SceneRecord::format`].
pub const FORMAT_VERSION: u32 = 1;

/// The MCAP header's profile.
pub const PROFILE: &str = "particled";

/// The message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "msgpack";

/// Topic names.
pub mod topic {
    pub const SCENE: &str = "scene";
    pub const COMMAND: &str = "command";
    pub const STEP_FAILURE: &str = "step_failure";
    pub const STATE: &str = "state";
    pub const END: &str = "end";
}

/// Records the reader accepts at most (a corrupt length must not allocate gigabytes).
const RECORD_LENGTH_LIMIT: usize = 1 << 28;

// ---------------------------------------------------------------------------------------------
// Records
// ---------------------------------------------------------------------------------------------

/// `scene`: what to build the simulation from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    /// [`FORMAT_VERSION`] of the writer.
    pub format: u32,
    /// What the scene was parsed as (the file name in its errors); pass it to
    /// [`Scene::parse`] with `text`.
    pub name: String,
    /// The scene TOML as the daemon read it.
    pub text: String,
    /// States are recorded at ticks divisible by this.
    pub every: u64,
    /// The particled version that wrote the file.
    pub version: String,
}

/// `command`: a command applied at the boundary before the step from `tick`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandRecord {
    pub tick: u64,
    pub t: f64,
    pub command: RecordedCommand,
}

/// `step_failure`: the step from `tick` did not stand, and the simulation is at `tick` again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepFailureRecord {
    pub tick: u64,
    pub t: f64,
    pub reason: String,
    /// False: the step returned an error and left the state as it was. True: the step went
    /// through, the loop rejected the result (a blow-up) and put the state before it back
    /// with [`Simulation::restore`]. Either way the attempt counts: it can leave the
    /// integrator's controller changed.
    #[serde(default)]
    pub rolled_back: bool,
}

/// `state`: positions and velocities of every particle at `tick`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateRecord {
    pub tick: u64,
    pub t: f64,
    pub x: Vec<[f64; 3]>,
    pub v: Vec<[f64; 3]>,
}

/// How many records of each kind were recorded and how many were dropped; also the `end`
/// record's payload.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    pub commands: u64,
    pub step_failures: u64,
    pub states: u64,
    pub lost_commands: u64,
    pub lost_step_failures: u64,
    pub lost_states: u64,
}

impl Counts {
    /// Every dropped record.
    pub fn lost(&self) -> u64 {
        self.lost_commands + self.lost_step_failures + self.lost_states
    }

    /// Dropped records that replay cannot do without.
    pub fn lost_critical(&self) -> u64 {
        self.lost_commands + self.lost_step_failures
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    pub counts: Counts,
    /// Size of the file.
    pub bytes: u64,
}

/// Why a recording could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}: mcap: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error("cannot encode a {what} record: {source}")]
    Encode {
        what: &'static str,
        #[source]
        source: rmp_serde::encode::Error,
    },
    #[error("the recorded scene does not parse: {0}")]
    Scene(#[from] SceneError),
    #[error("the state rate must be at least 1 tick")]
    ZeroRate,
    #[error("the recording's writer thread panicked")]
    WriterPanicked,
}

// ---------------------------------------------------------------------------------------------
// Recorder
// ---------------------------------------------------------------------------------------------

/// How to record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderOptions {
    /// Record the state at ticks divisible by this (1: every tick).
    pub every: u64,
    /// Commands and step failures the queue holds before one is dropped. The writer drains
    /// the queue in a few microseconds per record, so it takes a stalled disk to fill it.
    pub queue: usize,
    /// Memory for states in flight (queued or being written), in bytes: a state of `n`
    /// particles takes `48 n`, and `state_memory / (48 n)` of them (at least 1, at most
    /// [`MAX_STATE_BUFFERS`]) can be in flight; a due state beyond them is dropped. The
    /// default holds a quarter of a minute of 1 kHz states of 100 particles: a writer stalled
    /// that long has a problem that a larger queue would not fix.
    pub state_memory: usize,
}

/// States in flight at most, whatever the memory allows.
pub const MAX_STATE_BUFFERS: usize = 8192;

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            every: 1,
            queue: 8192,
            state_memory: 64 << 20,
        }
    }
}

/// What the stepping thread hands to the writer.
enum Item {
    Command(Stamp, CommandRecord),
    StepFailure(Stamp, StepFailureRecord),
    State(Stamp, StateRecord),
    /// Write the `end` record and close the file.
    Finish(Stamp, Counts),
}

/// Message header fields decided on the stepping thread.
#[derive(Clone, Copy)]
struct Stamp {
    sequence: u32,
    log_time: u64,
    publish_time: u64,
}

/// Simulation time as a monotone `log_time`: after a reset the time continues from where it
/// was.
#[derive(Default)]
struct LogClock {
    offset: u64,
    last: u64,
}

impl LogClock {
    fn at(&mut self, t: f64) -> u64 {
        // Saturating: negative and NaN times become 0.
        let raw = (t * 1e9).round() as u64;
        if raw < self.last {
            self.offset += self.last - raw;
        }
        self.last = raw;
        self.now()
    }

    /// The last time handed out.
    fn now(&self) -> u64 {
        self.offset.saturating_add(self.last)
    }
}

/// Records a session: call [`command`](Self::command) for every applied command,
/// [`step_failed`](Self::step_failed) for every failed step, [`state_of`](Self::state_of)
/// after every change of the state, then [`finish`](Self::finish).
///
/// Nothing but `finish` blocks or does I/O: records go to a writer thread over a bounded
/// queue, and one that does not fit is dropped and counted ([`lost`](Self::lost)). States are copied into
/// buffers recycled by the writer, so a state that is not due costs a comparison and a due
/// one a copy, without allocating once the pool is warm.
pub struct Recorder {
    path: PathBuf,
    tx: Option<SyncSender<Item>>,
    /// Used state buffers coming back from the writer.
    free: Receiver<StateRecord>,
    /// State buffers allocated so far.
    buffers: usize,
    state_memory: usize,
    every: u64,
    /// Next sequence number per topic: command, step failure, state.
    sequence: [u32; 3],
    counts: Counts,
    clock: LogClock,
    /// The tick of the last record when it was a state (so a final state is not doubled).
    last_state: Option<u64>,
    warned: bool,
    writer: Option<JoinHandle<Result<(), RecordError>>>,
}

const COMMAND: usize = 0;
const STEP_FAILURE: usize = 1;
const STATE: usize = 2;

impl Recorder {
    /// Starts recording to `path` (created or truncated): writes the header and the scene,
    /// then starts the writer thread. `scene_name` is what `scene_text` was parsed as;
    /// states are recorded every `every` ticks.
    pub fn start(
        path: impl AsRef<Path>,
        scene_text: &str,
        scene_name: &str,
        every: u64,
    ) -> Result<Recorder, RecordError> {
        Recorder::start_with(
            path,
            scene_text,
            scene_name,
            RecorderOptions {
                every,
                ..RecorderOptions::default()
            },
        )
    }

    /// [`start`](Self::start) with every option.
    pub fn start_with(
        path: impl AsRef<Path>,
        scene_text: &str,
        scene_name: &str,
        options: RecorderOptions,
    ) -> Result<Recorder, RecordError> {
        Recorder::start_gated(path.as_ref(), scene_text, scene_name, options, None)
    }

    /// `gate`: the writer waits for it before writing anything but the scene (tests use it
    /// to fill the queue).
    fn start_gated(
        path: &Path,
        scene_text: &str,
        scene_name: &str,
        options: RecorderOptions,
        gate: Option<Receiver<()>>,
    ) -> Result<Recorder, RecordError> {
        if options.every == 0 {
            return Err(RecordError::ZeroRate);
        }
        // A recording that cannot be replayed is worth nothing: check the scene now.
        Scene::parse(scene_text, scene_name)?;
        let scene = SceneRecord {
            format: FORMAT_VERSION,
            name: scene_name.to_string(),
            text: scene_text.to_string(),
            every: options.every,
            version: env!("CARGO_PKG_VERSION").to_string(),
        };
        let out = Output::create(path, &scene)?;
        // Room for the most states that can be in flight (those of one particle) besides the
        // commands.
        let state_slots = (options.state_memory / 48).clamp(1, MAX_STATE_BUFFERS);
        let (tx, rx) = sync_channel(options.queue.max(1) + state_slots);
        let (free_tx, free) = sync_channel(state_slots);
        let writer = std::thread::Builder::new()
            .name("particled-recorder".into())
            .spawn(move || {
                if let Some(gate) = gate {
                    let _ = gate.recv();
                }
                out.run(rx, free_tx)
            })
            .map_err(|source| RecordError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Recorder {
            path: path.to_path_buf(),
            tx: Some(tx),
            free,
            buffers: 0,
            state_memory: options.state_memory,
            every: options.every,
            sequence: [0; 3],
            counts: Counts::default(),
            clock: LogClock::default(),
            last_state: None,
            warned: false,
            writer: Some(writer),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the state at `tick` is due.
    pub fn is_due(&self, tick: u64) -> bool {
        tick % self.every == 0
    }

    /// Records a command applied at the boundary before the step from `tick` (the
    /// simulation's tick and time when it was applied; for a `reset`, before it).
    pub fn command(&mut self, tick: u64, t: f64, command: RecordedCommand) {
        let stamp = self.stamp(COMMAND, t);
        let sent = self.send(Item::Command(stamp, CommandRecord { tick, t, command }));
        if sent {
            self.counts.commands += 1;
        } else {
            self.counts.lost_commands += 1;
        }
        self.last_state = None;
    }

    /// Records that the step from `tick` returned an error (the state stayed as it was).
    pub fn step_failed(&mut self, tick: u64, t: f64, reason: &str) {
        self.push_failure(tick, t, reason, false);
    }

    /// Records that the step from `tick` went through but was rejected, and the state at
    /// `tick` (time `t`) put back with [`Simulation::restore`]: call it after the restore.
    pub fn rolled_back(&mut self, tick: u64, t: f64, reason: &str) {
        self.push_failure(tick, t, reason, true);
    }

    fn push_failure(&mut self, tick: u64, t: f64, reason: &str, rolled_back: bool) {
        let stamp = self.stamp(STEP_FAILURE, t);
        let record = StepFailureRecord {
            tick,
            t,
            reason: reason.to_string(),
            rolled_back,
        };
        if self.send(Item::StepFailure(stamp, record)) {
            self.counts.step_failures += 1;
        } else {
            self.counts.lost_step_failures += 1;
        }
        self.last_state = None;
    }

    /// Records the state at `tick` if it is due.
    pub fn state(&mut self, tick: u64, t: f64, x: &[[f64; 3]], v: &[[f64; 3]]) {
        if self.is_due(tick) {
            self.push_state(tick, t, (x.len(), v.len()), |bx, bv| {
                bx.copy_from_slice(x);
                bv.copy_from_slice(v);
            });
        }
    }

    /// Records the simulation's state if it is due.
    pub fn state_of(&mut self, sim: &Simulation) {
        if self.is_due(sim.tick()) {
            self.push_sim(sim);
        }
    }

    /// Records the simulation's state whether or not it is due (the last state before
    /// [`finish`](Self::finish)), unless the last record already is the state at this tick.
    pub fn final_state_of(&mut self, sim: &Simulation) {
        if self.last_state != Some(sim.tick()) {
            self.push_sim(sim);
        }
    }

    fn push_sim(&mut self, sim: &Simulation) {
        let (x, v) = (sim.x(), sim.v());
        self.push_state(sim.tick(), sim.time(), (x.len(), v.len()), |bx, bv| {
            copy_vec3(bx, x);
            copy_vec3(bv, v);
        });
    }

    /// Fills a buffer from the pool (or a new one while the pool may grow) and queues it.
    fn push_state(
        &mut self,
        tick: u64,
        t: f64,
        (nx, nv): (usize, usize),
        fill: impl FnOnce(&mut [[f64; 3]], &mut [[f64; 3]]),
    ) {
        let stamp = self.stamp(STATE, t);
        let buffer = match self.free.try_recv() {
            Ok(buffer) => Some(buffer),
            Err(_) if self.buffers < self.max_buffers(nx.max(nv)) => {
                self.buffers += 1;
                Some(StateRecord {
                    tick,
                    t,
                    x: Vec::with_capacity(nx),
                    v: Vec::with_capacity(nv),
                })
            }
            Err(_) => None,
        };
        let Some(mut record) = buffer else {
            self.counts.lost_states += 1;
            self.warn_lost();
            return;
        };
        record.tick = tick;
        record.t = t;
        record.x.resize(nx, [0.0; 3]);
        record.v.resize(nv, [0.0; 3]);
        fill(&mut record.x, &mut record.v);
        if self.send(Item::State(stamp, record)) {
            self.counts.states += 1;
            self.last_state = Some(tick);
        } else {
            // The buffer went with the item: the pool may allocate another.
            self.buffers -= 1;
            self.counts.lost_states += 1;
        }
    }

    /// States that may be in flight, for `n` particles.
    fn max_buffers(&self, n: usize) -> usize {
        (self.state_memory / (48 * n.max(1))).clamp(1, MAX_STATE_BUFFERS)
    }

    fn stamp(&mut self, topic: usize, t: f64) -> Stamp {
        let sequence = self.sequence[topic];
        self.sequence[topic] = sequence.wrapping_add(1);
        Stamp {
            sequence,
            log_time: self.clock.at(t),
            publish_time: wall_ns(),
        }
    }

    /// Offers an item to the writer; false if it was dropped.
    fn send(&mut self, item: Item) -> bool {
        let Some(tx) = &self.tx else {
            return false;
        };
        match tx.try_send(item) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.warn_lost();
                false
            }
        }
    }

    fn warn_lost(&mut self) {
        if !self.warned {
            self.warned = true;
            tracing::warn!(
                path = %self.path.display(),
                "recording: the writer is behind and records are being dropped; \
                 replay will refuse this file"
            );
        }
    }

    /// What has been recorded and dropped so far.
    pub fn counts(&self) -> Counts {
        self.counts
    }

    /// Records dropped so far: a recording that lost a command or a step failure cannot be
    /// replayed.
    pub fn lost(&self) -> u64 {
        self.counts.lost()
    }

    /// Writes the `end` record, closes the file and waits for the writer. Errors of the
    /// writer thread (a full disk, say) surface here.
    pub fn finish(mut self) -> Result<Stats, RecordError> {
        self.close()
    }

    fn close(&mut self) -> Result<Stats, RecordError> {
        if let Some(tx) = self.tx.take() {
            // Waits for room: the end record must not be dropped. Fails only if the writer
            // already stopped, and then its error is the one to report.
            let stamp = Stamp {
                sequence: 0,
                log_time: self.clock.now(),
                publish_time: wall_ns(),
            };
            let _ = tx.send(Item::Finish(stamp, self.counts));
        }
        let Some(writer) = self.writer.take() else {
            return Ok(Stats {
                counts: self.counts,
                bytes: 0,
            });
        };
        writer.join().map_err(|_| RecordError::WriterPanicked)??;
        let bytes = std::fs::metadata(&self.path)
            .map(|m| m.len())
            .map_err(|source| RecordError::Io {
                path: self.path.clone(),
                source,
            })?;
        Ok(Stats {
            counts: self.counts,
            bytes,
        })
    }
}

impl Drop for Recorder {
    /// Finishes the file if [`finish`](Self::finish) was not called (an unwinding stepping
    /// thread, say), so it still gets its end.
    fn drop(&mut self) {
        if self.writer.is_some() {
            if let Err(e) = self.close() {
                tracing::error!("recording: {e}");
            }
        }
    }
}

fn copy_vec3(dst: &mut [[f64; 3]], src: &[Vec3]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = [s.x, s.y, s.z];
    }
}

fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

// ---------------------------------------------------------------------------------------------
// Writer thread
// ---------------------------------------------------------------------------------------------

/// The MCAP file being written and its channels.
struct Output {
    path: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    /// Channel ids: command, step failure, state, end.
    channels: [u16; 4],
    buf: Vec<u8>,
}

impl Output {
    /// Creates the file and writes the header, the channels and the scene, flushed.
    fn create(path: &Path, scene: &SceneRecord) -> Result<Output, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let options = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!("particled {}", env!("CARGO_PKG_VERSION")))
            .use_chunks(false)
            .compression(None);
        let mcap_err = |source| RecordError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let mut mcap = options.create(BufWriter::new(file)).map_err(mcap_err)?;
        let no_metadata = Default::default();
        let mut channel = |topic: &str| {
            mcap.add_channel(0, topic, MESSAGE_ENCODING, &no_metadata)
                .map_err(mcap_err)
        };
        let scene_channel = channel(topic::SCENE)?;
        let channels = [
            channel(topic::COMMAND)?,
            channel(topic::STEP_FAILURE)?,
            channel(topic::STATE)?,
            channel(topic::END)?,
        ];
        let mut out = Output {
            path: path.to_path_buf(),
            mcap,
            channels,
            buf: Vec::new(),
        };
        let stamp = Stamp {
            sequence: 0,
            log_time: 0,
            publish_time: wall_ns(),
        };
        out.write(scene_channel, stamp, "scene", scene)?;
        out.flush()?;
        Ok(out)
    }

    /// Writes what arrives until the end; flushes whenever the queue runs dry, so what the
    /// stepping thread recorded is in the file (the OS's, not this process's) within a
    /// record or so.
    fn run(mut self, rx: Receiver<Item>, free: SyncSender<StateRecord>) -> Result<(), RecordError> {
        loop {
            // Every sender gone without a `Finish`: close the file all the same.
            let Ok(mut item) = rx.recv() else {
                return self.close();
            };
            loop {
                match item {
                    Item::Command(stamp, record) => {
                        self.write(self.channels[0], stamp, "command", &record)?
                    }
                    Item::StepFailure(stamp, record) => {
                        self.write(self.channels[1], stamp, "step failure", &record)?
                    }
                    Item::State(stamp, record) => {
                        self.write(self.channels[2], stamp, "state", &record)?;
                        // The pool is as large as the buffers in circulation: never full.
                        let _ = free.try_send(record);
                    }
                    Item::Finish(stamp, counts) => {
                        self.write(self.channels[3], stamp, "end", &counts)?;
                        return self.close();
                    }
                }
                match rx.try_recv() {
                    Ok(next) => item = next,
                    Err(TryRecvError::Empty) | Err(TryRecvError::Disconnected) => break,
                }
            }
            self.flush()?;
        }
    }

    fn write<T: Serialize>(
        &mut self,
        channel_id: u16,
        stamp: Stamp,
        what: &'static str,
        record: &T,
    ) -> Result<(), RecordError> {
        self.buf.clear();
        rmp_serde::encode::write_named(&mut self.buf, record)
            .map_err(|source| RecordError::Encode { what, source })?;
        let header = MessageHeader {
            channel_id,
            sequence: stamp.sequence,
            log_time: stamp.log_time,
            publish_time: stamp.publish_time,
        };
        self.mcap
            .write_to_known_channel(&header, &self.buf)
            .map_err(|source| RecordError::Mcap {
                path: self.path.clone(),
                source,
            })
    }

    fn flush(&mut self) -> Result<(), RecordError> {
        self.mcap.flush().map_err(|source| RecordError::Mcap {
            path: self.path.clone(),
            source,
        })
    }

    /// Writes the summary and footer, and syncs the file.
    fn close(mut self) -> Result<(), RecordError> {
        let mcap_err = |source| RecordError::Mcap {
            path: self.path.clone(),
            source,
        };
        self.mcap.finish().map_err(mcap_err)?;
        let file = self
            .mcap
            .into_inner()
            .into_inner()
            .map_err(|e| e.into_error())
            .and_then(|file| file.sync_all().map(|_| file));
        file.map(|_| ()).map_err(|source| RecordError::Io {
            path: self.path,
            source,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------------------------

/// Why a recording cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("not a particled recording: {0}")]
    NoScene(String),
    #[error("recording format {found} is newer than this particled reads ({FORMAT_VERSION})")]
    Format { found: u32 },
    #[error("the {topic} record #{sequence} does not decode: {reason}")]
    Payload {
        topic: &'static str,
        sequence: u32,
        reason: String,
    },
}

/// One record after the scene, in file order.
#[derive(Debug, Clone, PartialEq)]
pub enum Entry {
    Command(CommandRecord),
    StepFailure(StepFailureRecord),
    State(StateRecord),
}

/// Records missing from the file, seen as gaps in the sequence numbers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Gaps {
    pub commands: u64,
    pub step_failures: u64,
    pub states: u64,
}

/// Reads a recording record by record, tolerating a truncated tail: at the first record that
/// is cut off (or otherwise unreadable as MCAP), reading stops, and everything before it has
/// been returned; [`stopped_early`](Self::stopped_early) says why.
pub struct Reader<R: Read> {
    messages: mcap::io::MessageReader<R>,
    scene: SceneRecord,
    /// Topic of each channel id, resolved once.
    topics: HashMap<u16, Topic>,
    /// Next sequence number per topic: command, step failure, state.
    expected: [u32; 3],
    /// Records read per topic.
    read: [u64; 3],
    gaps: Gaps,
    end: Option<Counts>,
    stopped_early: Option<String>,
    done: bool,
    skip_states: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Topic {
    Scene,
    Command,
    StepFailure,
    State,
    End,
    Other,
}

impl Topic {
    fn of(name: &str) -> Topic {
        match name {
            topic::SCENE => Topic::Scene,
            topic::COMMAND => Topic::Command,
            topic::STEP_FAILURE => Topic::StepFailure,
            topic::STATE => Topic::State,
            topic::END => Topic::End,
            _ => Topic::Other,
        }
    }
}

impl Reader<BufReader<File>> {
    /// Opens a recording and reads its scene.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, ReadError> {
        let path = path.as_ref();
        let file = File::open(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Reader::new(BufReader::with_capacity(1 << 16, file))
    }
}

impl<R: Read> Reader<R> {
    /// Reads up to and including the scene record, which must come first.
    pub fn new(source: R) -> Result<Self, ReadError> {
        let options = LinearReaderOptions::default().with_record_length_limit(RECORD_LENGTH_LIMIT);
        let mut messages = mcap::io::MessageReader::new_with_options(source, options);
        let first = match messages.next() {
            Some(Ok(message)) => message,
            Some(Err(e)) => return Err(ReadError::NoScene(e.to_string())),
            None => return Err(ReadError::NoScene("no records".into())),
        };
        if first.channel.topic != topic::SCENE {
            return Err(ReadError::NoScene(format!(
                "the first record is on '{}', not '{}'",
                first.channel.topic,
                topic::SCENE
            )));
        }
        let scene: SceneRecord = decode(topic::SCENE, first.sequence, &first.data)?;
        if scene.format > FORMAT_VERSION {
            return Err(ReadError::Format {
                found: scene.format,
            });
        }
        Ok(Reader {
            messages,
            scene,
            topics: HashMap::new(),
            expected: [0; 3],
            read: [0; 3],
            gaps: Gaps::default(),
            end: None,
            stopped_early: None,
            done: false,
            skip_states: false,
        })
    }

    /// A reader that counts state records without decoding or returning them: a quick pass
    /// over a file for its commands and losses.
    pub fn skipping_states(mut self) -> Self {
        self.skip_states = true;
        self
    }

    pub fn scene(&self) -> &SceneRecord {
        &self.scene
    }

    /// The next command, step failure or state; `None` at the end of the file, at the `end`
    /// record, or where the file is cut off.
    pub fn next_entry(&mut self) -> Result<Option<Entry>, ReadError> {
        while !self.done {
            let message = match self.messages.next() {
                None => {
                    self.done = true;
                    if self.end.is_none() {
                        self.stopped_early = Some("the file has no end record".into());
                    }
                    break;
                }
                Some(Err(e)) => {
                    self.done = true;
                    if self.end.is_none() {
                        self.stopped_early = Some(e.to_string());
                    }
                    break;
                }
                Some(Ok(message)) => message,
            };
            let channel = &message.channel;
            let topic = *self
                .topics
                .entry(channel.id)
                .or_insert_with(|| Topic::of(&channel.topic));
            let (seq, data) = (message.sequence, &message.data[..]);
            match topic {
                Topic::Command => {
                    self.count(COMMAND, seq);
                    return Ok(Some(Entry::Command(decode(topic::COMMAND, seq, data)?)));
                }
                Topic::StepFailure => {
                    self.count(STEP_FAILURE, seq);
                    let record = decode(topic::STEP_FAILURE, seq, data)?;
                    return Ok(Some(Entry::StepFailure(record)));
                }
                Topic::State => {
                    self.count(STATE, seq);
                    if !self.skip_states {
                        return Ok(Some(Entry::State(decode(topic::STATE, seq, data)?)));
                    }
                }
                Topic::End => {
                    self.end = Some(decode(topic::END, seq, data)?);
                    // What follows is MCAP's summary; nothing more of ours.
                    self.done = true;
                }
                Topic::Scene | Topic::Other => {}
            }
        }
        Ok(None)
    }

    fn count(&mut self, topic: usize, sequence: u32) {
        let missing = sequence.wrapping_sub(self.expected[topic]) as u64;
        match topic {
            COMMAND => self.gaps.commands += missing,
            STEP_FAILURE => self.gaps.step_failures += missing,
            _ => self.gaps.states += missing,
        }
        self.expected[topic] = sequence.wrapping_add(1);
        self.read[topic] += 1;
    }

    /// The `end` record, once read: present only in a file that was finished.
    pub fn end(&self) -> Option<&Counts> {
        self.end.as_ref()
    }

    /// Why reading stopped before an `end` record (a file cut off by a crash, say), once it
    /// has stopped.
    pub fn stopped_early(&self) -> Option<&str> {
        self.stopped_early.as_deref()
    }

    /// Records missing so far, by sequence gaps.
    pub fn gaps(&self) -> Gaps {
        self.gaps
    }

    /// Records lost, as far as the file shows: sequence gaps, and where the file was
    /// finished, the writer's own count of drops plus any record it wrote that is not in
    /// the file; whichever is larger.
    pub fn lost(&self) -> Counts {
        let Some(end) = self.end else {
            return Counts {
                lost_commands: self.gaps.commands,
                lost_step_failures: self.gaps.step_failures,
                lost_states: self.gaps.states,
                ..Counts::default()
            };
        };
        let lost = |dropped: u64, written: u64, read: u64, gaps: u64| {
            (dropped + written.saturating_sub(read)).max(gaps)
        };
        Counts {
            lost_commands: lost(
                end.lost_commands,
                end.commands,
                self.read[COMMAND],
                self.gaps.commands,
            ),
            lost_step_failures: lost(
                end.lost_step_failures,
                end.step_failures,
                self.read[STEP_FAILURE],
                self.gaps.step_failures,
            ),
            lost_states: lost(
                end.lost_states,
                end.states,
                self.read[STATE],
                self.gaps.states,
            ),
            ..end
        }
    }
}

impl<R: Read> Iterator for Reader<R> {
    type Item = Result<Entry, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_entry().transpose()
    }
}

fn decode<T: for<'de> Deserialize<'de>>(
    topic: &'static str,
    sequence: u32,
    data: &[u8],
) -> Result<T, ReadError> {
    rmp_serde::from_slice(data).map_err(|e| ReadError::Payload {
        topic,
        sequence,
        reason: e.to_string(),
    })
}

/// A whole recording in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub scene: SceneRecord,
    pub entries: Vec<Entry>,
    pub end: Option<Counts>,
    /// Why reading stopped before the `end` record, if it did.
    pub stopped_early: Option<String>,
    pub gaps: Gaps,
}

/// Reads a whole recording into memory (for small files and tests; replay streams).
pub fn read_all(path: impl AsRef<Path>) -> Result<Recording, ReadError> {
    collect(Reader::open(path)?)
}

/// Reads a whole recording from bytes.
pub fn read_bytes(bytes: &[u8]) -> Result<Recording, ReadError> {
    collect(Reader::new(bytes)?)
}

fn collect<R: Read>(mut reader: Reader<R>) -> Result<Recording, ReadError> {
    let mut entries = Vec::new();
    while let Some(entry) = reader.next_entry()? {
        entries.push(entry);
    }
    Ok(Recording {
        scene: reader.scene.clone(),
        entries,
        end: reader.end,
        stopped_early: reader.stopped_early.clone(),
        gaps: reader.gaps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::protocol::{ControlCmd, ForceCmd};

    const SCENE: &str = r#"
name = "record"
[run]
integrator = "symplectic_euler"
dt = 0.01
[[particles]]
x = [0.0, 1.0, 0.0]
mass = 1.0
[[particles]]
x = [1.0, 1.0, 0.0]
v = [0.0, 0.5, 0.0]
mass = 2.0
[forces.gravity]
type = "gravity"
g = [0.0, -9.81, 0.0]
"#;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("particled-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        dir.join(name)
    }

    fn sim() -> Simulation {
        Scene::parse(SCENE, "record.toml").expect("scene").build()
    }

    #[test]
    fn records_come_back_in_order_and_bit_for_bit() {
        let path = temp("order.mcap");
        let mut rec = Recorder::start(&path, SCENE, "record.toml", 2).expect("start");
        let mut s = sim();
        rec.state_of(&s);
        let pull = RecordedCommand::Force(ForceCmd::Set {
            id: "pull".into(),
            particles: vec![1],
            force: [0.1, 0.2, 0.3],
            client: None,
        });
        rec.command(s.tick(), s.time(), pull.clone());
        super::super::apply::apply_to_sim(&mut s, &pull).expect("applies");
        let mut expected = vec![Entry::State(state_record(&sim()))];
        expected.push(Entry::Command(CommandRecord {
            tick: 0,
            t: 0.0,
            command: pull,
        }));
        for _ in 0..5 {
            s.step().expect("step");
            rec.state_of(&s);
            if s.tick() % 2 == 0 {
                expected.push(Entry::State(state_record(&s)));
            }
        }
        rec.step_failed(s.tick(), s.time(), "too many substeps");
        expected.push(Entry::StepFailure(StepFailureRecord {
            tick: 5,
            t: s.time(),
            reason: "too many substeps".into(),
            rolled_back: false,
        }));
        rec.rolled_back(s.tick(), s.time(), "energy growth");
        expected.push(Entry::StepFailure(StepFailureRecord {
            tick: 5,
            t: s.time(),
            reason: "energy growth".into(),
            rolled_back: true,
        }));
        rec.final_state_of(&s);
        expected.push(Entry::State(state_record(&s)));
        // Not doubled.
        rec.final_state_of(&s);
        let stats = rec.finish().expect("finish");
        assert_eq!(stats.counts.commands, 1);
        assert_eq!(stats.counts.states, 4);
        assert_eq!(stats.counts.step_failures, 2);
        assert_eq!(stats.counts.lost(), 0);

        let recording = read_all(&path).expect("reads");
        assert_eq!(recording.scene.text, SCENE);
        assert_eq!(recording.scene.name, "record.toml");
        assert_eq!(recording.scene.every, 2);
        assert_eq!(recording.entries, expected);
        assert_eq!(recording.end, Some(stats.counts));
        assert_eq!(recording.stopped_early, None);
        assert_eq!(recording.gaps, Gaps::default());
        // PartialEq on f64 would pass -0.0 == 0.0; the bits must match too.
        for (a, b) in recording.entries.iter().zip(&expected) {
            if let (Entry::State(a), Entry::State(b)) = (a, b) {
                let bits = |s: &StateRecord| {
                    s.x.iter()
                        .chain(&s.v)
                        .flatten()
                        .map(|c| c.to_bits())
                        .collect::<Vec<_>>()
                };
                assert_eq!(bits(a), bits(b));
            }
        }
        let _ = std::fs::remove_file(&path);
    }

    fn state_record(s: &Simulation) -> StateRecord {
        let v3 = |p: &Vec3| [p.x, p.y, p.z];
        StateRecord {
            tick: s.tick(),
            t: s.time(),
            x: s.x().iter().map(v3).collect(),
            v: s.v().iter().map(v3).collect(),
        }
    }

    #[test]
    fn log_time_stays_monotone_across_resets() {
        let mut clock = LogClock::default();
        assert_eq!(clock.at(0.0), 0);
        assert_eq!(clock.at(1.5), 1_500_000_000);
        assert_eq!(clock.at(0.0), 1_500_000_000);
        assert_eq!(clock.at(0.25), 1_750_000_000);
        assert_eq!(clock.at(f64::NAN), 1_750_000_000);
    }

    #[test]
    fn a_zero_rate_and_a_bad_scene_are_refused() {
        let path = temp("refused.mcap");
        assert!(matches!(
            Recorder::start(&path, SCENE, "record.toml", 0),
            Err(RecordError::ZeroRate)
        ));
        assert!(matches!(
            Recorder::start(&path, "name = 3", "bad.toml", 1),
            Err(RecordError::Scene(_))
        ));
    }

    /// A writer that falls behind: the stepping side never waits, counts every drop, and the
    /// file shows the loss both in its end record and as sequence gaps.
    #[test]
    fn a_full_queue_drops_and_counts_without_blocking() {
        let path = temp("lossy.mcap");
        let (go, gate) = sync_channel(1);
        let options = RecorderOptions {
            every: 1,
            queue: 4,
            // Two states of two particles.
            state_memory: 2 * 48 * 2,
        };
        let mut rec =
            Recorder::start_gated(&path, SCENE, "record.toml", options, Some(gate)).expect("start");
        let mut s = sim();
        let started = std::time::Instant::now();
        for i in 0..20u64 {
            rec.state_of(&s);
            rec.command(
                s.tick(),
                s.time(),
                RecordedCommand::Control(ControlCmd::Pause {}),
            );
            if i == 10 {
                rec.step_failed(s.tick(), s.time(), "x");
            }
            s.step().expect("step");
        }
        assert!(started.elapsed() < std::time::Duration::from_secs(1));
        let counts = rec.counts();
        // Queue room: 4 commands + 4 state slots; states in flight: 2, so commands take 6.
        assert_eq!(counts.states, 2);
        assert_eq!(counts.lost_states, 18);
        assert_eq!(counts.commands, 6);
        assert_eq!(counts.lost_commands, 14);
        assert_eq!(counts.lost_step_failures, 1);
        assert_eq!(rec.lost(), 33);
        go.send(()).expect("writer waits");
        let stats = rec.finish().expect("finish");
        assert_eq!(stats.counts, counts);

        let recording = read_all(&path).expect("reads");
        assert_eq!(recording.end, Some(counts));
        assert_eq!(recording.entries.len(), 8);
        // The last records were the dropped ones: gaps show only what came before a record
        // that made it, the end record shows all.
        let mut reader = Reader::open(&path).expect("opens");
        while reader.next_entry().expect("entry").is_some() {}
        assert_eq!(reader.lost().lost_commands, 14);
        assert_eq!(reader.lost().lost_step_failures, 1);
        // Replay refuses it, saying why.
        let err = crate::replay::replay(&path).unwrap_err();
        assert!(
            matches!(
                err,
                crate::replay::ReplayError::Lossy {
                    commands: 14,
                    step_failures: 1,
                    states: 18
                }
            ),
            "{err}"
        );
        let _ = std::fs::remove_file(&path);
    }
}
