//! The particle system: particles, force objects and colliders; derivEval and energy.

use super::collide::{Contacts, Plane};
use super::constraint::{check_rank, ConstraintError, Constraints, NamedConstraint, Row};
use super::force::{Eval, Force, ForceMut, Forces, JacobianMode, UserForces};
use super::lanes::Lanes;
use super::matrix::SystemMatrix;
use super::particles::Particles;
use super::sparse::BlockSparse;
use super::Vec3;
use serde::Serialize;

pub use super::force::NamedForce;

/// A plane collider with the name a scene gave it.
#[derive(Clone, Debug)]
pub struct NamedPlane {
    pub name: String,
    pub plane: Plane,
}

/// Work counters, cumulative since the system was built: they show what the stepping did
/// (and, as importantly, what it did not do for what a scene does not declare).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// derivEval calls.
    pub derive: u64,
    /// Jacobian assemblies (implicit integrators only).
    pub jacobians: u64,
    /// Particle-plane contact tests.
    pub contact_tests: u64,
}

/// Mechanical energy: kinetic plus the potentials of the conservative forces (gravity,
/// springs, penalty forces, attracting fields). User forces and drag are external.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Energy {
    pub kinetic: f64,
    pub potential: f64,
    pub total: f64,
}

/// Particles, the force objects acting on them, and the planes they collide with.
#[derive(Clone, Debug)]
pub struct ParticleSystem {
    pub particles: Particles,
    /// The force objects with the Jacobian pattern of their springs. Read it with
    /// [`ParticleSystem::forces`], add with [`ParticleSystem::add_force`] (which extends the
    /// pattern), set parameters with [`ParticleSystem::force_mut`]; `Forces` allows nothing
    /// else, so the pattern always covers every spring.
    pub(crate) forces: Forces,
    /// Forces set by clients at run time.
    pub user: UserForces,
    pub planes: Vec<NamedPlane>,
    /// The constraints with their solver's workspace; empty, and never visited, when the
    /// scene declares none. Set with [`ParticleSystem::set_constraints`].
    pub(crate) constraints: Constraints,
    pub t: f64,
    pub counters: Counters,
}

/// Step 2 of derivEval: clear the accumulators and let every force object add into them.
/// Each object's `apply` is inlined here (one match per object, then its monomorphic loop),
/// and the client forces are visited only when there are any: on small systems the calls
/// and empty loops cost as much as the forces themselves.
#[inline(always)]
fn accumulate(forces: &[NamedForce], user: &UserForces, s: &Eval, f: &mut [Vec3]) {
    f.fill(Vec3::zeros());
    for named in forces {
        named.force.apply_inline(s, f);
    }
    if !user.is_empty() {
        user.apply(s, f);
    }
}

impl ParticleSystem {
    /// Builds a system; the springs' edges become the Jacobian's coupling pattern.
    pub fn new(particles: Particles, forces: Vec<NamedForce>, planes: Vec<NamedPlane>) -> Self {
        let mut system = ParticleSystem {
            particles,
            forces: Forces::default(),
            user: UserForces::default(),
            planes,
            constraints: Constraints::default(),
            t: 0.0,
            counters: Counters::default(),
        };
        for named in forces {
            system.add_force(named);
        }
        system
    }

    /// Adds a force object; a springs object's edges extend the Jacobian pattern. Matrices
    /// from an earlier `jacobian_pattern()` no longer fit (`jacobian` refuses them): an
    /// integrator built before must be built again (`Simulation::new`).
    ///
    /// Panics if a spring names a particle the system does not have.
    pub fn add_force(&mut self, named: NamedForce) {
        let n = self.len();
        if let Some(bad) = named
            .force
            .edges()
            .iter()
            .flatten()
            .find(|&&i| i as usize >= n)
        {
            panic!(
                "force '{}': spring to particle {bad}, but the system has {n}",
                named.name
            );
        }
        self.forces.push(named);
    }

