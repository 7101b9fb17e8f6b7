//! `P/cmd/param`: setting and reading named parameters, and [`WireValue`], the typed value a
//! parameter has on the wire (also in `info.params` and a snapshot's `params`).

use std::collections::BTreeMap;
use std::fmt;

use serde::de::{self, IgnoredAny, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::{Error, Vec3};

/// `P/cmd/param`: named parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum ParamCmd {
    /// Applied together at one step boundary, or none is.
    Set { values: BTreeMap<String, WireValue> },
    /// Current values (as a query only); every parameter when `names` is absent.
    Get {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        names: Option<Vec<String>>,
    },
}

impl ParamCmd {
    /// Checks the shape: a `set` names at least one parameter. Names, types and ranges are the
    /// parameter table's to check.
    pub fn validate(&self) -> Result<(), Error> {
        match self {
            ParamCmd::Set { values } if values.is_empty() => {
                Err(Error::bad_request("set needs at least one value"))
            }
            _ => Ok(()),
        }
    }
}

/// A parameter value on the wire: a bool, an integer, a float, a string or an `[x, y, z]`.
///
/// Integers and floats stay apart (`1` is `Int`, `1.0` is `Float`); use [`WireValue::as_f64`]
/// to read a float parameter that a client may have written as an integer. An array of three
/// numbers, integers or floats, is a `Vec3`.
#[derive(Debug, Clone, PartialEq)]
pub enum WireValue {
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Vec3(Vec3),
}

impl WireValue {
    /// The name of the value's type, for error messages.
    pub fn type_name(&self) -> &'static str {
        match self {
            WireValue::Bool(_) => "bool",
            WireValue::Int(_) => "integer",
            WireValue::Float(_) => "float",
            WireValue::Str(_) => "string",
            WireValue::Vec3(_) => "vector",
        }
    }

    /// A float, or an integer read as a float.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            WireValue::Float(x) => Some(x),
            WireValue::Int(i) => Some(i as f64),
            _ => None,
        }
    }

    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            WireValue::Int(i) => Some(i),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            WireValue::Str(s) => Some(s),
            _ => None,
        }
    }

    pub fn as_vec3(&self) -> Option<Vec3> {
        match *self {
            WireValue::Vec3(v) => Some(v),
            _ => None,
        }
    }

    /// False for a NaN or infinite float or vector component.
    pub fn is_finite(&self) -> bool {
        match self {
            WireValue::Float(x) => x.is_finite(),
            WireValue::Vec3(v) => v.iter().all(|c| c.is_finite()),
            _ => true,
        }
    }
}

impl From<bool> for WireValue {
    fn from(b: bool) -> Self {
        WireValue::Bool(b)
    }
}

impl From<i64> for WireValue {
    fn from(i: i64) -> Self {
        WireValue::Int(i)
    }
}

impl From<f64> for WireValue {
    fn from(x: f64) -> Self {
        WireValue::Float(x)
    }
}

impl From<&str> for WireValue {
    fn from(s: &str) -> Self {
        WireValue::Str(s.to_owned())
    }
}

impl From<String> for WireValue {
    fn from(s: String) -> Self {
        WireValue::Str(s)
    }
}

impl From<Vec3> for WireValue {
    fn from(v: Vec3) -> Self {
        WireValue::Vec3(v)
    }
}

impl Serialize for WireValue {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            WireValue::Bool(b) => serializer.serialize_bool(*b),
            WireValue::Int(i) => serializer.serialize_i64(*i),
            WireValue::Float(x) => serializer.serialize_f64(*x),
            WireValue::Str(s) => serializer.serialize_str(s),
            WireValue::Vec3(v) => v.serialize(serializer),
        }
    }
}

// Written by hand rather than `#[serde(untagged)]`: an untagged enum reports every mismatch as
// "data did not match any variant", and a three-element check needs the exact length.
impl<'de> Deserialize<'de> for WireValue {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_any(WireValueVisitor)
    }
}

struct WireValueVisitor;

