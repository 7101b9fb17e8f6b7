//! User forces: constant dragging forces and mouse springs, declared in a scene or set by clients.

use std::collections::HashMap;

use super::{no_field, vec3, Eval, JacobianMode};
use crate::sim::params::{Param, ParamError, Value};
use crate::sim::sparse::BlockSparse;
use crate::sim::{Mat3, Vec3};

/// A constant force added to each listed particle: the course notes' dragging force.
#[derive(Clone, Debug, PartialEq)]
pub struct ConstantForce {
    pub particles: Vec<u32>,
    pub force: Vec3,
}

impl ConstantForce {
    #[inline]
    pub fn apply(&self, _: &Eval, f: &mut [Vec3]) {
        for &i in &self.particles {
            f[i as usize] += self.force;
        }
    }

    pub fn potential(&self, _: &Eval) -> f64 {
        0.0
    }

    pub fn jacobian(&self, _: &Eval, _: JacobianMode, _: &mut BlockSparse, _: &mut BlockSparse) {}

    pub fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        out.push(Param::vec3(
            format!("{prefix}.force"),
            vec3(&self.force),
            "force added to each listed particle (N)",
        ));
    }

    pub fn set(&mut self, field: &str, value: &Value) -> Result<(), ParamError> {
        match field {
            "force" => self.force = Vec3::from(value.as_vec3()),
            _ => return Err(no_field(field)),
        }
        Ok(())
    }
}

/// A mouse spring pulling one particle toward `target`:
/// f = -m (k (x - target) + 2 zeta sqrt(k) v), with k per unit mass (1/s^2), so that
/// zeta = 1 is critically damped whatever the particle's mass.
#[derive(Clone, Debug, PartialEq)]
pub struct MouseSpring {
    pub particle: u32,
    pub target: Vec3,
    pub stiffness: f64,
    pub damping_ratio: f64,
}

impl MouseSpring {
    #[inline]
    fn damping(&self) -> f64 {
        2.0 * self.damping_ratio * self.stiffness.sqrt()
    }

    #[inline]
    pub fn apply(&self, s: &Eval, f: &mut [Vec3]) {
        let i = self.particle as usize;
        f[i] -= s.mass[i] * (self.stiffness * (s.x[i] - self.target) + self.damping() * s.v[i]);
    }

    pub fn potential(&self, _: &Eval) -> f64 {
        0.0
    }

    /// df/dx = -m k I and df/dv = -m 2 zeta sqrt(k) I in every mode: symmetric negative
    /// semidefinite for k, zeta >= 0.
    pub fn jacobian(&self, s: &Eval, _: JacobianMode, jx: &mut BlockSparse, jv: &mut BlockSparse) {
        let i = self.particle as usize;
        let m = s.mass[i];
        jx.diag[i] -= Mat3::identity() * (m * self.stiffness);
        jv.diag[i] -= Mat3::identity() * (m * self.damping());
    }

    pub fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        out.push(Param::vec3(
            format!("{prefix}.target"),
            vec3(&self.target),
            "where the particle is pulled (m)",
        ));
        out.push(
            Param::float(
                format!("{prefix}.stiffness"),
                self.stiffness,
                "spring stiffness per unit mass (1/s^2)",
            )
            .at_least(0.0)
            .at_most(super::MAX_MOUSE_STIFFNESS),
        );
        out.push(
            Param::float(
                format!("{prefix}.damping_ratio"),
                self.damping_ratio,
                "damping ratio zeta; 1 is critical",
            )
            .at_least(0.0),
        );
    }

    pub fn set(&mut self, field: &str, value: &Value) -> Result<(), ParamError> {
        match field {
            "target" => self.target = Vec3::from(value.as_vec3()),
            "stiffness" => self.stiffness = value.as_f64(),
            "damping_ratio" => self.damping_ratio = value.as_f64(),
            _ => return Err(no_field(field)),
        }
        Ok(())
    }
}

