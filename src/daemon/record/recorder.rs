//! The stepping thread's side of a recording: [`Recorder`] stamps each record and hands it to
//! the writer thread without ever waiting, dropping and counting what does not fit.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;

use super::format::{
    CommandRecord, Counts, SceneRecord, StateRecord, StepFailureRecord, COMMAND, FORMAT_VERSION,
    STATE, STEP_FAILURE,
};
use super::writer::{wall_ns, Item, Output, Stamp};
use super::RecordedCommand;
use crate::sim::{Scene, SceneError, Simulation, Vec3};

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
    pub(super) fn start_gated(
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_time_stays_monotone_across_resets() {
        let mut clock = LogClock::default();
        assert_eq!(clock.at(0.0), 0);
        assert_eq!(clock.at(1.5), 1_500_000_000);
        assert_eq!(clock.at(0.0), 1_500_000_000);
        assert_eq!(clock.at(0.25), 1_750_000_000);
        assert_eq!(clock.at(f64::NAN), 1_750_000_000);
    }
}