    /// The force objects, in order.
    pub fn forces(&self) -> &Forces {
        &self.forces
    }

    pub fn len(&self) -> usize {
        self.particles.len()
    }

    pub fn is_empty(&self) -> bool {
        self.particles.is_empty()
    }

    /// derivEval at an arbitrary state: clears and accumulates the forces into
    /// `particles.f`, then gathers the accelerations f/m into `a` (zero for pinned
    /// particles). The position derivative is `v` itself.
    #[inline]
    pub fn derive(&mut self, t: f64, x: &[Vec3], v: &[Vec3], a: &mut [Vec3]) {
        self.counters.derive += 1;
        let p = &mut self.particles;
        let s = Eval {
            t,
            x,
            v,
            mass: &p.mass,
        };
        accumulate(&self.forces, &self.user, &s, &mut p.f);
        if !self.constraints.is_empty() {
            self.constraints.apply(t, x, v, &p.inv_mass, &mut p.f);
        }
        gather(&p.f, &p.inv_mass, a);
    }

    /// derivEval at the system's own state.
    #[inline(always)]
    pub fn derive_current(&mut self, a: &mut [Vec3]) {
        self.derive_own(true, a);
    }

    /// derivEval of the applied forces alone at the system's own state, without the
    /// constraint pass: what position-based integrators (XPBD) predict with.
    #[inline]
    pub fn derive_applied(&mut self, a: &mut [Vec3]) {
        self.derive_own(false, a);
    }

    /// derivEval at the system's own state, with or without the constraint force.
    #[inline(always)]
    fn derive_own(&mut self, constrained: bool, a: &mut [Vec3]) {
        self.counters.derive += 1;
        let p = &mut self.particles;
        let s = Eval {
            t: self.t,
            x: &p.x,
            v: &p.v,
            mass: &p.mass,
        };
        accumulate(&self.forces, &self.user, &s, &mut p.f);
        if constrained && !self.constraints.is_empty() {
            let c = &mut self.constraints;
            c.apply(self.t, &p.x, &p.v, &p.inv_mass, &mut p.f);
        }
        gather(&p.f, &p.inv_mass, a);
    }

    /// Sets the system's constraints, after checking that they name existing particles
    /// and that their hard rows are neither redundant nor conflicting at the current
    /// state (see `constraint::check_rank`). On error the system keeps the ones it had.
    pub fn set_constraints(&mut self, list: Vec<NamedConstraint>) -> Result<(), ConstraintError> {
        let n = self.len();
        for c in &list {
            if let Some(bad) = c
                .constraint
                .particles()
                .into_iter()
                .find(|&i| i as usize >= n)
            {
                return Err(ConstraintError::Degenerate {
                    name: c.name.clone(),
                    detail: format!("particle {bad} does not exist (the system has {n})"),
                });
            }
        }
        let p = &self.particles;
        check_rank(&list, self.t, &p.x, &p.inv_mass)?;
        let feedback = self.constraints.feedback;
        self.constraints = Constraints::new(list, n);
        self.constraints.feedback = feedback;
        Ok(())
    }

    /// The constraints, their last multipliers and constraint force.
    pub fn constraints(&self) -> &Constraints {
        &self.constraints
    }

    /// The constraints, to set parameters or take the solves' counters.
    pub fn constraints_mut(&mut self) -> &mut Constraints {
        &mut self.constraints
    }

    /// Evaluates the constraint force at the system's own state (the applied forces, then
    /// the solve), so that [`Constraints::force`] and [`Constraints::lambda`] describe the
    /// current state rather than the last derivEval's (an integrator's last stage). Does
    /// nothing without constraints.
    pub fn refresh_constraints(&mut self) {
        if self.constraints.is_empty() {
            return;
        }
        let p = &mut self.particles;
        let s = Eval {
            t: self.t,
            x: &p.x,
            v: &p.v,
            mass: &p.mass,
        };
        accumulate(&self.forces, &self.user, &s, &mut p.f);
        self.constraints
            .apply(self.t, &p.x, &p.v, &p.inv_mass, &mut p.f);
    }

