//! Turning messages into MessagePack payloads and back: the shape checks a payload passes
//! before serde sees it, the size and depth limits, and the errors a bad payload becomes.

use std::fmt;

use serde::de::{self, DeserializeOwned, IgnoredAny, Visitor};
use serde::{Deserialize, Deserializer, Serialize};

use super::{
    Code, ControlCmd, Error, Event, ForceCmd, Info, PackedState, ParamCmd, Snapshot, State, Stats,
};

/// How deeply nested a decoded payload may be; commands are at most three levels deep.
const MAX_DEPTH: usize = 32;

/// A top-level protocol message: what [`decode`] accepts.
///
/// Every message on the wire is a map with string keys. A command is also tagged: its `op` is
/// a string. [`decode`] checks this shape before the derived deserializer runs, because the
/// derived one is more lenient than the protocol: it takes a field's or a variant's position
/// for its name (`{"op": 3}` is the fourth variant, `{"op": "run_until", 0: 5.0}` sets `t`) and
/// a MessagePack array for a map (`["pause"]` is a pause).
pub trait Message: Serialize + DeserializeOwned {
    /// The message's name in error messages.
    const NAME: &'static str;
    /// Whether the message is internally tagged by `op`.
    const TAGGED: bool = false;
}

macro_rules! messages {
    ($($ty:ident $(tagged $tagged:literal)?),* $(,)?) => {$(
        impl Message for $ty {
            const NAME: &'static str = stringify!($ty);
            $(const TAGGED: bool = $tagged;)?
        }
    )*};
}

messages! {
    State, PackedState, Stats, Event, Error, Info, Snapshot,
    ForceCmd tagged true, ParamCmd tagged true, ControlCmd tagged true,
}

/// Why a payload could not be turned into a message, or a message into a payload.
///
/// Every variant is the client's fault except [`ProtocolError::Unencodable`]; [`Error::from`]
/// turns one into the `bad_request` (or `internal`) error a client receives.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error("empty payload, expected a msgpack-encoded {expected}")]
    Empty { expected: &'static str },

    #[error("payload of {size} bytes exceeds the limit of {limit} bytes")]
    TooLarge { size: usize, limit: usize },

    #[error("malformed {expected}: {error}")]
    Malformed {
        expected: &'static str,
        error: rmp_serde::decode::Error,
    },

    #[error("{count} unexpected bytes after the {expected} message")]
    TrailingBytes {
        expected: &'static str,
        count: usize,
    },

    #[error("invalid key `{key}`: {reason}")]
    BadKey { key: String, reason: String },

    #[error("cannot encode {what}: {error}")]
    Unencodable {
        what: &'static str,
        error: rmp_serde::encode::Error,
    },
}

impl From<&ProtocolError> for Error {
    fn from(e: &ProtocolError) -> Self {
        let code = match e {
            ProtocolError::Unencodable { .. } => Code::Internal,
            _ => Code::BadRequest,
        };
        Error::new(code, e.to_string())
    }
}

impl From<ProtocolError> for Error {
    fn from(e: ProtocolError) -> Self {
        Error::from(&e)
    }
}

/// Rejects a payload longer than `limit` bytes before any decoding work.
pub fn check_size(size: usize, limit: usize) -> Result<(), ProtocolError> {
    if size > limit {
        Err(ProtocolError::TooLarge { size, limit })
    } else {
        Ok(())
    }
}

/// Decodes one message that must fill the whole payload.
///
/// A payload that does not decode becomes, through [`Error::from`], an [`Error`] with code
/// [`Code::BadRequest`] whose message names the message type and quotes serde's message,
/// which names the offending field or variant.
///
/// Numbers: every `f64` field also accepts an integer (a Python client writes `1` for `1.0`);
/// integer fields reject floats and negative values. Parameter values are
/// [`WireValue`](super::WireValue)s, which keep integers and floats apart, so a parameter's
/// owner decides whether `100` is acceptable for a float (see
/// [`WireValue::as_f64`](super::WireValue::as_f64)).
pub fn decode<T: Message>(payload: &[u8]) -> Result<T, ProtocolError> {
    let expected = T::NAME;
    if payload.is_empty() {
        return Err(ProtocolError::Empty { expected });
    }
    let malformed = |error| ProtocolError::Malformed { expected, error };
    let mut probe = rmp_serde::Deserializer::new(payload);
    probe.set_max_depth(MAX_DEPTH);
    probe
        .deserialize_map(ShapeProbe { tagged: T::TAGGED })
        .map_err(malformed)?;

    let mut rest = payload;
    let mut de = rmp_serde::Deserializer::new(&mut rest);
    de.set_max_depth(MAX_DEPTH);
    let value = T::deserialize(&mut de).map_err(malformed)?;
    if !rest.is_empty() {
        return Err(ProtocolError::TrailingBytes {
            expected,
            count: rest.len(),
        });
    }
    Ok(value)
}

