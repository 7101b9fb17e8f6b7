//! `P/cmd/force`: user forces on particles (constant pushes, mouse springs, one-step
//! impulses) and the checks a force command must pass before it reaches the system.

use serde::{Deserialize, Serialize};

use super::{check_key_segment, Error, Vec3};

/// `P/cmd/force`: user forces on particles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum ForceCmd {
    /// A persistent constant force on each listed particle, until cleared or replaced (the same
    /// `id` replaces).
    Set {
        id: String,
        particles: Vec<u32>,
        force: Vec3,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        client: Option<String>,
    },
    /// A mouse spring: `f = -m (k (x - target) + 2 zeta sqrt(k) v)`, `k` per unit mass (1/s^2).
    /// Re-sending with the same `id` moves the target.
    Drag {
        id: String,
        particle: u32,
        target: Vec3,
        stiffness: f64,
        #[serde(default = "critical_damping")]
        damping_ratio: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        client: Option<String>,
        /// A deadman (a protocol addition, `force.ttl_ms`): the spring is released this many
        /// milliseconds after the last drag of its id, unless another renews it.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        ttl_ms: Option<u64>,
    },
    /// A force applied for exactly one step.
    Impulse { particles: Vec<u32>, force: Vec3 },
    /// One force by id, or every client force when `id` is absent.
    Clear {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<String>,
    },
}

/// The longest `ttl_ms` a drag may carry: an hour.
pub const MAX_TTL_MS: u64 = 3_600_000;

fn critical_damping() -> f64 {
    1.0
}

impl ForceCmd {
    /// The id of the force this command creates, moves or clears.
    pub fn id(&self) -> Option<&str> {
        match self {
            ForceCmd::Set { id, .. } | ForceCmd::Drag { id, .. } => Some(id),
            ForceCmd::Clear { id } => id.as_deref(),
            ForceCmd::Impulse { .. } => None,
        }
    }

    /// The client whose liveliness token keeps this force alive.
    pub fn client(&self) -> Option<&str> {
        match self {
            ForceCmd::Set { client, .. } | ForceCmd::Drag { client, .. } => client.as_deref(),
            ForceCmd::Impulse { .. } | ForceCmd::Clear { .. } => None,
        }
    }

    /// Checks what can be checked without the particle system: non-empty ids and particle
    /// lists, finite vectors, a positive stiffness, a non-negative damping ratio, a client name
    /// that fits in one key segment. Particle indices are the system's to check.
    pub fn validate(&self) -> Result<(), Error> {
        match self {
            ForceCmd::Set {
                id,
                particles,
                force,
                client,
            } => {
                non_empty_id(id)?;
                non_empty_particles(particles)?;
                finite_vec3("force", force)?;
                valid_client(client.as_deref())
            }
            ForceCmd::Drag {
                id,
                target,
                stiffness,
                damping_ratio,
                client,
                ttl_ms,
                ..
            } => {
                non_empty_id(id)?;
                finite_vec3("target", target)?;
                if let Some(ttl) = ttl_ms {
                    if !(1..=MAX_TTL_MS).contains(ttl) {
                        return Err(Error::out_of_range(format!(
                            "ttl_ms must be 1 to {MAX_TTL_MS}, got {ttl}"
                        )));
                    }
                }
                if !(stiffness.is_finite() && *stiffness > 0.0) {
                    return Err(Error::out_of_range(format!(
                        "stiffness must be positive and finite, got {stiffness}"
                    )));
                }
                if !(damping_ratio.is_finite() && *damping_ratio >= 0.0) {
                    return Err(Error::out_of_range(format!(
                        "damping_ratio must be non-negative and finite, got {damping_ratio}"
                    )));
                }
                valid_client(client.as_deref())
            }
            ForceCmd::Impulse { particles, force } => {
                non_empty_particles(particles)?;
                finite_vec3("force", force)
            }
            ForceCmd::Clear { id } => match id {
                Some(id) => non_empty_id(id),
                None => Ok(()),
            },
        }
    }
}

fn non_empty_id(id: &str) -> Result<(), Error> {
    if id.is_empty() {
        Err(Error::bad_request("id must not be empty"))
    } else {
        Ok(())
    }
}

fn non_empty_particles(particles: &[u32]) -> Result<(), Error> {
    if particles.is_empty() {
        Err(Error::bad_request(
            "particles must list at least one particle",
        ))
    } else {
        Ok(())
    }
}

fn finite_vec3(field: &str, v: &Vec3) -> Result<(), Error> {
    if v.iter().all(|c| c.is_finite()) {
        Ok(())
    } else {
        Err(Error::out_of_range(format!(
            "{field} must be finite, got {v:?}"
        )))
    }
}

fn valid_client(client: Option<&str>) -> Result<(), Error> {
    match client {
        None => Ok(()),
        Some(name) => {
            check_key_segment(name).map_err(|e| Error::bad_request(format!("client: {e}")))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::decode;
    use crate::protocol::tests::python;
    use serde_json::json;

    #[test]
    fn force_ids_and_clients() {
        let drag: ForceCmd = decode(&python(json!({
            "op": "drag", "id": "m", "particle": 1, "target": [0, 0, 0],
            "stiffness": 5, "client": "c1"
        })))
        .expect("decodes");
        assert_eq!(drag.id(), Some("m"));
        assert_eq!(drag.client(), Some("c1"));
        let clear = ForceCmd::Clear { id: None };
        assert_eq!(clear.id(), None);
        assert_eq!(clear.client(), None);
    }
}
