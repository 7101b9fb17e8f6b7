//! The force objects of a system together with the Jacobian coupling pattern they make.

use super::Force;
use crate::sim::params::{ParamError, Value};
use std::ops::Deref;

/// A force object with the name a scene gave it (the prefix of its parameters).
#[derive(Clone, Debug)]
pub struct NamedForce {
    pub name: String,
    pub force: Force,
}

/// A system's force objects and the coupling edges of their springs, in order: the
/// Jacobian pattern. The two are kept together so that the pattern always covers every
/// force's edges: forces are only ever appended ([`Forces::push`], which extends the
/// pattern and tells the force where its edges start), read through a slice, and changed
/// only in their parameters ([`ForceMut::set`]), never in their structure (a spring's
/// pairs, a force's kind).
#[derive(Clone, Debug, Default)]
pub struct Forces {
    list: Vec<NamedForce>,
    edges: Vec<[u32; 2]>,
}

impl Forces {
    /// Appends a force object; its springs' edges join the pattern after those before it.
    pub fn push(&mut self, mut named: NamedForce) {
        named.force.set_edge_base(self.edges.len());
        self.edges.extend_from_slice(named.force.edges());
        self.list.push(named);
    }

    /// The coupling edges of every force, in order: one per spring.
    pub fn edges(&self) -> &[[u32; 2]] {
        &self.edges
    }

    /// The force object named `name`.
    pub fn get(&self, name: &str) -> Option<&Force> {
        self.list.iter().find(|f| f.name == name).map(|f| &f.force)
    }

    /// A handle to set the parameters of the force object named `name`.
    pub fn get_mut(&mut self, name: &str) -> Option<ForceMut<'_>> {
        self.list
            .iter_mut()
            .find(|f| f.name == name)
            .map(|f| ForceMut(&mut f.force))
    }
}

impl FromIterator<NamedForce> for Forces {
    fn from_iter<I: IntoIterator<Item = NamedForce>>(iter: I) -> Self {
        let mut forces = Forces::default();
        for named in iter {
            forces.push(named);
        }
        forces
    }
}

impl Deref for Forces {
    type Target = [NamedForce];

    fn deref(&self) -> &[NamedForce] {
        &self.list
    }
}

impl<'a> IntoIterator for &'a Forces {
    type Item = &'a NamedForce;
    type IntoIter = std::slice::Iter<'a, NamedForce>;

    fn into_iter(self) -> Self::IntoIter {
        self.list.iter()
    }
}

/// Parameter access to one force object of a system: reading it whole, setting a field by
/// name. It gives no `&mut Force`, so nothing can replace the force or change the pairs
/// of its springs under the system's Jacobian pattern.
#[derive(Debug)]
pub struct ForceMut<'a>(&'a mut Force);

impl ForceMut<'_> {
    pub fn get(&self) -> &Force {
        self.0
    }

    /// Sets one field to a value already checked against its `Param` (see [`Force::set`]).
    pub fn set(self, field: &str, value: &Value) -> Result<(), ParamError> {
        self.0.set(field, value)
    }
}