/// [`check_size`], then [`decode`].
pub fn decode_bounded<T: Message>(payload: &[u8], limit: usize) -> Result<T, ProtocolError> {
    check_size(payload.len(), limit)?;
    decode(payload)
}

/// Accepts a map whose keys are all strings and, when `tagged`, whose `op` is a string.
struct ShapeProbe {
    tagged: bool,
}

impl<'de> Visitor<'de> for ShapeProbe {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        if self.tagged {
            f.write_str("a map with string keys and a string `op`")
        } else {
            f.write_str("a map with string keys")
        }
    }

    fn visit_map<A: de::MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut op = false;
        while let Some(key) = map.next_key::<KeyName>()? {
            if self.tagged && key.0 == "op" {
                map.next_value::<OpName>()?;
                op = true;
            } else {
                map.next_value::<IgnoredAny>()?;
            }
        }
        if self.tagged && !op {
            return Err(de::Error::missing_field("op"));
        }
        Ok(())
    }
}

/// A map key that must be a string (the derived deserializers also take integers).
struct KeyName(String);

impl<'de> Deserialize<'de> for KeyName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = KeyName;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a string key")
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<KeyName, E> {
                Ok(KeyName(s.to_owned()))
            }
        }
        d.deserialize_str(V)
    }
}

/// The value of `op`, which must be a string.
struct OpName;

impl<'de> Deserialize<'de> for OpName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = OpName;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("the name of an operation, as a string")
            }
            fn visit_str<E: de::Error>(self, _: &str) -> Result<OpName, E> {
                Ok(OpName)
            }
        }
        d.deserialize_str(V)
    }
}

/// Appends `value`, encoded with field names, to `buf` (which a publisher can reuse).
pub fn encode_into<T: Serialize + ?Sized>(
    value: &T,
    buf: &mut Vec<u8>,
) -> Result<(), ProtocolError> {
    rmp_serde::encode::write_named(buf, value).map_err(|error| ProtocolError::Unencodable {
        what: std::any::type_name::<T>(),
        error,
    })
}

