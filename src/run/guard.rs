//! The divergence guard (DESIGN.md §6): after every step, a non-finite value, a solve that ended
//! above its residual limit, or a kinetic energy beyond its bound stops the run.

use super::budget::EnergyBudget;
use crate::backend::SolveInfo;
use crate::cpu::CpuFluid;
use anyhow::{bail, Result};

pub(super) struct Guard {
    /// Kinetic energy (J/m) beyond which the run is diverging.
    pub energy_bound: f64,
    /// The velocity scale the bound is built on (m/s).
    pub velocity_scale: f64,
    /// Largest relative residual a solve may end with.
    pub residual_limit: f64,
    pub budget: EnergyBudget,
}

impl Guard {
    /// The bound: `energy_limit` × ½ ρ_f |Ω| U², where U is the largest of the inflow speed, the
    /// Poiseuille speed of a pressure drive, the initial fluid and particle speeds, and the
    /// free-fall speed √(|g| D |ρ_p/ρ_f − 1|) of a particle across the domain's diameter D.
    /// The residual limit is the scene's on both backends: the GPU step's iterative refinement
    /// reaches f64-quality residuals.
    pub fn new(f: &CpuFluid) -> Guard {
        let p = &f.problem;
        let (lo, hi) = p.mesh.bounds();
        let (width, height) = (hi[0] - lo[0], hi[1] - lo[1]);
        let diameter = width.hypot(height);
        let inflow = p.inlet.map_or(0.0, |i| i.u_max.abs());
        let drive = p.body_force.as_ref().map_or(0.0, |b| {
            let g = b(lo, p.t_start);
            g[0].hypot(g[1]) * height * height / (8.0 * p.viscosity)
        });
        let nn = f.space.n_velocity_nodes();
        let initial = (0..nn).map(|a| f.x[a].hypot(f.x[nn + a])).fold(0.0, f64::max);
        let g = p.gravity[0].hypot(p.gravity[1]);
        let settling = p.particles.iter().map(|q| (g * diameter * (q.density / p.density - 1.0).abs()).sqrt() + q.v[0].hypot(q.v[1]) + q.omega.abs() * q.radius).fold(0.0, f64::max);
        let u = inflow.max(drive).max(initial).max(settling).max(f64::MIN_POSITIVE.sqrt());
        let area: f64 = (0..p.mesh.triangles.len()).map(|t| p.mesh.area(t)).sum();
        let residual_limit = p.guard.max_residual;
        let scale = 0.5 * p.density * area * u * u;
        Guard { energy_bound: p.guard.energy_limit * scale, velocity_scale: u, residual_limit, budget: EnergyBudget::new(f, scale) }
    }

    /// The solve's residual against its limit (every step, on any backend).
    pub fn check_solve(&self, f: &CpuFluid, step: usize, solve: &SolveInfo) -> Result<()> {
        let t = f.problem.t_start + step as f64 * f.problem.dt;
        let limit = self.residual_limit;
        if !(solve.relative_residual <= limit) {
            bail!(
                "step {step}, t = {t:.6e} s, stage solve, field velocity/pressure: the linear solve ended at relative residual {:.3e}, above solver.max_residual = {limit:.1e}",
                solve.relative_residual
            );
        }
        Ok(())
    }

    /// Checks the state after a step (the solve's residual is `check_solve`'s); the error names
    /// step, time, stage, field and residual.
    pub fn check(&mut self, f: &CpuFluid, solve: &SolveInfo) -> Result<()> {
        let (step, t) = (f.step, f.t);
        if let Some(field) = f.first_non_finite() {
            bail!("step {step}, t = {t:.6e} s, stage move: the {field} is not finite (last solve's relative residual {:.3e})", solve.relative_residual);
        }
        let energy = f.kinetic_energy();
        if !(energy <= self.energy_bound) {
            bail!(
                "step {step}, t = {t:.6e} s, stage solve, field velocity: the kinetic energy {energy:.3e} J/m exceeds its bound {:.3e} J/m (solver.energy_limit = {} times ½ ρ|Ω|U², U = {:.3e} m/s); last solve's relative residual {:.3e}",
                self.energy_bound,
                f.problem.guard.energy_limit,
                self.velocity_scale,
                solve.relative_residual
            );
        }
        self.budget.check(f)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::TimeMode;

    #[test]
    fn a_non_finite_value_stops_the_run_naming_the_field() {
        let mut f = CpuFluid::new(crate::validate::poiseuille::problem(TimeMode::Transient { steps: 1 })).unwrap();
        let mut guard = Guard::new(&f);
        let ok = SolveInfo { relative_residual: 1e-15, factorized: true };
        assert!(guard.check(&f, &ok).is_ok());
        let p0 = 2 * f.space.n_velocity_nodes();
        f.x[p0 + 1] = f64::INFINITY;
        let e = guard.check(&f, &ok).unwrap_err().to_string();
        assert!(e.contains("pressure") && e.contains("not finite") && e.contains("step 0"), "{e}");
        f.x[p0 + 1] = 0.0;
        f.x[3] = f64::NAN;
        let e = guard.check(&f, &ok).unwrap_err().to_string();
        assert!(e.contains("velocity") && e.contains("not finite"), "{e}");
    }
}
