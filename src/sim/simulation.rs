//! A simulation: a particle system, its integrator and step size, stepped tick by tick, and
//! its clock.

use super::force::UserForceError;
use super::integrate::{CgReport, Curvature, Integrator, Method, Settings, StepError, StepReport};
use super::lanes::MAX_THREADS;
use super::params::{Param, ParamError, Value};
use super::system::{Energy, ParticleSystem};
use super::Vec3;
use serde::{Deserialize, Serialize};

/// Parameter names the simulation itself owns; scenes may not name objects after them.
pub const RESERVED_NAMES: [&str; 4] = ["dt", "integrator", "rtf", "constraints"];

/// Largest accepted step (s).
pub const MAX_DT: f64 = 1.0;

/// Most XPBD substeps per step.
pub const MAX_SUBSTEPS: u32 = 10_000;

/// The simulation's clock: the tick, its time, and where the time is counted from. The time
/// at a tick is never a running sum of steps (10 000 additions of 1e-3 make
/// 9.999999999999897): it is `anchor_t + (tick - anchor_tick) dt`, one product and one sum,
/// so 10 000 ticks of 1e-3 are at t = 10 exactly. The anchor moves only when `dt` changes (to
/// the tick and time of the change), at a reset (to tick 0 and the scene's start time) and
/// at a restore that does not continue it (to the restored tick and time). A state saved
/// with its clock and put back with [`Simulation::restore_clock`] continues bit for bit as
/// the run it was taken from.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    pub tick: u64,
    /// The time at `tick`.
    pub t: f64,
    pub anchor_tick: u64,
    /// The time at `anchor_tick`.
    pub anchor_t: f64,
}

impl Clock {
    /// Whether this clock's time is the one its anchor gives at its tick on steps of `dt`
    /// (to the bit).
    fn anchored(&self, dt: f64) -> bool {
        self.tick >= self.anchor_tick
            && time_at((self.anchor_tick, self.anchor_t), self.tick, dt).to_bits()
                == self.t.to_bits()
    }
}

/// The time at `tick` (at or after the anchor) on steps of `dt` from `anchor`.
#[inline]
fn time_at((anchor_tick, anchor_t): (u64, f64), tick: u64, dt: f64) -> f64 {
    anchor_t + (tick - anchor_tick) as f64 * dt
}

/// The system and everything needed to step it deterministically: the same scene and the
/// same commands at the same ticks give the same bits.
#[derive(Clone, Debug)]
pub struct Simulation {
    pub system: ParticleSystem,
    integrator: Integrator,
    pub settings: Settings,
    dt: f64,
    tick: u64,
    /// The tick and time the clock counts from (see [`Clock`]).
    anchor_tick: u64,
    anchor_t: f64,
    initial_x: Vec<Vec3>,
    initial_v: Vec<Vec3>,
    initial_t: f64,
    /// The positions at the step's start, for the collision pass and the projection onto
    /// the constraints (empty without planes and constraints).
    x_before: Vec<Vec3>,
    /// The velocities at the step's start, for the collision pass (empty without planes).
    v_before: Vec<Vec3>,
    last: StepReport,
    /// The integrators the scene says cannot hold it at steps of `unfit_dt` or longer,
    /// with what goes wrong.
    unfit: Vec<(Method, String)>,
    unfit_dt: f64,
}

impl Simulation {
    pub fn new(system: ParticleSystem, method: Method, dt: f64, settings: Settings) -> Self {
        let integrator = build(method, &system, &settings);
        Simulation {
            initial_x: system.particles.x.clone(),
            initial_v: system.particles.v.clone(),
            initial_t: system.t,
            x_before: if system.planes.is_empty() && system.constraints.is_empty() {
                Vec::new()
            } else {
                vec![Vec3::zeros(); system.len()]
            },
            v_before: if system.planes.is_empty() {
                Vec::new()
            } else {
                vec![Vec3::zeros(); system.len()]
            },
            anchor_tick: 0,
            anchor_t: system.t,
            system,
            integrator,
            settings,
            dt,
            tick: 0,
            last: StepReport::default(),
            unfit: Vec::new(),
            unfit_dt: f64::INFINITY,
        }
    }