    /// The conservative forces at a state (minus the gradient of the potential energy of
    /// gravity, springs, penalty forces and attracting fields) into `fc`, and that
    /// potential energy: what an implicit step minimizes exactly.
    pub fn conservative(&self, t: f64, x: &[Vec3], v: &[Vec3], fc: &mut [Vec3]) -> f64 {
        let s = Eval {
            t,
            x,
            v,
            mass: &self.particles.mass,
        };
        fc.fill(Vec3::zeros());
        self.forces
            .iter()
            .filter(|f| f.force.has_potential())
            .map(|f| f.force.conservative(&s, fc))
            .sum()
    }

    /// The system's own state, as force objects see it.
    fn current(&self) -> Eval<'_> {
        let p = &self.particles;
        Eval {
            t: self.t,
            x: &p.x,
            v: &p.v,
            mass: &p.mass,
        }
    }

    /// An empty matrix with this system's coupling pattern.
    pub fn jacobian_pattern(&self) -> BlockSparse {
        BlockSparse::new(self.len(), self.forces.edges())
    }

    /// Panics unless `m` has this system's pattern: sized before a force was added, a
    /// spring would write into another spring's slots or past the end.
    fn check_pattern(&self, m: &BlockSparse) {
        assert!(
            m.dim() == self.len() && m.edges.len() == self.forces.edges().len(),
            "a Jacobian of {} particles and {} edges for a system of {} and {}: \
             build it with jacobian_pattern() after the last add_force",
            m.dim(),
            m.edges.len(),
            self.len(),
            self.forces.edges().len()
        );
    }

    /// Assembles df/dx into `jx` and df/dv into `jv` at the given state.
    pub fn jacobian(
        &mut self,
        t: f64,
        x: &[Vec3],
        v: &[Vec3],
        mode: JacobianMode,
        jx: &mut BlockSparse,
        jv: &mut BlockSparse,
    ) {
        self.check_pattern(jx);
        self.check_pattern(jv);
        self.counters.jacobians += 1;
        let s = Eval {
            t,
            x,
            v,
            mass: &self.particles.mass,
        };
        assemble(&self.forces, &self.user, &s, mode, jx, jv);
        if mode == JacobianMode::Solver && !self.constraints.is_empty() {
            let w = &self.particles.inv_mass;
            self.constraints.feedback_blocks(t, x, v, w, jx, jv);
        }
    }

    /// The Jacobians at the system's own state.
    pub fn jacobian_current(
        &mut self,
        mode: JacobianMode,
        jx: &mut BlockSparse,
        jv: &mut BlockSparse,
    ) {
        self.check_pattern(jx);
        self.check_pattern(jv);
        self.counters.jacobians += 1;
        let s = self.current();
        assemble(&self.forces, &self.user, &s, mode, jx, jv);
        if mode == JacobianMode::Solver && !self.constraints.is_empty() {
            let p = &self.particles;
            self.constraints
                .feedback_blocks(self.t, &p.x, &p.v, &p.inv_mass, jx, jv);
        }
    }

    /// An empty system matrix (`integrate::matrix`) with this system's pattern.
    pub fn system_matrix(&self) -> SystemMatrix {
        SystemMatrix::new(self.len(), self.forces.edges())
    }

    /// Whether a force other than the springs has Jacobian blocks (its diagonal ones), or
    /// the constraints' feedback does.
    fn has_own_jacobian(&self) -> bool {
        !self.user.is_empty()
            || !self.constraints.is_empty()
            || self
                .forces
                .iter()
                .any(|f| f.force.has_jacobian() && !matches!(f.force, Force::Springs(_)))
    }

    /// Assembles the implicit step's matrix A = M - g df/dv - g^2 df/dx (solver Jacobians)
    /// at the given state into `a`, and, when `w` is given, df/dx w into its second part:
    /// one pass over the springs, one over the particles, on `lanes`. `exact` keeps the
    /// compressed springs' negative transverse stiffness (A may then be indefinite; its
    /// preconditioner is still the clamped one's). (The caller counts it in
    /// `counters.jacobians`.)
    pub fn assemble_system(
        &self,
        state: (f64, &[Vec3], &[Vec3]),
        g: f64,
        exact: bool,
        w: Option<(&[Vec3], &mut [Vec3])>,
        a: &mut SystemMatrix,
        lanes: &Lanes,
    ) {
        assert!(
            a.dim() == self.len() && a.edges() == self.forces.edges().len(),
            "a system matrix of {} particles and {} edges for a system of {} and {}",
            a.dim(),
            a.edges(),
            self.len(),
            self.forces.edges().len()
        );
        let (t, x, v) = state;
        let s = Eval {
            t,
            x,
            v,
            mass: &self.particles.mass,
        };
        let w_in = w.as_ref().map(|(w, _)| *w);
        for named in self.forces.iter() {
            if let Force::Springs(k) = &named.force {
                let slots = k.edge_base..k.edge_base + k.pairs.len();
                let mut scratch = std::mem::take(&mut a.partials_for_springs);
                k.solver_blocks(
                    &s,
                    g,
                    exact,
                    w_in,
                    &mut a.blocks[slots.clone()],
                    &mut a.jxw_edge[slots],
                    &mut scratch,
                    lanes,
                );
                a.partials_for_springs = scratch;
            }
        }
        let own = self.has_own_jacobian();
        if own {
            a.own_jx.clear();
            a.own_jv.clear();
            for named in self.forces.iter() {
                if named.force.has_jacobian() && !matches!(named.force, Force::Springs(_)) {
                    named
                        .force
                        .jacobian(&s, JacobianMode::Solver, &mut a.own_jx, &mut a.own_jv);
                }
            }
            self.user
                .jacobian(&s, JacobianMode::Solver, &mut a.own_jx, &mut a.own_jv);
            if !self.constraints.is_empty() {
                let w = &self.particles.inv_mass;
                let (jx, jv) = (&mut a.own_jx, &mut a.own_jv);
                self.constraints.feedback_blocks(t, x, v, w, jx, jv);
            }
        }
        a.finish(&self.particles.mass, g, own, w, lanes);
    }

    /// Detects and resolves plane contacts after a step; `before` holds the positions and
    /// velocities at the step's start, and `held` (index particle * planes + plane) marks the
    /// contacts the step itself held (an implicit solve's resting contacts), which are left
    /// alone. Does nothing, and counts nothing, without planes.
    pub fn collide(
        &mut self,
        (x_before, v_before): (&[Vec3], &[Vec3]),
        held: Option<&[bool]>,
    ) -> Contacts {
        let mut contacts = Contacts::default();
        if self.planes.is_empty() {
            return contacts;
        }
        let p = &mut self.particles;
        let planes = self.planes.len();
        for (k, named) in self.planes.iter().enumerate() {
            self.counters.contact_tests += p.len() as u64;
            let particles = p.x.iter_mut().zip(p.v.iter_mut()).zip(&p.pinned);
            let starts = x_before.iter().zip(v_before);
            for (i, (((x, v), &pinned), start)) in particles.zip(starts).enumerate() {
                if !pinned && !held.is_some_and(|h| h[i * planes + k]) {
                    named.plane.resolve(x, v, start, &mut contacts);
                }
            }
        }
        contacts
    }

    /// The forces that do work from outside the mechanical energy (user forces, constant
    /// forces, mouse springs, wind, the swirl of radial fields), one per particle, into
    /// `out` (zero on pinned particles). The constraint forces are not among them (see
    /// `Constraints::target_work` for the one that is).
    pub fn external_forces(&self, out: &mut [Vec3]) {
        let p = &self.particles;
        let s = self.current();
        out.fill(Vec3::zeros());
        for named in self.forces.iter().filter(|f| f.force.does_external_work()) {
            match &named.force {
                // The attraction is conservative: its work is in the potential energy.
                Force::Radial(r) => r.apply_swirl(&s, out),
                force => force.apply(&s, out),
            }
        }
        self.user.apply(&s, out);
        // Not the constraint force: it does no work on a constraint (Q_hat . q_dot = 0 when
        // C_dot = 0), and the work it does off one (the drift feedback's) is drift, not
        // work from outside. A moving target's work is `Constraints::target_work`.
        for (f, &pinned) in out.iter_mut().zip(&p.pinned) {
            if pinned {
                *f = Vec3::zeros();
            }
        }
    }

    /// Whether any force can do work from outside the mechanical energy (user forces,
    /// constant forces, mouse springs, wind, swirl, impulses): without one, no step of a
    /// dissipative integrator may raise the energy.
    pub fn has_external_work(&self) -> bool {
        !self.user.is_empty()
            || self.forces.iter().any(|f| f.force.does_external_work())
            || self.constraints.has_moving()
    }

    /// The absolute sizes of the energy's parts, kinetic plus each potential's magnitude:
    /// the scale against which an energy error is large or small.
    pub fn energy_magnitude(&self) -> f64 {
        let p = &self.particles;
        let s = self.current();
        p.kinetic_energy()
            + self
                .forces
                .iter()
                .map(|f| f.force.potential(&s).abs())
                .sum::<f64>()
    }

    /// Potential energy of the conservative forces at the current state.
    pub fn potential_energy(&self) -> f64 {
        let s = self.current();
        // Pinned particles have no kinetic energy and their potential is a constant:
        // counting it keeps the total comparable across parameter changes.
        let forces: f64 = self.forces.iter().map(|f| f.force.potential(&s)).sum();
        forces + self.compliant_potential()
    }

    /// The potential of the compliant constraints, sum of C^2 / (2 alpha): the energy of
    /// the penalty springs they stand for.
    fn compliant_potential(&self) -> f64 {
        let mut e = 0.0;
        let p = &self.particles;
        let mut rows = [Row::zero(); 3];
        for c in self.constraints.list().iter().filter(|c| c.alpha > 0.0) {
            let k = c.constraint.group_rows();
            for g in 0..c.constraint.groups() {
                c.constraint
                    .eval_group(g, self.t, &p.x, &p.v, &mut rows[..k]);
                e += rows[..k].iter().map(|r| r.c * r.c).sum::<f64>() / (2.0 * c.alpha);
            }
        }
        e
    }

    pub fn energy(&self) -> Energy {
        let kinetic = self.particles.kinetic_energy();
        let potential = self.potential_energy();
        Energy {
            kinetic,
            potential,
            total: kinetic + potential,
        }
    }

    /// The force object named `name`.
    pub fn force(&self, name: &str) -> Option<&Force> {
        self.forces.get(name)
    }

    /// Parameter access to the force object named `name`: its fields can be set, its
    /// structure (kind, spring pairs) cannot change.
    pub fn force_mut(&mut self, name: &str) -> Option<ForceMut<'_>> {
        self.forces.get_mut(name)
    }
}

fn assemble(
    forces: &[NamedForce],
    user: &UserForces,
    s: &Eval,
    mode: JacobianMode,
    jx: &mut BlockSparse,
    jv: &mut BlockSparse,
) {
    jx.clear();
    jv.clear();
    for named in forces.iter().filter(|f| f.force.has_jacobian()) {
        named.force.jacobian(s, mode, jx, jv);
    }
    user.jacobian(s, mode, jx, jv);
}

/// Step 3 of derivEval: gather f/m into the solver's array.
#[inline]
fn gather(f: &[Vec3], inv_mass: &[f64], a: &mut [Vec3]) {
    for ((ai, fi), &w) in a.iter_mut().zip(f).zip(inv_mass) {
        *ai = fi * w;
    }
}
