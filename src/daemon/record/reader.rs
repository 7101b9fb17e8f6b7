//! Reading a recording back, record by record or whole, tolerating a file cut off by a crash
//! and telling from sequence gaps and the end record what was lost.

use std::collections::HashMap;
use std::fs::File;
use std::io::{self, BufReader, Read};
use std::path::{Path, PathBuf};

use mcap::sans_io::LinearReaderOptions;
use serde::Deserialize;

use super::format::{
    topic, CommandRecord, Counts, SceneRecord, StateRecord, StepFailureRecord, COMMAND,
    FORMAT_VERSION, STATE, STEP_FAILURE,
};

/// Records the reader accepts at most (a corrupt length must not allocate gigabytes).
const RECORD_LENGTH_LIMIT: usize = 1 << 28;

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