/// `value` encoded with field names.
///
/// # Panics
///
/// If `value`'s `Serialize` implementation fails, which the messages of this module never do
/// (every sequence has a known length and nothing nests 1024 deep); use [`encode_into`] for
/// other types.
pub fn encode<T: Serialize + ?Sized>(value: &T) -> Vec<u8> {
    let mut buf = Vec::new();
    if let Err(e) = encode_into(value, &mut buf) {
        panic!("{e}");
    }
    buf
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::tests::{bad_request, python};
    use serde_json::json;

    #[test]
    fn messages_are_maps_with_field_names() {
        let doc: serde_json::Value = rmp_serde::from_slice(&encode(&ControlCmd::Step { n: 3 }))
            .expect("msgpack map decodes as a document");
        assert_eq!(doc, json!({"op": "step", "n": 3}));

        let doc: serde_json::Value =
            rmp_serde::from_slice(&encode(&ControlCmd::Pause {})).expect("decodes");
        assert_eq!(doc, json!({"op": "pause"}));

        // Optional fields are left out, not sent as nil.
        let doc: serde_json::Value = rmp_serde::from_slice(&encode(&State {
            tick: 1,
            t: 0.5,
            x: vec![[1.0, 2.0, 3.0]],
            v: None,
        }))
        .expect("decodes");
        assert_eq!(doc, json!({"tick": 1, "t": 0.5, "x": [[1.0, 2.0, 3.0]]}));

        let doc: serde_json::Value =
            rmp_serde::from_slice(&encode(&Error::unsupported("no"))).expect("decodes");
        assert_eq!(doc, json!({"code": "unsupported", "message": "no"}));
    }

    #[test]
    fn hand_written_msgpack_decodes() {
        // {"op": "pause"}: fixmap(1), fixstr(2) "op", fixstr(5) "pause".
        let bytes = [0x81, 0xa2, b'o', b'p', 0xa5, b'p', b'a', b'u', b's', b'e'];
        assert_eq!(
            decode::<ControlCmd>(&bytes).expect("decodes"),
            ControlCmd::Pause {}
        );
        // {"op": "run_until", "t": 2}: the time as a positive fixint.
        let mut bytes = vec![0x82, 0xa2, b'o', b'p', 0xa9];
        bytes.extend_from_slice(b"run_until");
        bytes.extend_from_slice(&[0xa1, b't', 0x02]);
        assert_eq!(
            decode::<ControlCmd>(&bytes).expect("decodes"),
            ControlCmd::RunUntil { t: 2.0 }
        );
    }

    #[test]
    fn unknown_and_missing_ops_are_rejected() {
        let message = bad_request::<ControlCmd>(&python(json!({"op": "paus"})));
        assert!(message.contains("unknown variant `paus`"), "{message}");
        assert!(
            message.contains("run_until"),
            "lists the valid ops: {message}"
        );

        let message = bad_request::<ControlCmd>(&python(json!({"n": 3})));
        assert!(message.contains("missing field `op`"), "{message}");

        // The derived deserializer alone would take 3 as the index of `clear`.
        let message = bad_request::<ForceCmd>(&python(json!({"op": 3})));
        assert!(
            message.contains("invalid type: integer `3`, expected the name of an operation"),
            "{message}"
        );
    }

    #[test]
    fn payloads_that_are_not_maps_with_string_keys_are_rejected() {
        // The derived deserializer alone would read an array as the fields in order.
        let message = bad_request::<ControlCmd>(&python(json!(["pause"])));
        assert!(message.contains("invalid type: sequence"), "{message}");
        let message = bad_request::<State>(&python(json!([1, 0.5, [[0, 0, 0]]])));
        assert!(message.contains("invalid type: sequence"), "{message}");

        // ...and an integer key as the index of a field: here 0 would be `t`.
        let mut bytes = vec![0x82, 0xa2, b'o', b'p', 0xa9];
        bytes.extend_from_slice(b"run_until");
        bytes.extend_from_slice(&[0x00, 0x05]);
        let message = bad_request::<ControlCmd>(&bytes);
        assert!(
            message.contains("invalid type: integer `0`, expected a string key"),
            "{message}"
        );

        let message = bad_request::<ControlCmd>(&python(json!("pause")));
        assert!(
            message.contains("invalid type: string \"pause\""),
            "{message}"
        );
    }

    #[test]
    fn payloads_that_are_not_one_message_are_rejected() {
        let message = bad_request::<ControlCmd>(&[]);
        assert_eq!(
            message,
            "empty payload, expected a msgpack-encoded ControlCmd"
        );

        let mut two = encode(&ControlCmd::Pause {});
        let second = encode(&ControlCmd::Resume {});
        two.extend(&second);
        let message = bad_request::<ControlCmd>(&two);
        assert_eq!(
            message,
            format!(
                "{} unexpected bytes after the ControlCmd message",
                second.len()
            )
        );

        let truncated = &encode(&ControlCmd::RunUntil { t: 1.0 })[..6];
        let message = bad_request::<ControlCmd>(truncated);
        assert!(message.starts_with("malformed ControlCmd"), "{message}");

        let message = bad_request::<ControlCmd>(b"{\"op\": \"pause\"}");
        assert!(
            message.starts_with("malformed ControlCmd"),
            "JSON is not msgpack: {message}"
        );
    }

    #[test]
    fn oversized_payloads_are_rejected_before_decoding() {
        let payload = encode(&ControlCmd::Pause {});
        assert!(decode_bounded::<ControlCmd>(&payload, payload.len()).is_ok());
        let err =
            decode_bounded::<ControlCmd>(&payload, payload.len() - 1).expect_err("one byte over");
        assert!(matches!(
            err,
            ProtocolError::TooLarge { size: 10, limit: 9 }
        ));
        assert_eq!(
            Error::from(err),
            Error::bad_request("payload of 10 bytes exceeds the limit of 9 bytes")
        );
        assert!(check_size(0, 0).is_ok());
    }

    #[test]
    fn deep_nesting_is_rejected() {
        let mut nested = json!(1);
        for _ in 0..100 {
            nested = json!([nested]);
        }
        let payload = python(json!({"op": "set", "values": {"x": nested}}));
        let message = bad_request::<ParamCmd>(&payload);
        assert!(message.contains("depth limit exceeded"), "{message}");
    }
}
