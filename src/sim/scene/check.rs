//! The field checks every part of a scene's validation uses: each error names the file,
//! the field and the reason ([`SceneError`]).

use super::spec::V3;
use crate::sim::force::Targets;
use crate::sim::simulation::RESERVED_NAMES;
use crate::sim::Vec3;
use std::fmt;

/// A scene that failed to load: which file, which field, and why.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub struct SceneError {
    pub file: String,
    pub field: String,
    pub reason: String,
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            write!(f, "{}: {}", self.file, self.reason)
        } else {
            write!(f, "{}: {}: {}", self.file, self.field, self.reason)
        }
    }
}

/// Collects the file name for errors.
pub(super) struct Check<'a> {
    pub(super) file: &'a str,
}

impl Check<'_> {
    pub(super) fn err(&self, field: impl Into<String>, reason: impl Into<String>) -> SceneError {
        SceneError {
            file: self.file.to_string(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    pub(super) fn finite(&self, field: &str, x: f64) -> Result<f64, SceneError> {
        if x.is_finite() {
            Ok(x)
        } else {
            Err(self.err(field, format!("must be a finite number, got {x}")))
        }
    }

    pub(super) fn positive(&self, field: &str, x: f64) -> Result<f64, SceneError> {
        self.finite(field, x)?;
        if x > 0.0 {
            Ok(x)
        } else {
            Err(self.err(field, format!("must be > 0, got {x}")))
        }
    }

    /// A stiffness: finite, >= 0 and at most `max`.
    pub(super) fn stiffness(&self, field: &str, x: f64, max: f64) -> Result<f64, SceneError> {
        let x = self.non_negative(field, x)?;
        if x <= max {
            Ok(x)
        } else {
            Err(self.err(field, format!("must be <= {max:e}, got {x}")))
        }
    }

    pub(super) fn non_negative(&self, field: &str, x: f64) -> Result<f64, SceneError> {
        self.finite(field, x)?;
        if x >= 0.0 {
            Ok(x)
        } else {
            Err(self.err(field, format!("must be >= 0, got {x}")))
        }
    }

    pub(super) fn vec(&self, field: &str, v: V3) -> Result<Vec3, SceneError> {
        if v.iter().all(|c| c.is_finite()) {
            Ok(Vec3::from(v))
        } else {
            Err(self.err(field, format!("must be finite, got {v:?}")))
        }
    }

    pub(super) fn unit(&self, field: &str, v: V3) -> Result<Vec3, SceneError> {
        let v = self.vec(field, v)?;
        let n = v.norm();
        if n > 1e-12 {
            Ok(v / n)
        } else {
            Err(self.err(field, "must be a non-zero vector"))
        }
    }

    pub(super) fn name(
        &self,
        field: &str,
        name: &str,
        taken: &mut Vec<String>,
    ) -> Result<(), SceneError> {
        let valid = !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !valid {
            return Err(self.err(
                field,
                format!("name '{name}' must be non-empty letters, digits, '_' or '-'"),
            ));
        }
        if RESERVED_NAMES.contains(&name) {
            return Err(self.err(field, format!("name '{name}' is reserved")));
        }
        if taken.iter().any(|t| t == name) {
            return Err(self.err(field, format!("name '{name}' is used twice")));
        }
        taken.push(name.to_string());
        Ok(())
    }

    pub(super) fn targets(
        &self,
        field: &str,
        ids: &Option<Vec<u32>>,
        n: usize,
    ) -> Result<Targets, SceneError> {
        match ids {
            None => Ok(Targets::All),
            Some(ids) => Ok(Targets::Some(self.ids(field, ids, n)?)),
        }
    }

    pub(super) fn ids(&self, field: &str, ids: &[u32], n: usize) -> Result<Vec<u32>, SceneError> {
        if ids.is_empty() {
            return Err(self.err(field, "must list at least one particle"));
        }
        if let Some(bad) = ids.iter().find(|&&i| i as usize >= n) {
            return Err(self.err(
                field,
                format!("particle {bad} does not exist (the scene has {n})"),
            ));
        }
        Ok(ids.to_vec())
    }
}
