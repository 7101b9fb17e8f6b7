//! Named run-time parameters: list them, read one, set several at once with validation.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A parameter value. Vectors are `[x, y, z]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Value {
    Bool(bool),
    Int(i64),
    Float(f64),
    Vec3([f64; 3]),
    Str(String),
}

/// The type of a parameter, as listed by `info`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    Bool,
    Int,
    Float,
    Vec3,
    Str,
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Kind::Bool => "bool",
            Kind::Int => "int",
            Kind::Float => "float",
            Kind::Vec3 => "vec3",
            Kind::Str => "str",
        })
    }
}

/// One parameter: its full dotted name, type, current value, valid range and meaning.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Param {
    pub name: String,
    #[serde(rename = "type")]
    pub kind: Kind,
    pub value: Value,
    /// Smallest valid value (for vectors: of every component; for ints and floats: the value).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
    /// True when `min` itself is not allowed (stiffness > 0, say).
    #[serde(skip)]
    pub min_exclusive: bool,
    /// For string parameters: the allowed values.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub choices: Option<Vec<String>>,
    pub doc: String,
}

impl Param {
    pub fn float(name: impl Into<String>, value: f64, doc: &str) -> Self {
        Param {
            name: name.into(),
            kind: Kind::Float,
            value: Value::Float(value),
            min: None,
            max: None,
            min_exclusive: false,
            choices: None,
            doc: doc.to_string(),
        }
    }

    pub fn vec3(name: impl Into<String>, value: [f64; 3], doc: &str) -> Self {
        Param {
            kind: Kind::Vec3,
            value: Value::Vec3(value),
            ..Param::float(name, 0.0, doc)
        }
    }

    pub fn int(name: impl Into<String>, value: i64, doc: &str) -> Self {
        Param {
            kind: Kind::Int,
            value: Value::Int(value),
            ..Param::float(name, 0.0, doc)
        }
    }

    pub fn bool(name: impl Into<String>, value: bool, doc: &str) -> Self {
        Param {
            kind: Kind::Bool,
            value: Value::Bool(value),
            ..Param::float(name, 0.0, doc)
        }
    }

    pub fn choice(name: impl Into<String>, value: &str, choices: &[&str], doc: &str) -> Self {
        Param {
            kind: Kind::Str,
            value: Value::Str(value.to_string()),
            choices: Some(choices.iter().map(|c| c.to_string()).collect()),
            ..Param::float(name, 0.0, doc)
        }
    }

    /// At least `min` (inclusive).
    pub fn at_least(mut self, min: f64) -> Self {
        self.min = Some(min);
        self
    }

    /// Strictly above `min`.
    pub fn above(mut self, min: f64) -> Self {
        self.min = Some(min);
        self.min_exclusive = true;
        self
    }

    pub fn at_most(mut self, max: f64) -> Self {
        self.max = Some(max);
        self
    }

    /// Checks `value` against this parameter's type and range and returns it in canonical
    /// form (an integer given for a float becomes a float).
    pub fn check(&self, value: &Value) -> Result<Value, ParamError> {
        let wrong = || ParamError::WrongType {
            name: self.name.clone(),
            expected: self.kind,
        };
        let value = match (self.kind, value) {
            (Kind::Bool, Value::Bool(b)) => Value::Bool(*b),
            (Kind::Int, Value::Int(i)) => Value::Int(*i),
            (Kind::Int, Value::Float(x)) if x.fract() == 0.0 && x.abs() < 9.0e15 => {
                Value::Int(*x as i64)
            }
            (Kind::Float, Value::Float(x)) => Value::Float(*x),
            (Kind::Float, Value::Int(i)) => Value::Float(*i as f64),
            (Kind::Vec3, Value::Vec3(v)) => Value::Vec3(*v),
            (Kind::Str, Value::Str(s)) => Value::Str(s.clone()),
            _ => return Err(wrong()),
        };
        let numbers: &[f64] = match &value {
            Value::Float(x) => std::slice::from_ref(x),
            Value::Vec3(v) => v,
            _ => &[],
        };
        for &x in numbers {
            if !x.is_finite() {
                return Err(ParamError::NonFinite {
                    name: self.name.clone(),
                });
            }
        }
        let as_numbers: Vec<f64> = match &value {
            Value::Int(i) => vec![*i as f64],
            _ => numbers.to_vec(),
        };
        for x in as_numbers {
            let below = match self.min {
                Some(min) if self.min_exclusive => x <= min,
                Some(min) => x < min,
                None => false,
            };
            let above = matches!(self.max, Some(max) if x > max);
            if below || above {
                return Err(ParamError::OutOfRange {
                    name: self.name.clone(),
                    value: x,
                    range: self.range_text(),
                });
            }
        }
        if let (Some(choices), Value::Str(s)) = (&self.choices, &value) {
            if !choices.iter().any(|c| c == s) {
                return Err(ParamError::NotAChoice {
                    name: self.name.clone(),
                    value: s.clone(),
                    choices: choices.join(", "),
                });
            }
        }
        Ok(value)
    }

    fn range_text(&self) -> String {
        let lo = match self.min {
            Some(min) if self.min_exclusive => format!("> {min}"),
            Some(min) => format!(">= {min}"),
            None => String::new(),
        };
        let hi = self.max.map(|m| format!("<= {m}")).unwrap_or_default();
        match (lo.is_empty(), hi.is_empty()) {
            (false, false) => format!("{lo} and {hi}"),
            (false, true) => lo,
            (true, false) => hi,
            (true, true) => "any finite value".to_string(),
        }
    }
}

/// Why a parameter could not be read or set. Nothing changes when one is returned.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("unknown parameter '{name}'")]
    NotFound { name: String },
    #[error("parameter '{name}' takes a {expected}")]
    WrongType { name: String, expected: Kind },
    #[error("parameter '{name}' must be finite")]
    NonFinite { name: String },
    #[error("parameter '{name}' = {value} is out of range: must be {range}")]
    OutOfRange {
        name: String,
        value: f64,
        range: String,
    },
    #[error("parameter '{name}' = '{value}' is not one of: {choices}")]
    NotAChoice {
        name: String,
        value: String,
        choices: String,
    },
    #[error("parameter '{name}': {reason}")]
    Invalid { name: String, reason: String },
}

impl Value {
    pub fn as_f64(&self) -> f64 {
        match self {
            Value::Float(x) => *x,
            Value::Int(i) => *i as f64,
            _ => f64::NAN,
        }
    }

    pub fn as_vec3(&self) -> [f64; 3] {
        match self {
            Value::Vec3(v) => *v,
            _ => [f64::NAN; 3],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_accepts_integer_for_float_and_rejects_the_rest() {
        let p = Param::float("penalty.k", 1.0, "stiffness").above(0.0);
        assert_eq!(p.check(&Value::Int(5)), Ok(Value::Float(5.0)));
        assert!(matches!(
            p.check(&Value::Float(0.0)),
            Err(ParamError::OutOfRange { .. })
        ));
        assert!(matches!(
            p.check(&Value::Float(f64::NAN)),
            Err(ParamError::NonFinite { .. })
        ));
        assert!(matches!(
            p.check(&Value::Str("x".into())),
            Err(ParamError::WrongType { .. })
        ));
        let c = Param::choice("integrator", "rk4", &["rk4", "euler"], "");
        assert!(c.check(&Value::Str("euler".into())).is_ok());
        assert!(c.check(&Value::Str("leapfrog".into())).is_err());
    }
}
