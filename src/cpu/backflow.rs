//! Backflow stabilization of the do-nothing outlet: where fluid re-enters through the outlet
//! (u^n·n < 0) the natural condition injects kinetic energy and the run blows up; the term
//! β ρ ∫_out (u^n·n)⁻ u·v ds (β = 1, Bazilevs et al. 2009) removes it and vanishes wherever
//! the flow leaves, so scenes without backflow keep their matrix (and factorization).

use super::export::Csr32;
use super::fluid::CpuFluid;
use crate::mesh::Role;
use std::collections::BTreeMap;

/// Three-point Gauss rule on [0, 1].
const GAUSS3: [(f64, f64); 3] = [(0.112_701_665_379_258_3, 5.0 / 18.0), (0.5, 8.0 / 18.0), (0.887_298_334_620_741_7, 5.0 / 18.0)];

/// The quadratic basis of an edge's three P2 nodes (start, middle, end) at parameter s.
fn edge_basis(s: f64) -> [f64; 3] {
    [(1.0 - s) * (1.0 - 2.0 * s), 4.0 * s * (1.0 - s), s * (2.0 * s - 1.0)]
}

impl CpuFluid {
    /// Boundary edge k's three P2 nodes and its length.
    fn edge_nodes(&self, k: usize) -> ([usize; 3], f64) {
        let e = &self.space.mesh.boundary[k];
        let nodes = [e.v[0], self.space.boundary_mid[k], e.v[1]];
        let (pa, pb) = (self.space.nodes[nodes[0]], self.space.nodes[nodes[2]]);
        (nodes, ((pb[0] - pa[0]).powi(2) + (pb[1] - pa[1]).powi(2)).sqrt())
    }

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
        let (nodes, _) = self.edge_nodes(k);
        let n = self.space.boundary_normal[k];
        let phi = edge_basis(s);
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
            let (nodes, len) = self.edge_nodes(k);
            let mut local = [[0.0; 3]; 3];
            for (s, w) in GAUSS3 {
                let phi = edge_basis(s);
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

    /// The term as the GPU evaluates it each step from u^n: for the exported A (boundary rows
    /// applied) and the whole system K, the nonzeros the term touches, each a sum over the
    /// outlet's Gauss points of coef · (u^n·n)⁻. None where the CPU never adds the term.
    pub fn backflow_table(&self, a: &Csr32, system: &Csr32, dirichlet: &[bool]) -> Option<BackflowTable> {
        if !self.problem.inertia || matches!(self.problem.mode, crate::problem::TimeMode::SteadyNewton { .. }) {
            return None;
        }
        let nn = self.space.n_velocity_nodes();
        let rho = self.problem.density;
        let mut points = Vec::new();
        let mut terms: BTreeMap<(usize, usize), Vec<(u32, f32)>> = BTreeMap::new();
        for (k, _) in self.space.mesh.boundary.iter().enumerate().filter(|(_, e)| e.role == Role::Outlet) {
            let (nodes, len) = self.edge_nodes(k);
            let n = self.space.boundary_normal[k];
            for (s, w) in GAUSS3 {
                let phi = edge_basis(s);
                let id = points.len() as u32;
                points.push(BackflowPoint {
                    nodes: [nodes[0] as u32, nodes[1] as u32, nodes[2] as u32, 0],
                    phi: [phi[0] as f32, phi[1] as f32, phi[2] as f32, 0.0],
                    normal: [n[0] as f32, n[1] as f32, 0.0, 0.0],
                });
                for comp in 0..2 {
                    for a in 0..3 {
                        for b in 0..3 {
                            let (row, col) = (comp * nn + nodes[a], comp * nn + nodes[b]);
                            if !dirichlet[row] {
                                terms.entry((row, col)).or_default().push((id, (w * len * rho * phi[a] * phi[b]) as f32));
                            }
                        }
                    }
                }
            }
        }
        let position = |m: &Csr32, row: usize, col: usize| -> Option<u32> {
            let (lo, hi) = (m.row_ptr[row] as usize, m.row_ptr[row + 1] as usize);
            m.col_idx[lo..hi].binary_search(&(col as u32)).ok().map(|i| (lo + i) as u32)
        };
        let mut t = BackflowTable { points, term_ptr: vec![0], ..Default::default() };
        for ((row, col), list) in terms {
            // A zero in A (a Dirichlet column eliminated) stays zero in the CPU's matrix too.
            let (Some(ia), Some(is)) = (position(a, row, col), position(system, row, col)) else { continue };
            t.a_index.push(ia);
            t.system_index.push(is);
            for (p, c) in list {
                t.term_point.push(p);
                t.term_coef.push(c);
            }
            t.term_ptr.push(t.term_point.len() as u32);
        }
        Some(t)
    }
}

/// An outlet Gauss point: its edge's three P2 nodes, their basis values there, the normal.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BackflowPoint {
    pub nodes: [u32; 4],
    pub phi: [f32; 4],
    pub normal: [f32; 4],
}

/// Backflow stabilization as a table: entry e adds Σ_{t in term_ptr[e]..term_ptr[e+1]}
/// term_coef[t] · (u^n·n)⁻ at point term_point[t] to A's value a_index[e] and K's value
/// system_index[e].
#[derive(Clone, Debug, Default)]
pub struct BackflowTable {
    pub points: Vec<BackflowPoint>,
    pub a_index: Vec<u32>,
    pub system_index: Vec<u32>,
    pub term_ptr: Vec<u32>,
    pub term_point: Vec<u32>,
    pub term_coef: Vec<f32>,
}