/// Why a user force was refused. Nothing changes when one is returned.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum UserForceError {
    #[error("particle {particle} does not exist (the system has {count})")]
    NoParticle { particle: u64, count: usize },
    #[error("'{field}' must be finite")]
    NonFinite { field: &'static str },
    #[error("'{field}' is out of range: {reason}")]
    OutOfRange { field: &'static str, reason: String },
    #[error("no user force with id '{id}'")]
    NotFound { id: String },
    #[error("at most {limit} {what} at once; clear one first")]
    TooMany { what: &'static str, limit: usize },
}

/// A client force: what it is, who set it.
#[derive(Clone, Debug, PartialEq)]
pub enum UserForceKind {
    Constant(ConstantForce),
    Mouse(MouseSpring),
}

#[derive(Clone, Debug, PartialEq)]
pub struct UserForce {
    pub id: String,
    pub client: Option<String>,
    pub kind: UserForceKind,
}

/// The forces clients add while a simulation runs, by id, and one-step impulses: found by
/// id in constant time, and at most [`UserForces::limit`] of each.
#[derive(Clone, Debug)]
pub struct UserForces {
    forces: Vec<UserForce>,
    /// Where each id's force is in `forces`.
    index: HashMap<String, usize>,
    impulses: Vec<ConstantForce>,
    limit: usize,
}

/// The default [`UserForces::limit`].
pub const DEFAULT_USER_FORCE_LIMIT: usize = 1024;

impl Default for UserForces {
    fn default() -> Self {
        UserForces {
            forces: Vec::new(),
            index: HashMap::new(),
            impulses: Vec::new(),
            limit: DEFAULT_USER_FORCE_LIMIT,
        }
    }
}

fn finite3(v: [f64; 3], field: &'static str) -> Result<Vec3, UserForceError> {
    if v.iter().all(|c| c.is_finite()) {
        Ok(Vec3::from(v))
    } else {
        Err(UserForceError::NonFinite { field })
    }
}

fn check_particles(particles: &[u32], count: usize) -> Result<(), UserForceError> {
    if particles.is_empty() || particles.len() > count.max(1) {
        return Err(UserForceError::OutOfRange {
            field: "particles",
            reason: format!("list 1 to {count} particles"),
        });
    }
    match particles.iter().find(|&&p| p as usize >= count) {
        Some(&p) => Err(UserForceError::NoParticle {
            particle: p as u64,
            count,
        }),
        None => Ok(()),
    }
}

impl UserForces {
    pub fn is_empty(&self) -> bool {
        self.forces.is_empty() && self.impulses.is_empty()
    }

    pub fn forces(&self) -> &[UserForce] {
        &self.forces
    }

    /// Most forces by id, and most impulses queued for one step.
    pub fn limit(&self) -> usize {
        self.limit
    }

    /// Sets the limit; forces already set beyond it stay until cleared.
    pub fn set_limit(&mut self, limit: usize) {
        self.limit = limit;
    }

    /// The force set under `id`, if any.
    pub fn get(&self, id: &str) -> Option<&UserForce> {
        self.index.get(id).map(|&i| &self.forces[i])
    }

    /// Sets or replaces the force of `id`; a new id past the limit is refused.
    fn put(
        &mut self,
        id: &str,
        client: Option<&str>,
        kind: UserForceKind,
    ) -> Result<(), UserForceError> {
        if let Some(&i) = self.index.get(id) {
            let slot = &mut self.forces[i];
            slot.kind = kind;
            if slot.client.as_deref() != client {
                slot.client = client.map(str::to_string);
            }
            return Ok(());
        }
        if self.forces.len() >= self.limit {
            return Err(UserForceError::TooMany {
                what: "client forces",
                limit: self.limit,
            });
        }
        self.index.insert(id.to_string(), self.forces.len());
        self.forces.push(UserForce {
            id: id.to_string(),
            client: client.map(str::to_string),
            kind,
        });
        Ok(())
    }

    fn reindex(&mut self) {
        self.index.clear();
        for (i, f) in self.forces.iter().enumerate() {
            self.index.insert(f.id.clone(), i);
        }
    }

    /// Sets (or replaces, by id) a constant force on `particles`; `count` is the system size.
    pub fn set_constant(
        &mut self,
        id: &str,
        particles: &[u32],
        force: [f64; 3],
        client: Option<&str>,
        count: usize,
    ) -> Result<(), UserForceError> {
        check_particles(particles, count)?;
        let force = finite3(force, "force")?;
        let kind = UserForceKind::Constant(ConstantForce {
            particles: particles.to_vec(),
            force,
        });
        self.put(id, client, kind)
    }

    /// Sets (or moves, by id) a mouse spring on `particle`.
    #[allow(clippy::too_many_arguments)]
    pub fn set_drag(
        &mut self,
        id: &str,
        particle: u32,
        target: [f64; 3],
        stiffness: f64,
        damping_ratio: f64,
        client: Option<&str>,
        count: usize,
    ) -> Result<(), UserForceError> {
        check_particles(&[particle], count)?;
        let target = finite3(target, "target")?;
        if !stiffness.is_finite() {
            return Err(UserForceError::NonFinite { field: "stiffness" });
        }
        if stiffness <= 0.0 || stiffness > super::MAX_MOUSE_STIFFNESS {
            return Err(UserForceError::OutOfRange {
                field: "stiffness",
                reason: format!("must be > 0 and <= {:e}", super::MAX_MOUSE_STIFFNESS),
            });
        }
        if !damping_ratio.is_finite() {
            return Err(UserForceError::NonFinite {
                field: "damping_ratio",
            });
        }
        if damping_ratio < 0.0 {
            return Err(UserForceError::OutOfRange {
                field: "damping_ratio",
                reason: "must be >= 0".into(),
            });
        }
        let kind = UserForceKind::Mouse(MouseSpring {
            particle,
            target,
            stiffness,
            damping_ratio,
        });
        self.put(id, client, kind)
    }

    /// Adds a force applied during the next step only.
    pub fn add_impulse(
        &mut self,
        particles: &[u32],
        force: [f64; 3],
        count: usize,
    ) -> Result<(), UserForceError> {
        check_particles(particles, count)?;
        let force = finite3(force, "force")?;
        if self.impulses.len() >= self.limit {
            return Err(UserForceError::TooMany {
                what: "impulses in one step",
                limit: self.limit,
            });
        }
        self.impulses.push(ConstantForce {
            particles: particles.to_vec(),
            force,
        });
        Ok(())
    }

    /// Removes the force with this id.
    pub fn clear(&mut self, id: &str) -> Result<(), UserForceError> {
        let Some(i) = self.index.remove(id) else {
            return Err(UserForceError::NotFound { id: id.to_string() });
        };
        self.forces.swap_remove(i);
        if let Some(moved) = self.forces.get(i) {
            self.index.insert(moved.id.clone(), i);
        }
        Ok(())
    }

    /// Removes every client force; returns how many there were.
    pub fn clear_all(&mut self) -> usize {
        let n = self.forces.len();
        self.forces.clear();
        self.index.clear();
        n
    }

    /// Removes the forces tagged with `client`; returns their ids.
    pub fn release_client(&mut self, client: &str) -> Vec<String> {
        let ids: Vec<String> = self
            .forces
            .iter()
            .filter(|f| f.client.as_deref() == Some(client))
            .map(|f| f.id.clone())
            .collect();
        if !ids.is_empty() {
            self.forces.retain(|f| f.client.as_deref() != Some(client));
            self.reindex();
        }
        ids
    }

    pub fn impulses_empty(&self) -> bool {
        self.impulses.is_empty()
    }

    /// The forces queued for the next step only.
    pub fn impulses(&self) -> &[ConstantForce] {
        &self.impulses
    }

    /// Drops the impulses once their step has run.
    pub fn end_step(&mut self) {
        self.impulses.clear();
    }

    #[inline]
    pub fn apply(&self, s: &Eval, f: &mut [Vec3]) {
        for u in &self.forces {
            match &u.kind {
                UserForceKind::Constant(c) => c.apply(s, f),
                UserForceKind::Mouse(m) => m.apply(s, f),
            }
        }
        for c in &self.impulses {
            c.apply(s, f);
        }
    }

    pub fn jacobian(
        &self,
        s: &Eval,
        mode: JacobianMode,
        jx: &mut BlockSparse,
        jv: &mut BlockSparse,
    ) {
        for u in &self.forces {
            if let UserForceKind::Mouse(m) = &u.kind {
                m.jacobian(s, mode, jx, jv);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(u: &UserForces) -> Vec<&str> {
        let mut ids: Vec<&str> = u.forces().iter().map(|f| f.id.as_str()).collect();
        ids.sort();
        ids
    }

    #[test]
    fn forces_are_found_by_id_after_any_clear_and_capped_at_the_limit() {
        let mut u = UserForces::default();
        u.set_limit(3);
        for (id, client) in [("a", Some("c1")), ("b", None), ("c", Some("c1"))] {
            u.set_constant(id, &[0], [1.0, 0.0, 0.0], client, 2)
                .unwrap();
        }
        let refused = u.set_constant("d", &[0], [1.0, 0.0, 0.0], None, 2);
        assert!(matches!(
            refused,
            Err(UserForceError::TooMany { limit: 3, .. })
        ));
        assert_eq!(ids(&u), ["a", "b", "c"]);
        // Replacing an id takes no new place.
        u.set_drag("b", 1, [0.0; 3], 10.0, 1.0, None, 2).unwrap();
        assert!(matches!(u.get("b").unwrap().kind, UserForceKind::Mouse(_)));
        u.clear("a").unwrap();
        assert!(u.get("a").is_none());
        assert_eq!(u.get("c").unwrap().id, "c");
        assert!(matches!(u.clear("a"), Err(UserForceError::NotFound { .. })));
        u.set_constant("d", &[0], [1.0, 0.0, 0.0], Some("c1"), 2)
            .unwrap();
        let mut released = u.release_client("c1");
        released.sort();
        assert_eq!(released, ["c", "d"]);
        assert_eq!(ids(&u), ["b"]);
        assert_eq!(u.get("b").unwrap().id, "b");
        for id in ["c", "d", "e"] {
            assert!(u.get(id).is_none(), "{id}");
        }
    }

    #[test]
    fn impulses_of_one_step_are_capped_too() {
        let mut u = UserForces::default();
        u.set_limit(2);
        u.add_impulse(&[0], [1.0; 3], 1).unwrap();
        u.add_impulse(&[0], [1.0; 3], 1).unwrap();
        assert!(u.add_impulse(&[0], [1.0; 3], 1).is_err());
        u.end_step();
        assert!(u.add_impulse(&[0], [1.0; 3], 1).is_ok());
    }
}
