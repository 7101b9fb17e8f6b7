//! Scene descriptions (TOML text) turned into simulations, with validation.
//!
//! A scene lists particles (one by one, or generated as chains and grids), named force
//! objects and colliders, and how to run it. It holds only what it declares. Every
//! mistake is reported with the file, the field and the reason; see `config/scenes/` and
//! the README for the format.
//!
//! The file's schema is in `spec`; validation builds the particles (`bodies`), then the
//! force objects and colliders (`objects`) and the constraints (`constraints`), with the
//! field checks of `check`.

mod bodies;
mod check;
mod constraints;
mod objects;
mod spec;

pub use bodies::MAX_PARTICLES;
pub use check::SceneError;
pub use objects::MAX_SPRINGS;
pub use spec::{
    ChainSpec, ColliderSpec, ConstraintSpec, FeedbackSpec, ForceSpec, GridSpec, LineSpec, Links,
    ParticleSpec, PlaneSpec, RunSpec, SceneSpec,
};

use super::integrate::{Curvature, Method, Settings};
use super::simulation::{Simulation, MAX_DT, MAX_SUBSTEPS};
use super::system::ParticleSystem;
use crate::sim::lanes::MAX_THREADS;
use check::Check;

/// A validated scene, ready to build simulations from (as often as needed: each build is
/// the scene at t = 0).
#[derive(Clone, Debug)]
pub struct Scene {
    pub name: String,
    pub description: String,
    pub method: Method,
    pub dt: f64,
    pub rtf: f64,
    pub settings: Settings,
    /// The integrators that cannot hold the scene at its step, with what goes wrong
    /// (`[run.cannot_hold]`): [`Simulation::warning`] says so when one is chosen.
    pub cannot_hold: Vec<(Method, String)>,
    system: ParticleSystem,
}

impl Scene {
    /// Parses and validates scene text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Scene, SceneError> {
        let check = Check { file };
        let de = toml::Deserializer::parse(text).map_err(|e| {
            check.err(
                "",
                format!("{} ({})", e.message(), location(text, e.span())),
            )
        })?;
        let spec: SceneSpec = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            let inner = e.into_inner();
            let field = if field == "." { String::new() } else { field };
            check.err(field, inner.message().to_string())
        })?;
        Scene::from_spec(&spec, file)
    }

    /// Validates a parsed description.
    pub fn from_spec(spec: &SceneSpec, file: &str) -> Result<Scene, SceneError> {
        let c = Check { file };
        let mut taken = Vec::new();
        if spec.name.is_empty()
            || !spec
                .name
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-')
        {
            return Err(c.err(
                "name",
                "must be non-empty letters, digits, '_' or '-' (it becomes a key segment)",
            ));
        }
        let run = &spec.run;
        let method: Method = run
            .integrator
            .parse()
            .map_err(|e: super::integrate::UnknownMethod| c.err("run.integrator", e.to_string()))?;
        let dt = c.positive("run.dt", run.dt)?;
        if dt > MAX_DT {
            return Err(c.err("run.dt", format!("must be <= {MAX_DT} s, got {dt}")));
        }
        let rtf = c.non_negative("run.rtf", run.rtf)?;
        let mut settings = Settings::default();
        if let Some(tol) = run.tol {
            settings.rtol = c.positive("run.tol", tol)?;
        }
        if let Some(atol) = run.atol {
            settings.atol = c.positive("run.atol", atol)?;
        }
        if let Some(cg_tol) = run.cg_tol {
            settings.cg_tol = c.positive("run.cg_tol", cg_tol)?;
        }
        if let Some(it) = run.cg_max_iter {
            if it == 0 {
                return Err(c.err("run.cg_max_iter", "must be >= 1"));
            }
            settings.cg_max_iter = it;
        }
        // The same ranges as the parameters integrator.newton_tol / newton_max_iter.
        if let Some(tol) = run.newton_tol {
            c.finite("run.newton_tol", tol)?;
            if !(1e-16..=0.1).contains(&tol) {
                return Err(c.err(
                    "run.newton_tol",
                    format!("must be in [1e-16, 0.1], got {tol}"),
                ));
            }
            settings.newton_tol = tol;
        }
        if let Some(it) = run.newton_max_iter {
            if !(1..=1000).contains(&it) {
                return Err(c.err(
                    "run.newton_max_iter",
                    format!("must be in [1, 1000], got {it}"),
                ));
            }
            settings.newton_max_iter = it;
        }
        if let Some(name) = &run.newton_curvature {
            settings.curvature = Curvature::parse(name).ok_or_else(|| {
                c.err(
                    "run.newton_curvature",
                    format!("must be \"clamped\" or \"exact\", got \"{name}\""),
                )
            })?;
        }
        // The same range as the parameter integrator.threads.
        if let Some(threads) = run.threads {
            if !(1..=MAX_THREADS).contains(&threads) {
                return Err(c.err(
                    "run.threads",
                    format!("must be in [1, {MAX_THREADS}], got {threads}"),
                ));
            }
            settings.threads = threads;
        }

        if let Some(substeps) = run.substeps {
            if !(1..=MAX_SUBSTEPS).contains(&substeps) {
                return Err(c.err(
                    "run.substeps",
                    format!("must be in [1, {MAX_SUBSTEPS}], got {substeps}"),
                ));
            }
            settings.substeps = substeps;
        }
        let feedback = constraints::feedback(&c, &run.constraints)?;
        let mut cannot_hold = Vec::with_capacity(run.cannot_hold.len());
        for (name, why) in &run.cannot_hold {
            let field = format!("run.cannot_hold.{name}");
            let unfit: Method = name
                .parse()
                .map_err(|e: super::integrate::UnknownMethod| c.err(&field, e.to_string()))?;
            if unfit == method {
                return Err(c.err(&field, "is the scene's own integrator"));
            }
            if why.trim().is_empty() {
                return Err(c.err(&field, "must say what goes wrong"));
            }
            cannot_hold.push((unfit, why.clone()));
        }

        let bodies::Bodies {
            particles,
            mut forces,
            constraints: mut held,
        } = bodies::bodies(&c, spec, &mut taken)?;
        objects::add_forces(&c, &spec.forces, &particles, &mut forces, &mut taken)?;
        let planes = objects::planes(&c, &spec.colliders, &mut taken)?;
        constraints::add_constraints(&c, &spec.constraints, &particles, &mut held, &mut taken)?;
        let mut system = ParticleSystem::new(particles, forces, planes);
        constraints::attach(&c, &mut system, held, feedback)?;

        Ok(Scene {
            name: spec.name.clone(),
            description: spec.description.clone(),
            method,
            dt,
            rtf,
            settings,
            cannot_hold,
            system,
        })
    }

    /// The particle system at t = 0.
    pub fn system(&self) -> &ParticleSystem {
        &self.system
    }

    /// A fresh simulation of the scene at t = 0 with its own integrator and step.
    pub fn build(&self) -> Simulation {
        self.build_with(None, None)
    }

    /// The same, with another integrator or step.
    pub fn build_with(&self, method: Option<Method>, dt: Option<f64>) -> Simulation {
        let mut sim = Simulation::new(
            self.system.clone(),
            method.unwrap_or(self.method),
            dt.unwrap_or(self.dt),
            self.settings,
        );
        sim.set_cannot_hold(self.cannot_hold.clone(), self.dt);
        sim
    }
}

/// "line L, column C" for a byte span in `text`.
fn location(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    match span {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
            format!("line {line}, column {col}")
        }
        None => "unknown position".into(),
    }
}
