//! Backflow stabilization of the do-nothing outlet: where fluid re-enters through the outlet
//! (u^n·n < 0) the natural condition injects kinetic energy and the run blows up; the term
//! β ρ ∫_out (u^n·n)⁻ u·v ds (β = 1, Bazilevs et al. 2009) removes it and vanishes wherever
//! the flow leaves, so scenes without backflow keep their matrix (and factorization).

use super::fluid::CpuFluid;
use crate::mesh::Role;

/// Three-point Gauss rule on [0, 1].
const GAUSS3: [(f64, f64); 3] = [(0.112_701_665_379_258_3, 5.0 / 18.0), (0.5, 8.0 / 18.0), (0.887_298_334_620_741_7, 5.0 / 18.0)];

impl CpuFluid {
    /// Whether u^n flows into the domain anywhere on the outlet.
    pub(super) fn has_outlet_backflow(&self) -> bool {
        if !self.problem.inertia {
            return false;
        }
        self.space.mesh.boundary.iter().enumerate().filter(|(_, e)| e.role == Role::Outlet).any(|(k, _)| GAUSS3.iter().any(|(s, _)| self.outlet_normal_velocity(k, *s) < 0.0))
    }

    /// u^n·n at parameter s of outlet edge k.
    fn outlet_normal_velocity(&self, k: usize, s: f64) -> f64 {
        let nn = self.space.n_velocity_nodes();
        let e = &self.space.mesh.boundary[k];
        let nodes = [e.v[0], self.space.boundary_mid[k], e.v[1]];
        let n = self.space.boundary_normal[k];
        let phi = [(1.0 - s) * (1.0 - 2.0 * s), 4.0 * s * (1.0 - s), s * (2.0 * s - 1.0)];
        (0..3).map(|a| phi[a] * (self.x[nodes[a]] * n[0] + self.x[nn + nodes[a]] * n[1])).sum()
    }

    /// Adds the stabilization to `values` (before boundary rows); true if any backflow was found.
    pub(super) fn add_backflow_stabilization(&mut self) -> bool {
        let nn = self.space.n_velocity_nodes();
        let rho = self.problem.density;
        let mut any = false;
        for (k, e) in self.space.mesh.boundary.iter().enumerate() {
            if e.role != Role::Outlet {
                continue;
            }
            let nodes = [e.v[0], self.space.boundary_mid[k], e.v[1]];
            let (pa, pb) = (self.space.nodes[nodes[0]], self.space.nodes[nodes[2]]);
            let len = ((pb[0] - pa[0]).powi(2) + (pb[1] - pa[1]).powi(2)).sqrt();
            let mut local = [[0.0; 3]; 3];
            for (s, w) in GAUSS3 {
                let phi = [(1.0 - s) * (1.0 - 2.0 * s), 4.0 * s * (1.0 - s), s * (2.0 * s - 1.0)];
                let un = self.outlet_normal_velocity(k, s);
                if un >= 0.0 {
                    continue;
                }
                any = true;
                for a in 0..3 {
                    for b in 0..3 {
                        local[a][b] += w * len * rho * (-un) * phi[a] * phi[b];
                    }
                }
            }
            for comp in 0..2 {
                for a in 0..3 {
                    let row = comp * nn + nodes[a];
                    let cols = &self.pattern.col_idx[self.pattern.row_ptr[row]..self.pattern.row_ptr[row + 1]];
                    for b in 0..3 {
                        if local[a][b] != 0.0 {
                            let pos = self.pattern.row_ptr[row] + cols.binary_search(&(comp * nn + nodes[b])).expect("edge nodes share an element");
                            self.values[pos] += local[a][b];
                        }
                    }
                }
            }
        }
        any
    }
}
