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
        if !self.problem.has_body_fitted_obstacle() {
            return None;
        }
        let (raw, rhs) = (&self.assembled, &self.assembled_rhs);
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

    /// Force of the fluid on each penalized obstacle (the cover numbers them first; the
    /// particles after them carry no velocity penalty, see `hydrodynamic_load`).
    pub fn penalty_forces(&self) -> Vec<[f64; 2]> {
        let n_obstacles = self.problem.obstacles.len();
        let mut f = vec![[0.0; 2]; n_obstacles];
        let nn = self.space.n_velocity_nodes();
        for t in 0..self.space.mesh.triangles.len() {
            if !self.cover.is_covered(t) {
                continue;
            }
            let kappa = self.problem.penalty(self.element_size[t]);
            let el = self.space.elements[t];
            let (ux, uy) = (el.map(|a| self.x[a]), el.map(|a| self.x[nn + a]));
            self.cover.for_each_point(t, |q| {
                if q.chi > 0.0 && (q.body as usize) < n_obstacles {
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

impl CpuFluid {
    /// Force on a penalized obstacle by the volume-integral formula with a smooth test function
    /// Φ = e ψ(|x − x_b|), ψ = 1 inside r1 and 0 outside r2: F·e = −R_fluid(u, p; Φ). With
    /// R < r1 the integrand lives in the fluid, away from the cut elements where the penalized
    /// solution is least accurate. Steady problems only (no time-derivative term).
    pub fn annulus_force(&self, body: usize, r1: f64, r2: f64) -> [f64; 2] {
        use crate::fem::basis::{bary_gradients, p2_gradients, p2_values};
        use crate::fem::quadrature::RULE7;
        let c = self.problem.obstacles[body].center;
        let nn = self.space.n_velocity_nodes();
        let (rho, mu) = (self.problem.density, self.problem.viscosity);
        let mut f = [0.0; 2];
        for (t, el) in self.space.elements.iter().enumerate() {
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let dist = |p: [f64; 2]| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt();
            let (dmin, dmax) = v.iter().fold((f64::INFINITY, 0.0f64), |(a, b), p| (a.min(dist(*p)), b.max(dist(*p))));
            let h = self.element_size[t];
            if dmax < r1 - 2.0 * h || dmin > r2 + 2.0 * h {
                continue;
            }
            let (g, area) = bary_gradients(&v);
            let (ux, uy) = (el.map(|a| self.x[a]), el.map(|a| self.x[nn + a]));
            let pv = [0, 1, 2].map(|k| self.x[self.space.p(el[k])]);
            for (l, w) in RULE7 {
                let x = crate::fem::basis::point(&v, l);
                let r = dist(x);
                if r >= r2 {
                    continue;
                }
                let s = ((r - r1) / (r2 - r1)).clamp(0.0, 1.0);
                let psi = 1.0 - s * s * (3.0 - 2.0 * s);
                let dpsi_dr = if r > r1 && r < r2 { -6.0 * s * (1.0 - s) / (r2 - r1) } else { 0.0 };
                let grad_psi = [dpsi_dr * (x[0] - c[0]) / r.max(1e-300), dpsi_dr * (x[1] - c[1]) / r.max(1e-300)];
                let n = p2_values(l);
                let d = p2_gradients(l, &g);
                let u = [(0..6).map(|a| n[a] * ux[a]).sum::<f64>(), (0..6).map(|a| n[a] * uy[a]).sum::<f64>()];
                let gu = [
                    [(0..6).map(|a| d[a][0] * ux[a]).sum::<f64>(), (0..6).map(|a| d[a][1] * ux[a]).sum::<f64>()],
                    [(0..6).map(|a| d[a][0] * uy[a]).sum::<f64>(), (0..6).map(|a| d[a][1] * uy[a]).sum::<f64>()],
                ];
                let p: f64 = (0..3).map(|k| l[k] * pv[k]).sum();
                let wq = w * area;
                for i in 0..2 {
                    let conv = rho * (u[0] * gu[i][0] + u[1] * gu[i][1]) * psi;
                    let visc = mu * (gu[i][0] * grad_psi[0] + gu[i][1] * grad_psi[1]);
                    let pres = -p * grad_psi[i];
                    f[i] -= wq * (conv + visc + pres);
                }
            }
        }
        f
    }
}
