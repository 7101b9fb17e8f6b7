//! Linearized implicit Euler (Baraff & Witkin 1998) on a block-sparse system solved by CG.

use super::cg::{Cg, CgReport};
use super::{Settings, StepError, StepReport};
use crate::sim::force::JacobianMode;
use crate::sim::sparse::BlockSparse;
use crate::sim::system::ParticleSystem;
use crate::sim::{Mat3, Vec3};

/// One step solves (M - h df/dv - h^2 df/dx) dv = h (f0 + h df/dx v0), then
/// v1 = v0 + dv and x1 = x0 + h v1. Pinned particles are filtered out of the solve, so
/// they never move.
#[derive(Clone, Debug)]
pub struct ImplicitEuler {
    jx: BlockSparse,
    jv: BlockSparse,
    a: BlockSparse,
    accel: Vec<Vec3>,
    rhs: Vec<Vec3>,
    dv: Vec<Vec3>,
    cg: Cg,
    last: CgReport,
}

impl ImplicitEuler {
    pub fn new(system: &ParticleSystem) -> Self {
        let n = system.len();
        let z = vec![Vec3::zeros(); n];
        ImplicitEuler {
            jx: system.jacobian_pattern(),
            jv: system.jacobian_pattern(),
            a: system.jacobian_pattern(),
            accel: z.clone(),
            rhs: z.clone(),
            dv: z,
            cg: Cg::new(n),
            last: CgReport::default(),
        }
    }

    pub fn last_cg(&self) -> CgReport {
        self.last
    }

    pub fn step(
        &mut self,
        sys: &mut ParticleSystem,
        h: f64,
        settings: &Settings,
    ) -> Result<StepReport, StepError> {
        // f0 is left in the accumulators by derivEval.
        sys.derive_current(&mut self.accel);
        sys.jacobian_current(JacobianMode::Solver, &mut self.jx, &mut self.jv);
        self.assemble(sys, h);
        let p = &sys.particles;
        // rhs = h (f0 + h df/dx v0)
        self.jx.mul(&p.v, &mut self.rhs);
        for (r, f) in self.rhs.iter_mut().zip(&p.f) {
            *r = h * (f + h * *r);
        }
        let report = self.cg.solve(
            &self.a,
            &self.rhs,
            &mut self.dv,
            &p.pinned,
            settings.cg_tol,
            settings.cg_max_iter,
        )?;
        self.last = report;
        let p = &mut sys.particles;
        for ((x, v), dv) in p.x.iter_mut().zip(p.v.iter_mut()).zip(&self.dv) {
            *v += dv;
            *x += h * *v;
        }
        Ok(StepReport {
            deriv_evals: 1,
            substeps: 1,
            rejected: 0,
            cg_iters: report.iters,
            cg_residual: report.residual,
            contacts: 0,
        })
    }

    /// A = M - h Jv - h^2 Jx, block by block.
    fn assemble(&mut self, sys: &ParticleSystem, h: f64) {
        let h2 = h * h;
        for (((a, jx), jv), &m) in self
            .a
            .diag
            .iter_mut()
            .zip(&self.jx.diag)
            .zip(&self.jv.diag)
            .zip(&sys.particles.mass)
        {
            *a = Mat3::identity() * m - h * jv - h2 * jx;
        }
        for ((a, jx), jv) in self
            .a
            .upper
            .iter_mut()
            .zip(&self.jx.upper)
            .zip(&self.jv.upper)
        {
            *a = -h * jv - h2 * jx;
        }
        for ((a, jx), jv) in self
            .a
            .lower
            .iter_mut()
            .zip(&self.jx.lower)
            .zip(&self.jv.lower)
        {
            *a = -h * jv - h2 * jx;
        }
    }
}
