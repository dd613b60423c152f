//! The CPU backend's state as a checkpoint holds it, and its restoration.

use super::CpuFluid;
use crate::checkpoint::FluidState;
use anyhow::{bail, Result};

impl CpuFluid {
    pub fn snapshot(&self) -> FluidState {
        let mut multipliers: Vec<((usize, usize), f64)> = self.contact_multipliers.iter().map(|(k, v)| (*k, *v)).collect();
        multipliers.sort_by_key(|(k, _)| *k);
        FluidState {
            step: self.step,
            t: self.t,
            x: self.x.clone(),
            x_prev: self.x_prev.clone(),
            particles: self.particles.clone(),
            multipliers,
            removed: self.removed.clone(),
            last_residual: self.last_residual,
        }
    }

    /// Continues from a saved state. Matrices, covers and factorizations are rebuilt at the next
    /// step from the state alone, so the run goes on bit-for-bit as if never stopped.
    pub fn restore(&mut self, s: FluidState) -> Result<()> {
        if s.x.len() != self.x.len() || s.x_prev.len() != self.x.len() {
            bail!("the saved state has {} unknowns, this problem {}", s.x.len(), self.x.len());
        }
        self.step = s.step;
        self.t = s.t;
        self.x = s.x;
        self.x_prev = s.x_prev;
        self.particles = s.particles;
        self.contact_multipliers = s.multipliers.into_iter().collect();
        self.removed = s.removed;
        self.last_residual = s.last_residual;
        self.matrix_changed = true;
        self.factorized_for = None;
        self.particle_free_for = None;
        self.previously_covered.clear();
        Ok(())
    }

    /// The system of the last step as factorized: pattern, values and right-hand side with the
    /// boundary rows applied (the velocity block is symmetric positive definite).
    pub fn step_system(&self) -> (&crate::fem::Pattern, &[f64], &[f64]) {
        (&self.pattern, &self.values, &self.rhs)
    }

    /// One full assembly of matrix and load (what `bench` times as the CPU's assembly kernel).
    pub fn assemble_everything(&mut self) {
        self.assemble_system(true, None);
        self.matrix_changed = true;
    }

    /// Replaces the state at step n − 1 (a GPU read-back into this host mirror).
    pub fn set_previous(&mut self, x_prev: Vec<f64>) {
        self.x_prev = x_prev;
    }

    /// Kinetic energy ½ ρ_f ∫ |u|² (J/m), by the edge-midpoint rule on each element.
    pub fn kinetic_energy(&self) -> f64 {
        let nn = self.space.n_velocity_nodes();
        let rho = self.problem.density;
        (0..self.space.mesh.triangles.len())
            .map(|t| {
                let el = &self.space.elements[t];
                let mean: f64 = (3..6).map(|k| self.x[el[k]].powi(2) + self.x[nn + el[k]].powi(2)).sum::<f64>() / 3.0;
                0.5 * rho * self.space.mesh.area(t) * mean
            })
            .sum()
    }

    /// Every velocity, pressure and particle value is finite.
    pub fn first_non_finite(&self) -> Option<String> {
        let nn = 2 * self.space.n_velocity_nodes();
        if let Some(i) = self.x.iter().position(|v| !v.is_finite()) {
            return Some(if i < nn { format!("velocity (unknown {i})") } else { format!("pressure (unknown {i})") });
        }
        self.particles.iter().find(|p| ![p.x[0], p.x[1], p.theta, p.v[0], p.v[1], p.omega].iter().all(|v| v.is_finite())).map(|p| format!("particle {} state", p.id))
    }
}