    /// Notes the integrators that cannot hold this scene at steps of `dt` or longer, with
    /// what goes wrong (a scene's `[run.cannot_hold]`, measured at its own step).
    pub fn set_cannot_hold(&mut self, unfit: Vec<(Method, String)>, dt: f64) {
        self.unfit = unfit;
        self.unfit_dt = dt;
    }

    /// A warning when the integrator is one the scene says cannot hold it at this step
    /// (or a longer one), saying what goes wrong and which integrators do hold it: what
    /// `simulate` prints and the daemon's reply to a `param set` carries.
    pub fn warning(&self) -> Option<String> {
        let method = self.method();
        let (_, why) = self.unfit.iter().find(|(m, _)| *m == method)?;
        // The scene measured its own step: a shorter one may well hold.
        if self.dt < self.unfit_dt * (1.0 - 1e-12) {
            return None;
        }
        let hold: Vec<&str> = Method::EVERY
            .iter()
            .filter(|m| !self.unfit.iter().any(|(u, _)| u == *m))
            .map(|m| m.name())
            .collect();
        Some(format!(
            "{method} cannot hold this scene at dt = {} s: {why} (the scene's \
             run.cannot_hold); {} hold it",
            self.dt,
            hold.join(", ")
        ))
    }

    /// Advances one tick of `dt`: integrate, project onto the hard constraints (when the
    /// scene has any), then resolve plane contacts. On error the state is what it was
    /// before the call. The time after it is the clock's for the next tick (see
    /// [`Clock`]). Inlined into callers' loops: on small systems the call and the moves of
    /// its report are a visible part of the step.
    #[inline]
    pub fn step(&mut self) -> Result<StepReport, StepError> {
        let has_planes = !self.system.planes.is_empty();
        let project = self.system.constraints.feedback.project;
        let projects = project && !self.system.constraints.is_empty();
        if has_planes || projects {
            // Sized when built; resized (once) only if constraints came after.
            self.x_before.resize(self.system.len(), Vec3::zeros());
            self.x_before.copy_from_slice(&self.system.particles.x);
        }
        if has_planes {
            self.v_before.copy_from_slice(&self.system.particles.v);
        }
        let t_end = time_at((self.anchor_tick, self.anchor_t), self.tick + 1, self.dt);
        let mut report = self
            .integrator
            .step(&mut self.system, self.dt, t_end, &self.settings)?;
        if !self.system.constraints.is_empty() {
            let stats = self.system.constraints.take_stats();
            report.constraint_iters = stats.iters;
            report.constraint_residual = stats.residual;
            report.constraint_degraded = stats.degraded();
            report.converged &= !stats.degraded();
        }
        self.system.t = t_end;
        self.tick += 1;
        if !self.system.constraints.is_empty() {
            self.hold_constraints(project, &mut report);
        }
        if has_planes {
            let held = self.integrator.solve_contacts();
            let before = (&self.x_before[..], &self.v_before[..]);
            let contacts = self.system.collide(before, held);
            report.contacts = report.solve_contacts + contacts.bounces + contacts.resting;
            if contacts.edited() {
                self.integrator.restart_after_contact();
            }
        }
        if !self.system.user.impulses_empty() {
            self.system.user.end_step();
            self.integrator.restart();
        }
        self.last = report;
        Ok(report)
    }

    /// After the step, at its end time: projects the state onto the hard constraints
    /// (`constraints.project`) or only measures their drift, into the report.
    #[inline]
    fn hold_constraints(&mut self, project: bool, report: &mut StepReport) {
        let sys = &mut self.system;
        let p = &mut sys.particles;
        let c = &mut sys.constraints;
        let drift = if project {
            let x0 = &self.x_before;
            c.stabilize(sys.t, self.dt, x0, &mut p.x, &mut p.v, &p.inv_mass)
        } else {
            c.drift(sys.t, &p.x, &p.v, &p.inv_mass)
        };
        if drift.moved {
            self.integrator.adopt_projection(&self.system);
        }
        report.constraint_degraded |= drift.short;
        report.converged &= !drift.short;
        report.drift = drift;
    }

    pub fn tick(&self) -> u64 {
        self.tick
    }

    pub fn time(&self) -> f64 {
        self.system.t
    }

