//! The stepping thread's side of a recording: [`Recorder`] stamps each record and hands it to
//! the writer thread without ever waiting, dropping and counting what does not fit.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;

use super::error::RecordError;
use super::format::{
    CommandRecord, Counts, SceneRecord, StateRecord, StepFailureRecord, COMMAND, FORMAT_VERSION,
    STATE, STEP_FAILURE,
};
use super::foxglove::Sample;
use super::look::Look;
use super::writer::{wall_ns, Frame, Item, Output, Stamp};
use super::RecordedCommand;
use crate::sim::{Scene, Simulation, Vec3};

/// What a finished recording holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    pub counts: Counts,
    /// Size of the file.
    pub bytes: u64,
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
    /// View frames (the Foxglove channels `/scene`, `/tf`, `/stats`) per second of simulated
    /// time, at most: a recorded state gets one when its time reaches the next multiple of
    /// `1 / view_rate`, and so does the last. 0: none (the channels are declared but empty).
    pub view_rate: u32,
}

/// States in flight at most, whatever the memory allows.
pub const MAX_STATE_BUFFERS: usize = 8192;

/// View frames per simulated second by default: video's rate, smooth enough at real-time
/// playback, and half the size of 60.
pub const DEFAULT_VIEW_RATE: u32 = 30;

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            every: 1,
            queue: 8192,
            state_memory: 64 << 20,
            view_rate: DEFAULT_VIEW_RATE,
        }
    }
}

/// How a state is pushed: due by the state rate, the last one, or only a view frame for the
/// last one, which is already recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Push {
    Due,
    Last,
    FrameOnly,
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
    /// The tick of the last record when it was a state, and whether it had a view frame (so
    /// that a final state is not doubled, and has one).
    last_state: Option<(u64, bool)>,
    /// Simulated time between view frames (ns; 0: none), and the `log_time` the next is due.
    view_period: u64,
    next_view: u64,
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
        let look = Look::of(&Scene::parse(scene_text, scene_name)?);
        let scene = SceneRecord {
            format: FORMAT_VERSION,
            name: scene_name.to_string(),
            text: scene_text.to_string(),
            every: options.every,
            version: env!("CARGO_PKG_VERSION").to_string(),
        };
        let out = Output::create(path, &scene, look)?;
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
            view_period: match options.view_rate {
                0 => 0,
                rate => (1_000_000_000 / u64::from(rate)).max(1),
            },
            next_view: 0,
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

    /// Records the state at `tick` if it is due (its view frames have no `/stats`: there is
    /// no simulation to take them from).
    pub fn state(&mut self, tick: u64, t: f64, x: &[[f64; 3]], v: &[[f64; 3]]) {
        if self.is_due(tick) {
            let fill = |bx: &mut [[f64; 3]], bv: &mut [[f64; 3]]| {
                bx.copy_from_slice(x);
                bv.copy_from_slice(v);
            };
            self.push_state(tick, t, (x.len(), v.len()), fill, None, Push::Due);
        }
    }

    /// Records the simulation's state if it is due.
    pub fn state_of(&mut self, sim: &Simulation) {
        if self.is_due(sim.tick()) {
            self.push_sim(sim, Push::Due);
        }
    }

    /// Records the simulation's state whether or not it is due (the last state before
    /// [`finish`](Self::finish)), with a view frame; if the last record already is the state
    /// at this tick, only its view frame, if it had none.
    pub fn final_state_of(&mut self, sim: &Simulation) {
        match self.last_state {
            Some((tick, framed)) if tick == sim.tick() => {
                if !framed && self.view_period > 0 {
                    self.push_sim(sim, Push::FrameOnly);
                }
            }
            _ => self.push_sim(sim, Push::Last),
        }
    }

    fn push_sim(&mut self, sim: &Simulation, push: Push) {
        let (x, v) = (sim.x(), sim.v());
        let fill = |bx: &mut [[f64; 3]], bv: &mut [[f64; 3]]| {
            copy_vec3(bx, x);
            copy_vec3(bv, v);
        };
        let sizes = (x.len(), v.len());
        self.push_state(sim.tick(), sim.time(), sizes, fill, Some(sim), push);
    }

    /// Fills a buffer from the pool (or a new one while the pool may grow) and queues it,
    /// with a view frame if one is due (or it is the last), its sample taken from `sim`.
    fn push_state(
        &mut self,
        tick: u64,
        t: f64,
        (nx, nv): (usize, usize),
        fill: impl FnOnce(&mut [[f64; 3]], &mut [[f64; 3]]),
        sim: Option<&Simulation>,
        push: Push,
    ) {
        let frame_only = push == Push::FrameOnly;
        let stamp = if frame_only {
            // No state record: no state sequence number either.
            Stamp {
                sequence: 0,
                log_time: self.clock.at(t),
                publish_time: wall_ns(),
            }
        } else {
            self.stamp(STATE, t)
        };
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
            if !frame_only {
                self.counts.lost_states += 1;
                self.warn_lost();
            }
            return;
        };
        record.tick = tick;
        record.t = t;
        record.x.resize(nx, [0.0; 3]);
        record.v.resize(nv, [0.0; 3]);
        fill(&mut record.x, &mut record.v);
        let frame = self
            .view_due(stamp.log_time, push != Push::Due)
            .then(|| Frame {
                sample: sim.map(Sample::of),
            });
        let framed = frame.is_some();
        let item = match frame {
            Some(frame) if frame_only => Item::Frame(stamp, record, frame),
            None if frame_only => {
                // No views recorded: the buffer goes, and the pool may allocate another.
                self.buffers -= 1;
                return;
            }
            frame => Item::State(stamp, record, frame),
        };
        let sent = self.send(item);
        if !sent {
            // The buffer went with the item: the pool may allocate another.
            self.buffers -= 1;
        }
        if frame_only {
            if sent {
                self.last_state = Some((tick, true));
            }
        } else if sent {
            self.counts.states += 1;
            self.last_state = Some((tick, framed));
        } else {
            self.counts.lost_states += 1;
        }
    }

    /// Whether a state at `log_time` gets a view frame; if so, schedules the next one at the
    /// following multiple of the period.
    fn view_due(&mut self, log_time: u64, last: bool) -> bool {
        if self.view_period == 0 || (log_time < self.next_view && !last) {
            return false;
        }
        let period = self.view_period;
        self.next_view = (log_time / period).saturating_add(1).saturating_mul(period);
        true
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
    fn view_frames_fall_on_the_first_state_at_or_past_each_multiple_of_the_period() {
        let path = std::env::temp_dir().join(format!("particled-view-{}.mcap", std::process::id()));
        let scene = "name = \"view\"\n[[particles]]\nx = [0.0, 0.0, 0.0]\nmass = 1.0\n";
        let options = RecorderOptions {
            view_rate: 60,
            ..RecorderOptions::default()
        };
        let mut rec = Recorder::start_with(&path, scene, "view.toml", options).expect("start");
        // States 5 ms apart against a 16.67 ms period: a frame at the first state at or past
        // each multiple, 0, 20 (16.7), 35 (33.3), 50 (50.0), 70 (66.7) ms.
        let due: Vec<u64> = (0..15u64)
            .map(|k| k * 5_000_000)
            .filter(|&t| rec.view_due(t, false))
            .collect();
        assert_eq!(due, [0, 20, 35, 50, 70].map(|ms| ms * 1_000_000));
        // The last state gets one whenever it comes.
        assert!(!rec.view_due(51_000_000, false));
        assert!(rec.view_due(51_000_000, true));
        drop(rec);
        let _ = std::fs::remove_file(&path);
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
}