impl<'de> Visitor<'de> for WireValueVisitor {
    type Value = WireValue;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a bool, an integer, a float, a string or an [x, y, z] array of numbers")
    }

    fn visit_bool<E: de::Error>(self, b: bool) -> Result<WireValue, E> {
        Ok(WireValue::Bool(b))
    }

    fn visit_i64<E: de::Error>(self, i: i64) -> Result<WireValue, E> {
        Ok(WireValue::Int(i))
    }

    fn visit_u64<E: de::Error>(self, u: u64) -> Result<WireValue, E> {
        i64::try_from(u)
            .map(WireValue::Int)
            .map_err(|_| E::invalid_value(de::Unexpected::Unsigned(u), &"an integer below 2^63"))
    }

    fn visit_f64<E: de::Error>(self, x: f64) -> Result<WireValue, E> {
        Ok(WireValue::Float(x))
    }

    fn visit_str<E: de::Error>(self, s: &str) -> Result<WireValue, E> {
        Ok(WireValue::Str(s.to_owned()))
    }

    fn visit_string<E: de::Error>(self, s: String) -> Result<WireValue, E> {
        Ok(WireValue::Str(s))
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<WireValue, A::Error> {
        const EXPECTED: &str = "an [x, y, z] array of 3 numbers";
        let mut v = [0.0; 3];
        for (i, c) in v.iter_mut().enumerate() {
            *c = seq
                .next_element::<f64>()?
                .ok_or_else(|| de::Error::invalid_length(i, &EXPECTED))?;
        }
        let mut len = 3;
        while seq.next_element::<IgnoredAny>()?.is_some() {
            len += 1;
        }
        if len != 3 {
            return Err(de::Error::invalid_length(len, &EXPECTED));
        }
        Ok(WireValue::Vec3(v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::decode;
    use crate::protocol::tests::{bad_request, python};
    use serde_json::json;

    #[test]
    fn parameter_values_keep_their_type() {
        let cmd: ParamCmd = decode(&python(json!({
            "op": "set",
            "values": {
                "penalty.k": 1000, "dt": 0.001, "integrator": "rk4",
                "floor.enabled": true, "gravity.g": [0, -9.81, 0],
                "big": -5
            }
        })))
        .expect("decodes");
        let ParamCmd::Set { values } = cmd else {
            panic!("expected set, got {cmd:?}");
        };
        assert_eq!(values["penalty.k"], WireValue::Int(1000));
        assert_eq!(values["penalty.k"].as_f64(), Some(1000.0));
        assert_eq!(values["dt"], WireValue::Float(0.001));
        assert_eq!(values["dt"].as_i64(), None);
        assert_eq!(values["integrator"], WireValue::from("rk4"));
        assert_eq!(values["floor.enabled"], WireValue::Bool(true));
        assert_eq!(values["gravity.g"], WireValue::Vec3([0.0, -9.81, 0.0]));
        assert_eq!(values["big"], WireValue::Int(-5));
    }

    #[test]
    fn parameter_values_of_other_shapes_are_rejected() {
        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "set", "values": {"gravity.g": [0, -9.81]}
        })));
        assert!(message.contains("invalid length 2"), "{message}");

        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "set", "values": {"gravity.g": [0, -9.81, 0, 1]}
        })));
        assert!(message.contains("invalid length 4"), "{message}");

        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "set", "values": {"x": {"nested": 1}}
        })));
        assert!(message.contains("a bool, an integer, a float"), "{message}");

        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "set", "values": {"x": u64::MAX}
        })));
        assert!(message.contains("below 2^63"), "{message}");

        let message = bad_request::<ParamCmd>(&python(json!({
            "op": "set", "values": {"x": ["a", 1, 2]}
        })));
        assert!(message.contains("invalid type: string"), "{message}");
    }

    #[test]
    fn wire_values_read_as_what_they_hold() {
        assert_eq!(WireValue::Int(3).as_f64(), Some(3.0));
        assert_eq!(WireValue::Float(3.5).as_f64(), Some(3.5));
        assert_eq!(WireValue::Bool(true).as_f64(), None);
        assert_eq!(WireValue::from("rk4").as_str(), Some("rk4"));
        assert_eq!(
            WireValue::Vec3([1.0, 2.0, 3.0]).as_vec3(),
            Some([1.0, 2.0, 3.0])
        );
        assert!(!WireValue::Float(f64::NAN).is_finite());
        assert!(!WireValue::Vec3([0.0, f64::INFINITY, 0.0]).is_finite());
        assert!(WireValue::Int(i64::MAX).is_finite());
        assert_eq!(WireValue::Int(1).type_name(), "integer");
    }
}
