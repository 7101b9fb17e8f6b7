//! The payload of a `reply_err`: an error code a client can act on, and a message for people.

use std::fmt;

use serde::{Deserialize, Serialize};

/// The payload of a `reply_err`: why a command or query failed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[error("{code}: {message}")]
pub struct Error {
    pub code: Code,
    pub message: String,
}

/// The class of an [`Error`], so that a client can act on it without parsing the message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Code {
    /// The payload does not decode, or a field has the wrong shape.
    BadRequest,
    /// A particle, force or parameter named by the command does not exist.
    NotFound,
    /// A value is outside its valid range, or not finite.
    OutOfRange,
    /// The command does not apply now (e.g. `step` while running).
    IncorrectState,
    /// The command is valid but this daemon does not do it (e.g. a parameter of an integrator
    /// that is not in use).
    Unsupported,
    /// The simulation stopped a `step` or `run_until`: a step blew up or failed (the
    /// `blowup` event says why), and the run is paused at the last good state. A verdict of
    /// the simulation on its own numbers, not a fault of the daemon (a protocol addition,
    /// `error.blowup`).
    Blowup,
    /// A fault in the daemon.
    Internal,
}

impl Code {
    /// The name on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            Code::BadRequest => "bad_request",
            Code::NotFound => "not_found",
            Code::OutOfRange => "out_of_range",
            Code::IncorrectState => "incorrect_state",
            Code::Unsupported => "unsupported",
            Code::Blowup => "blowup",
            Code::Internal => "internal",
        }
    }
}

impl fmt::Display for Code {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Error {
    pub fn new(code: Code, message: impl Into<String>) -> Self {
        Error {
            code,
            message: message.into(),
        }
    }

    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(Code::BadRequest, message)
    }

    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(Code::NotFound, message)
    }

    pub fn out_of_range(message: impl Into<String>) -> Self {
        Self::new(Code::OutOfRange, message)
    }

    pub fn incorrect_state(message: impl Into<String>) -> Self {
        Self::new(Code::IncorrectState, message)
    }

    pub fn unsupported(message: impl Into<String>) -> Self {
        Self::new(Code::Unsupported, message)
    }

    pub fn blowup(message: impl Into<String>) -> Self {
        Self::new(Code::Blowup, message)
    }

    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(Code::Internal, message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each code is sent by the name `as_str` gives and read back from it.
    #[test]
    fn codes_go_on_the_wire_by_their_names() {
        let codes = [
            (Code::BadRequest, "bad_request"),
            (Code::NotFound, "not_found"),
            (Code::OutOfRange, "out_of_range"),
            (Code::IncorrectState, "incorrect_state"),
            (Code::Unsupported, "unsupported"),
            (Code::Blowup, "blowup"),
            (Code::Internal, "internal"),
        ];
        for (code, name) in codes {
            assert_eq!(code.as_str(), name);
            assert_eq!(serde_json::to_value(code).expect("encodes"), name);
            let back: Code = serde_json::from_value(name.into()).expect("decodes");
            assert_eq!(back, code);
        }
        let error = Error::blowup("step failed: blew up");
        assert_eq!(error.to_string(), "blowup: step failed: blew up");
    }
}
