//! Why a recording could not be made: the error both the stepping thread's side
//! ([`Recorder`](super::Recorder)) and the writer thread report, kept apart from both so that
//! the writer depends on it and not on the recorder.

use std::io;
use std::path::PathBuf;

use crate::sim::SceneError;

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
    #[error("cannot encode a {what} message as JSON: {source}")]
    EncodeJson {
        what: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("the recorded scene does not parse: {0}")]
    Scene(#[from] SceneError),
    #[error("the state rate must be at least 1 tick")]
    ZeroRate,
    #[error("the recording's writer thread panicked")]
    WriterPanicked,
}
