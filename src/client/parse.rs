//! Command-line values: seconds, parameter values and assignments, vectors.

use crate::protocol::{Vec3, WireValue};
use std::time::Duration;

/// Parses a positive, finite number of seconds.
pub fn parse_seconds(s: &str) -> Result<Duration, String> {
    let secs: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("expected a number of seconds, got `{s}`"))?;
    if !(secs.is_finite() && secs > 0.0) {
        return Err(format!("must be a positive number of seconds, got {s}"));
    }
    Duration::try_from_secs_f64(secs).map_err(|e| format!("{s} s: {e}"))
}

/// Parses a parameter value: `true`/`false` is a bool, an integer an int, a number a float,
/// `[x,y,z]` or `x,y,z` a vector, anything else a string.
pub fn parse_value(s: &str) -> Result<WireValue, String> {
    let s = s.trim();
    match s {
        "true" => return Ok(WireValue::Bool(true)),
        "false" => return Ok(WireValue::Bool(false)),
        _ => {}
    }
    if let Ok(i) = s.parse::<i64>() {
        return Ok(WireValue::Int(i));
    }
    if let Ok(x) = s.parse::<f64>() {
        return Ok(WireValue::Float(x));
    }
    let bracketed = s.starts_with('[') && s.ends_with(']');
    if bracketed || s.contains(',') {
        return match parse_vec3(s) {
            Ok(v) => Ok(WireValue::Vec3(v)),
            // `a,b` is a string only if it does not look like numbers at all.
            Err(e) if bracketed || looks_numeric(s) => Err(e),
            Err(_) => Ok(WireValue::Str(s.to_string())),
        };
    }
    Ok(WireValue::Str(s.to_string()))
}

fn looks_numeric(s: &str) -> bool {
    s.split(',')
        .any(|c| c.trim().parse::<f64>().is_ok() || c.trim().is_empty())
}

/// Parses `NAME=VALUE` (see [`parse_value`]).
pub fn parse_assignment(s: &str) -> Result<(String, WireValue), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("expected NAME=VALUE, got `{s}`"))?;
    let name = name.trim();
    if name.is_empty() {
        return Err(format!("expected NAME=VALUE, got `{s}`"));
    }
    let value = parse_value(value).map_err(|e| format!("{name}: {e}"))?;
    Ok((name.to_string(), value))
}

/// Parses `x,y,z` or `[x,y,z]`.
pub fn parse_vec3(s: &str) -> Result<Vec3, String> {
    let inner = s.trim();
    let inner = inner
        .strip_prefix('[')
        .and_then(|r| r.strip_suffix(']'))
        .unwrap_or(inner);
    let parts: Vec<&str> = inner.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!(
            "expected 3 numbers x,y,z, got {} in `{s}`",
            parts.len()
        ));
    }
    let mut v = [0.0; 3];
    for (c, part) in v.iter_mut().zip(&parts) {
        *c = part
            .parse()
            .map_err(|_| format!("`{part}` is not a number (in `{s}`)"))?;
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_parsed_by_shape() {
        assert_eq!(parse_value("true"), Ok(WireValue::Bool(true)));
        assert_eq!(parse_value("false"), Ok(WireValue::Bool(false)));
        assert_eq!(parse_value("2000"), Ok(WireValue::Int(2000)));
        assert_eq!(parse_value("-1"), Ok(WireValue::Int(-1)));
        assert_eq!(parse_value("0.001"), Ok(WireValue::Float(0.001)));
        assert_eq!(parse_value("1e3"), Ok(WireValue::Float(1000.0)));
        assert_eq!(
            parse_value("[0, -9.81, 0]"),
            Ok(WireValue::Vec3([0.0, -9.81, 0.0]))
        );
        assert_eq!(parse_value("1,2,3"), Ok(WireValue::Vec3([1.0, 2.0, 3.0])));
        assert_eq!(parse_value("rk4"), Ok(WireValue::from("rk4")));
        assert!(parse_value("[1,2]").is_err());
        assert!(parse_value("1,2").is_err());
        assert_eq!(parse_value("a,b"), Ok(WireValue::from("a,b")));
    }

    #[test]
    fn assignments_need_a_name_and_an_equals_sign() {
        assert_eq!(
            parse_assignment("penalty.k=2000"),
            Ok(("penalty.k".to_string(), WireValue::Int(2000)))
        );
        assert_eq!(
            parse_assignment("gravity.g=[0,-1,0]"),
            Ok(("gravity.g".to_string(), WireValue::Vec3([0.0, -1.0, 0.0])))
        );
        assert!(parse_assignment("penalty.k").is_err());
        assert!(parse_assignment("=3").is_err());
        assert!(parse_vec3("1,x,3").is_err());
        assert_eq!(parse_vec3("[1, 2, 3]"), Ok([1.0, 2.0, 3.0]));
    }

    #[test]
    fn timeouts_are_positive_seconds() {
        assert_eq!(parse_seconds("5"), Ok(Duration::from_secs(5)));
        assert_eq!(parse_seconds("0.25"), Ok(Duration::from_millis(250)));
        assert!(parse_seconds("0").is_err());
        assert!(parse_seconds("-1").is_err());
        assert!(parse_seconds("inf").is_err());
        assert!(parse_seconds("soon").is_err());
    }
}
