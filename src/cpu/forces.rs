//! Forces on obstacles and pressure differences.
//!
//! Body-fitted obstacles: the volume-integral (variational) formula F·e = −R(u, p; Φ_e), with
//! Φ_e = e at the obstacle's boundary nodes and 0 elsewhere, R the momentum residual of the
//! unconstrained rows. Penalized obstacles: the penalty force ∫_B κ χ u, which the body exerts
//! back on the fluid.

use super::fluid::CpuFluid;
use crate::fem::basis::p2_eval;
use crate::mesh::Role;

impl CpuFluid {
    /// Force of the fluid on all body-fitted obstacle boundaries together.
    pub fn body_fitted_force(&self) -> Option<[f64; 2]> {
        let (raw, rhs) = (self.raw_values.as_ref()?, self.raw_rhs.as_ref()?);
        let mut f = [0.0; 2];
        for (node, roles) in &self.boundary_nodes {
            if !roles.contains(&Role::Obstacle) {
                continue;
            }
            for (k, dof) in [self.space.ux(*node), self.space.uy(*node)].into_iter().enumerate() {
                let mut r = -rhs[dof];
                for j in self.pattern.row_ptr[dof]..self.pattern.row_ptr[dof + 1] {
                    r += raw[j] * self.x[self.pattern.col_idx[j]];
                }
                f[k] -= r;
            }
        }
        Some(f)
    }

    /// Force of the fluid on each penalized obstacle.
    pub fn penalty_forces(&self) -> Vec<[f64; 2]> {
        let mut f = vec![[0.0; 2]; self.problem.obstacles.len()];
        let nn = self.space.n_velocity_nodes();
        for t in 0..self.space.mesh.triangles.len() {
            if !self.cover.is_covered(t) {
                continue;
            }
            let kappa = self.problem.penalty(self.element_size[t]);
            let el = self.space.elements[t];
            let (ux, uy) = (el.map(|a| self.x[a]), el.map(|a| self.x[nn + a]));
            self.cover.for_each_point(t, |q| {
                if q.chi > 0.0 {
                    let s = q.weight * q.chi * kappa;
                    f[q.body as usize][0] += s * p2_eval(q.bary, &ux);
                    f[q.body as usize][1] += s * p2_eval(q.bary, &uy);
                }
            });
        }
        f
    }

    /// Force coefficients 2F/(ρU²D) of the obstacles: body-fitted first, then each penalized one.
    pub fn force_coefficients(&self) -> Vec<[f64; 2]> {
        let Some(s) = self.problem.force_scale else { return Vec::new() };
        let scale = 2.0 / (self.problem.density * s.velocity * s.velocity * s.length);
        self.body_fitted_force().into_iter().chain(self.penalty_forces()).map(|f| [scale * f[0], scale * f[1]]).collect()
    }

    /// p(a) − p(b) for the scene's probe pair.
    pub fn pressure_drop(&self) -> Option<f64> {
        let [a, b] = self.problem.pressure_probes?;
        Some(self.pressure_at(a) - self.pressure_at(b))
    }
}