    /// The tick, its time and the clock's anchor: what a saved state needs, with the
    /// positions and velocities, to continue bit for bit after [`Simulation::restore_clock`].
    pub fn clock(&self) -> Clock {
        Clock {
            tick: self.tick,
            t: self.system.t,
            anchor_tick: self.anchor_tick,
            anchor_t: self.anchor_t,
        }
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn method(&self) -> Method {
        self.integrator.method()
    }

    pub fn last_report(&self) -> StepReport {
        self.last
    }

    pub fn last_cg(&self) -> Option<CgReport> {
        self.integrator.last_cg()
    }

    pub fn energy(&self) -> Energy {
        self.system.energy()
    }

    pub fn x(&self) -> &[Vec3] {
        &self.system.particles.x
    }

    pub fn v(&self) -> &[Vec3] {
        &self.system.particles.v
    }

    /// Switches the integrator between steps; the state carries over unchanged.
    pub fn set_method(&mut self, method: Method) {
        if method != self.method() {
            self.integrator = build(method, &self.system, &self.settings);
        }
    }

    /// Changes the step; the state carries over unchanged, and the clock counts the new
    /// steps from this tick and time.
    pub fn set_dt(&mut self, dt: f64) -> Result<(), ParamError> {
        let value = self.param_spec("dt")?.check(&Value::Float(dt))?;
        self.change_dt(value.as_f64());
        self.integrator.restart();
        Ok(())
    }

    /// A new step, the clock anchored at the current tick and time if it differs (the same
    /// step keeps the anchor, and so the same times, as if nothing had been set).
    fn change_dt(&mut self, dt: f64) {
        if dt.to_bits() != self.dt.to_bits() {
            self.anchor_tick = self.tick;
            self.anchor_t = self.system.t;
            self.dt = dt;
        }
    }

    /// Back to the scene's t = 0: positions, velocities, time and tick. Parameters and
    /// client forces stay as they are.
    pub fn reset(&mut self) {
        let p = &mut self.system.particles;
        p.x.copy_from_slice(&self.initial_x);
        p.v.copy_from_slice(&self.initial_v);
        let from = self.system.t;
        self.system.constraints.retime(from, self.initial_t);
        self.system.t = self.initial_t;
        self.system.user.end_step();
        self.tick = 0;
        self.anchor_tick = 0;
        self.anchor_t = self.initial_t;
        self.last = StepReport::default();
        self.integrator = build(self.method(), &self.system, &self.settings);
    }

    /// Puts back a state taken earlier at `tick` (the last good one after a blow-up, say):
    /// positions, velocities, time and tick. Parameters and client forces stay as they are.
    /// `x` and `v` hold one `[x, y, z]` per particle. The clock keeps its anchor when the
    /// anchor gives `t` at `tick` (a state of the current run since the last change of `dt`:
    /// the run then continues bit for bit as it did from there), and is anchored at
    /// (`tick`, `t`) otherwise; [`Simulation::restore_clock`] puts back a saved anchor too.
    pub fn restore(&mut self, tick: u64, t: f64, x: &[[f64; 3]], v: &[[f64; 3]]) {
        let clock = Clock {
            tick,
            t,
            anchor_tick: self.anchor_tick,
            anchor_t: self.anchor_t,
        };
        self.restore_clock(clock, x, v);
    }

    /// [`Simulation::restore`] with the clock a state was saved with ([`Simulation::clock`]):
    /// its anchor is put back with it when it gives the saved time at the saved tick with the
    /// current `dt` (a state saved with the same `dt` continues bit for bit as the run it
    /// was taken from); otherwise the clock is anchored at the saved tick and time.
    pub fn restore_clock(&mut self, clock: Clock, x: &[[f64; 3]], v: &[[f64; 3]]) {
        let Clock { tick, t, .. } = clock;
        if clock.anchored(self.dt) {
            (self.anchor_tick, self.anchor_t) = (clock.anchor_tick, clock.anchor_t);
        } else {
            (self.anchor_tick, self.anchor_t) = (tick, t);
        }
        let p = &mut self.system.particles;
        for (dst, src) in p.x.iter_mut().zip(x) {
            *dst = Vec3::from(*src);
        }
        for (dst, src) in p.v.iter_mut().zip(v) {
            *dst = Vec3::from(*src);
        }
        let from = self.system.t;
        self.system.constraints.retime(from, t);
        self.system.t = t;
        self.tick = tick;
        self.system.user.end_step();
        self.integrator.restart();
    }

    /// Every parameter with its current value and range.
    pub fn params(&self) -> Vec<Param> {
        let s = &self.settings;
        let mut out = vec![
            Param::float("dt", self.dt, "step size h (s)")
                .above(0.0)
                .at_most(MAX_DT),
            Param::choice(
                "integrator",
                self.method().name(),
                &Method::names(),
                "integration method",
            ),
            Param::float(
                "integrator.tol",
                s.rtol,
                "relative tolerance of the adaptive integrator",
            )
            .at_least(1e-14)
            .at_most(0.1),
            Param::float(
                "integrator.atol",
                s.atol,
                "absolute tolerance of the adaptive integrator",
            )
            .at_least(1e-16)
            .at_most(1.0),
            Param::float(
                "integrator.cg_tol",
                s.cg_tol,
                "relative residual at which conjugate gradient stops",
            )
            .at_least(1e-16)
            .at_most(0.1),
            Param::int(
                "integrator.cg_max_iter",
                s.cg_max_iter as i64,
                "conjugate-gradient iteration cap",
            )
            .at_least(1.0)
            .at_most(1e6),
            Param::float(
                "integrator.newton_tol",
                s.newton_tol,
                "implicit Euler: Newton residual, relative to the step's impulse, to accept",
            )
            .at_least(1e-16)
            .at_most(0.1),
            Param::int(
                "integrator.newton_max_iter",
                s.newton_max_iter as i64,
                "implicit Euler: most Newton iterates per step (1: linearized Baraff-Witkin)",
            )
            .at_least(1.0)
            .at_most(1000.0),
            Param::choice(
                "integrator.newton_curvature",
                s.curvature.name(),
                &Curvature::NAMES,
                "implicit integrators: the Newton corrections' curvature (clamped: energy never rises; exact: fast on folding cloth)",
            ),
            Param::int(
                "integrator.threads",
                s.threads as i64,
                "implicit integrators: threads for assembly and CG (same result on any number)",
            )
            .at_least(1.0)
            .at_most(MAX_THREADS as f64),
            Param::int(
                "integrator.substeps",
                s.substeps as i64,
                "xpbd: substeps per step",
            )
            .at_least(1.0)
            .at_most(MAX_SUBSTEPS as f64),
        ];
        for named in &self.system.forces {
            named.force.params(&named.name, &mut out);
        }
        for named in &self.system.planes {
            named.plane.params(&named.name, &mut out);
        }
        if !self.system.constraints.is_empty() {
            self.system.constraints.params(&mut out);
        }
        out
    }

    fn param_spec(&self, name: &str) -> Result<Param, ParamError> {
        self.params()
            .into_iter()
            .find(|p| p.name == name)
            .ok_or_else(|| ParamError::NotFound {
                name: name.to_string(),
            })
    }

    pub fn get_param(&self, name: &str) -> Result<Value, ParamError> {
        self.param_spec(name).map(|p| p.value)
    }

    /// Sets several parameters together: every value is checked first, and either all are
    /// applied or none is.
    pub fn set_params(&mut self, values: &[(String, Value)]) -> Result<(), ParamError> {
        let specs = self.params();
        let mut checked = Vec::with_capacity(values.len());
        for (name, value) in values {
            let spec = specs
                .iter()
                .find(|p| &p.name == name)
                .ok_or_else(|| ParamError::NotFound { name: name.clone() })?;
            checked.push((name.as_str(), spec.check(value)?));
        }
        for (name, value) in checked {
            self.apply_param(name, &value)?;
        }
        self.integrator.restart();
        Ok(())
    }

    /// Applies one checked value (cannot fail for a name `params` lists).
    fn apply_param(&mut self, name: &str, value: &Value) -> Result<(), ParamError> {
        match name {
            "dt" => self.change_dt(value.as_f64()),
            "integrator" => {
                if let Value::Str(s) = value {
                    let method = s.parse().map_err(|e: super::integrate::UnknownMethod| {
                        ParamError::Invalid {
                            name: name.to_string(),
                            reason: e.to_string(),
                        }
                    })?;
                    self.set_method(method);
                }
            }
            "integrator.tol" => self.settings.rtol = value.as_f64(),
            "integrator.atol" => self.settings.atol = value.as_f64(),
            "integrator.cg_tol" => self.settings.cg_tol = value.as_f64(),
            "integrator.cg_max_iter" => self.settings.cg_max_iter = value.as_f64() as u32,
            "integrator.newton_tol" => self.settings.newton_tol = value.as_f64(),
            "integrator.newton_max_iter" => {
                self.settings.newton_max_iter = value.as_f64() as u32;
            }
            "integrator.newton_curvature" => {
                if let Value::Str(s) = value {
                    self.settings.curvature =
                        Curvature::parse(s).ok_or_else(|| ParamError::Invalid {
                            name: name.to_string(),
                            reason: format!("unknown curvature '{s}' (known: clamped, exact)"),
                        })?;
                }
            }
            "integrator.substeps" => self.settings.substeps = value.as_f64() as u32,
            "integrator.threads" => {
                let threads = value.as_f64() as u32;
                self.integrator
                    .set_threads(threads)
                    .map_err(|e| ParamError::Invalid {
                        name: name.to_string(),
                        reason: e.to_string(),
                    })?;
                self.settings.threads = threads;
            }
            _ => {
                let (object, field) = name.split_once('.').ok_or_else(|| ParamError::NotFound {
                    name: name.to_string(),
                })?;
                let sys = &mut self.system;
                if let Some(force) = sys.force_mut(object) {
                    force.set(field, value)?;
                } else if let Some(plane) = sys.planes.iter_mut().find(|p| p.name == object) {
                    plane.plane.set(field, value)?;
                } else if !sys.constraints.set(object, field, value, sys.t)? {
                    return Err(ParamError::NotFound {
                        name: name.to_string(),
                    });
                }
            }
        }
        Ok(())
    }

    /// Sets or replaces a constant (dragging) force by id.
    pub fn set_constant_force(
        &mut self,
        id: &str,
        particles: &[u32],
        force: [f64; 3],
        client: Option<&str>,
    ) -> Result<(), UserForceError> {
        let n = self.system.len();
        self.system
            .user
            .set_constant(id, particles, force, client, n)?;
        self.integrator.restart();
        Ok(())
    }

    /// Sets or moves a mouse spring by id.
    pub fn set_drag(
        &mut self,
        id: &str,
        particle: u32,
        target: [f64; 3],
        stiffness: f64,
        damping_ratio: f64,
        client: Option<&str>,
    ) -> Result<(), UserForceError> {
        let n = self.system.len();
        self.system
            .user
            .set_drag(id, particle, target, stiffness, damping_ratio, client, n)?;
        self.integrator.restart();
        Ok(())
    }

    /// Adds a force for the next step only.
    pub fn add_impulse(
        &mut self,
        particles: &[u32],
        force: [f64; 3],
    ) -> Result<(), UserForceError> {
        let n = self.system.len();
        self.system.user.add_impulse(particles, force, n)?;
        self.integrator.restart();
        Ok(())
    }

    /// Removes one client force by id, or all of them; returns how many went.
    pub fn clear_forces(&mut self, id: Option<&str>) -> Result<usize, UserForceError> {
        let n = match id {
            Some(id) => self.system.user.clear(id).map(|_| 1)?,
            None => self.system.user.clear_all(),
        };
        self.integrator.restart();
        Ok(n)
    }

    /// Removes the forces tagged with `client`; returns their ids.
    pub fn release_client(&mut self, client: &str) -> Vec<String> {
        let ids = self.system.user.release_client(client);
        if !ids.is_empty() {
            self.integrator.restart();
        }
        ids
    }
}

/// An integrator for `method` with its solves on `settings.threads` threads (on the
/// stepping thread alone if that many cannot be started: the result is the same).
fn build(method: Method, system: &ParticleSystem, settings: &Settings) -> Integrator {
    let mut integrator = Integrator::new(method, system);
    if integrator.set_threads(settings.threads).is_err() {
        let _ = integrator.set_threads(1);
    }
    integrator
}
