//! Steady solves: Newton's method on the steady Navier–Stokes equations (Stokes start).

use super::fluid::CpuFluid;
use anyhow::{bail, Result};

/// How a steady Newton solve went.
#[derive(Clone, Debug)]
pub struct NewtonReport {
    pub iterations: usize,
    /// Relative velocity change of each iteration.
    pub changes: Vec<f64>,
    pub residual: f64,
}

impl CpuFluid {
    /// The convection load N(w) = ∫ ρ (w·∇)w·v at every velocity row, by this backend's own
    /// assembly (the load of a Newton step about w): the oracle of the GPU's convection kernel.
    pub fn convection_load(&mut self, w: &[f64]) -> Vec<f64> {
        let kept = self.assembled_rhs.clone();
        self.assemble_system(false, None);
        let without = self.assembled_rhs.clone();
        self.assemble_system(false, Some(w));
        let load = self.assembled_rhs.iter().zip(&without).take(2 * self.space.n_velocity_nodes()).map(|(a, b)| a - b).collect();
        self.assembled_rhs = kept;
        load
    }

    /// Solves the steady problem; every iteration refactorizes (the Jacobian changes).
    pub fn solve_steady_newton(&mut self, tol: f64, max_iter: usize) -> Result<NewtonReport> {
        let nn = self.space.n_velocity_nodes();
        let mut changes = Vec::new();
        for it in 0..=max_iter {
            let about = if it == 0 || !self.problem.inertia { None } else { Some(self.x.clone()) };
            self.assemble_system(true, about.as_deref());
            self.apply_boundary_conditions(self.t, true);
            self.matrix_changed = true;
            self.solve_system()?;
            let limit = self.problem.guard.max_residual;
            if !(self.last_residual <= limit) {
                return Err(crate::backend::NumericalFailure(format!(
                    "steady Newton iteration {it}, stage solve, field velocity/pressure: the linear solve ended at relative residual {:.3e}, above solver.max_residual = {limit:.1e}",
                    self.last_residual
                ))
                .into());
            }
            let du: f64 = (0..2 * nn).map(|i| (self.x[i] - self.x_prev[i]).powi(2)).sum::<f64>().sqrt();
            let un: f64 = (0..2 * nn).map(|i| self.x[i].powi(2)).sum::<f64>().sqrt().max(1e-300);
            let change = du / un;
            changes.push(change);
            if !self.problem.inertia || (it > 0 && change < tol) {
                return Ok(NewtonReport { iterations: it + 1, changes, residual: self.last_residual });
            }
            if !change.is_finite() || change > 1e8 {
                return Err(crate::backend::NumericalFailure(format!(
                    "steady Newton iteration {it}, stage solve, field velocity: diverged, relative velocity change {change:.3e} (linear solve's relative residual {:.3e})",
                    self.last_residual
                ))
                .into());
            }
        }
        bail!("steady Newton did not converge in {max_iter} iterations: last relative change {:.3e} (tolerance {tol:.1e})", changes.last().unwrap())
    }
}
