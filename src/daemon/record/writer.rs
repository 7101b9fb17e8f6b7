//! The writer thread: owns the MCAP file, writes what the [`Recorder`](super::Recorder)
//! queues, flushes whenever the queue runs dry, and closes the file at the end. The
//! Foxglove channels' JSON is encoded here, off the stepping thread.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError};
use std::time::{SystemTime, UNIX_EPOCH};

use mcap::records::MessageHeader;
use serde::Serialize;

use super::error::RecordError;
use super::format::{
    topic, CommandRecord, Counts, SceneRecord, StateRecord, StepFailureRecord, MESSAGE_ENCODING,
    PROFILE,
};
use super::foxglove::{
    self, JsonSchema, Sample, StatsMessage, FRAME_TRANSFORM, JSON, JSON_SCHEMA, SCENE_UPDATE, STATS,
};
use super::look::Look;

/// What the stepping thread hands to the writer.
pub(super) enum Item {
    Command(Stamp, CommandRecord),
    StepFailure(Stamp, StepFailureRecord),
    /// A state, and whether it also gets a view frame on the Foxglove channels.
    State(Stamp, StateRecord, Option<Frame>),
    /// Only the view frame of a state already written (the last one, whose frame was not
    /// due when it was recorded).
    Frame(Stamp, StateRecord, Frame),
    /// Write the `end` record and close the file.
    Finish(Stamp, Counts),
}

/// A view frame is due with a state: `/scene` and `/tf`, and `/stats` when there is a sample.
#[derive(Clone, Copy)]
pub(super) struct Frame {
    pub(super) sample: Option<Sample>,
}

/// Message header fields decided on the stepping thread.
#[derive(Clone, Copy)]
pub(super) struct Stamp {
    pub(super) sequence: u32,
    pub(super) log_time: u64,
    pub(super) publish_time: u64,
}

pub(super) fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The Foxglove channels: what is drawn, the channel ids, and what they have written.
struct View {
    look: Look,
    /// Channel ids: `/scene`, `/tf`, `/stats`.
    channels: [u16; 3],
    /// Messages written per channel, their sequence numbers.
    written: [u32; 3],
    /// `log_time` and `publish_time` of the last stats message, for its successor's rtf.
    last_stats: Option<(u64, u64)>,
}

/// The MCAP file being written and its channels.
pub(super) struct Output {
    path: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    /// Channel ids: command, step failure, state, end.
    channels: [u16; 4],
    view: View,
    buf: Vec<u8>,
}

impl Output {
    /// Creates the file and writes the header, the channels and the scene, flushed.
    pub(super) fn create(
        path: &Path,
        scene: &SceneRecord,
        look: Look,
    ) -> Result<Output, RecordError> {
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
        let mut json_channel = |topic: &str, schema: JsonSchema| {
            let id = mcap.add_schema(schema.name, JSON_SCHEMA, schema.text.as_bytes())?;
            mcap.add_channel(id, topic, JSON, &no_metadata)
        };
        let view_channels = [
            json_channel(topic::VIEW, SCENE_UPDATE).map_err(mcap_err)?,
            json_channel(topic::TRANSFORM, FRAME_TRANSFORM).map_err(mcap_err)?,
            json_channel(topic::STATS, STATS).map_err(mcap_err)?,
        ];
        let mut out = Output {
            path: path.to_path_buf(),
            mcap,
            channels,
            view: View {
                look,
                channels: view_channels,
                written: [0; 3],
                last_stats: None,
            },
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
    pub(super) fn run(
        mut self,
        rx: Receiver<Item>,
        free: SyncSender<StateRecord>,
    ) -> Result<(), RecordError> {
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
                    Item::State(stamp, record, frame) => {
                        self.write(self.channels[2], stamp, "state", &record)?;
                        if let Some(frame) = frame {
                            self.write_frame(stamp, &record, frame)?;
                        }
                        // The pool is as large as the buffers in circulation: never full.
                        let _ = free.try_send(record);
                    }
                    Item::Frame(stamp, record, frame) => {
                        self.write_frame(stamp, &record, frame)?;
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

    /// Writes the Foxglove channels' messages for a state, with the state's times.
    fn write_frame(
        &mut self,
        stamp: Stamp,
        record: &StateRecord,
        frame: Frame,
    ) -> Result<(), RecordError> {
        let log_time = stamp.log_time;
        self.buf.clear();
        foxglove::write_scene_update(
            &mut self.buf,
            &self.view.look,
            log_time,
            record.tick,
            &record.x,
        )
        .map_err(|source| json_err("scene update", source))?;
        self.write_view(0, stamp)?;
        self.buf.clear();
        foxglove::write_frame_transform(&mut self.buf, log_time)
            .map_err(|source| json_err("frame transform", source))?;
        self.write_view(1, stamp)?;
        let Some(sample) = frame.sample else {
            return Ok(());
        };
        let rtf = self.view.last_stats.and_then(|(log, wall)| {
            let wall = stamp.publish_time.checked_sub(wall).filter(|&w| w > 0)?;
            Some(log_time.saturating_sub(log) as f64 / wall as f64)
        });
        self.view.last_stats = Some((log_time, stamp.publish_time));
        let stats = StatsMessage::new(record.tick, record.t, record.x.len(), &sample, rtf);
        self.buf.clear();
        foxglove::write_stats(&mut self.buf, &stats).map_err(|source| json_err("stats", source))?;
        self.write_view(2, stamp)
    }

    /// Writes `buf` on the Foxglove channel `k` (`/scene`, `/tf`, `/stats`).
    fn write_view(&mut self, k: usize, stamp: Stamp) -> Result<(), RecordError> {
        let sequence = self.view.written[k];
        self.view.written[k] = sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id: self.view.channels[k],
            sequence,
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

fn json_err(what: &'static str, source: serde_json::Error) -> RecordError {
    RecordError::EncodeJson { what, source }
}
