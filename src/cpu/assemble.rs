//! Assembly of the step matrix and right-hand side into the fixed CSR pattern.

use super::fluid::CpuFluid;
use crate::fem::basis::{bary_gradients, p2_gradients, p2_values, point};
use crate::fem::element::{element_system, Convection, PointCoefficients};
use crate::problem::CutPenalty;

impl CpuFluid {
    /// Assembles the right-hand side, and the matrix when `with_matrix`. With `newton_about`
    /// the steady convection is linearized (Newton) about that field.
    pub(super) fn assemble_system(&mut self, with_matrix: bool, newton_about: Option<&[f64]>) {
        if with_matrix {
            self.values.iter_mut().for_each(|v| *v = 0.0);
        }
        self.rhs.iter_mut().for_each(|v| *v = 0.0);
        let pb = &self.problem;
        let mass = pb.density * self.mass_factor();
        let history_scale = pb.density / pb.dt * if self.mass_factor() > 0.0 { 1.0 } else { 0.0 };
        let nn = self.space.n_velocity_nodes();
        let mut pts = Vec::with_capacity(64);
        for t in 0..self.space.mesh.triangles.len() {
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let covered = self.cover.is_covered(t);
            let kappa = if covered { pb.penalty(self.element_size[t]) } else { 0.0 };
            let el = self.space.elements[t];
            let (g, _) = bary_gradients(&v);
            let w_nodes = newton_about.map(|w| (el.map(|a| w[a]), el.map(|a| w[nn + a])));
            pts.clear();
            // Mean-form penalty on cut elements: the rank-one term κ/|B∩T| m mᵀ, m_a = ∫_{B∩T} N_a.
            let mean_form = with_matrix && covered && self.cover.is_cut(t) && pb.cut_penalty == CutPenalty::Mean;
            let mut moments = [0.0; 6];
            let mut covered_area = 0.0;
            let mut q = self.cover.offsets[t];
            self.cover.for_each_point(t, |qp| {
                let x = point(&v, qp.bary);
                let point_penalty = if mean_form { 0.0 } else { kappa * qp.chi };
                if mean_form && qp.chi > 0.0 {
                    let n = p2_values(qp.bary);
                    for a in 0..6 {
                        moments[a] += qp.weight * qp.chi * n[a];
                    }
                    covered_area += qp.weight * qp.chi;
                }
                let mut c = PointCoefficients { mass: mass + point_penalty, mu: pb.viscosity, ..Default::default() };
                if let Some(eta) = &pb.viscosity_field {
                    c.excess = eta(x) - pb.viscosity;
                }
                if let Some(f) = &pb.body_force {
                    c.load = f(x, self.t);
                }
                if history_scale > 0.0 {
                    let h = self.history[q];
                    c.load[0] += history_scale * h[0];
                    c.load[1] += history_scale * h[1];
                }
                if let Some((wx, wy)) = &w_nodes {
                    let n = p2_values(qp.bary);
                    let d = p2_gradients(qp.bary, &g);
                    let w = [(0..6).map(|a| n[a] * wx[a]).sum::<f64>(), (0..6).map(|a| n[a] * wy[a]).sum::<f64>()];
                    let gw = [
                        [(0..6).map(|a| d[a][0] * wx[a]).sum::<f64>(), (0..6).map(|a| d[a][1] * wx[a]).sum::<f64>()],
                        [(0..6).map(|a| d[a][0] * wy[a]).sum::<f64>(), (0..6).map(|a| d[a][1] * wy[a]).sum::<f64>()],
                    ];
                    c.convection = Some(Convection { rho: pb.density, w, grad_w: gw, newton: true });
                    // Newton's right-hand side ρ (w·∇)w.
                    c.load[0] += pb.density * (w[0] * gw[0][0] + w[1] * gw[0][1]);
                    c.load[1] += pb.density * (w[0] * gw[1][0] + w[1] * gw[1][1]);
                }
                pts.push((qp.bary, qp.weight, c));
                q += 1;
            });
            let (mut k, f) = element_system(&v, pts.drain(..), with_matrix);
            if mean_form && covered_area > 0.0 {
                let s = kappa / covered_area;
                for a in 0..6 {
                    for b in 0..6 {
                        k[a][b] += s * moments[a] * moments[b];
                        k[6 + a][6 + b] += s * moments[a] * moments[b];
                    }
                }
            }
            let dofs = self.space.local_dofs(t);
            for r in 0..15 {
                self.rhs[dofs[r]] += f[r];
            }
            if with_matrix {
                let map = &self.pattern.scatter[225 * t..225 * (t + 1)];
                for r in 0..15 {
                    for c in 0..15 {
                        self.values[map[15 * r + c] as usize] += k[r][c];
                    }
                }
            }
        }
    }
}
