//! The Cahouet–Chabard tables' pressure Laplacian (export.rs): the discrete B D⁻¹ Bᵀ over the
//! free velocity unknowns, D the row-scaled (HRZ) lumped velocity mass weighted as a pressure
//! gradient meets A's mass part on each element (`schur_coefficients`). Unlike the P1 Laplacian
//! with natural boundaries it sees the velocity's Dirichlet rows, so the outlet needs no rows of
//! its own. Exact solves, one V-cycle per application (throwaway probe, ε = 1e-4): the open
//! channel's Uzawa-CG takes 10 / 13 / 17 iterations at 24×8 / 48×16 / 96×32 cells where the P1
//! Laplacian takes 19 / 28 / 37; the penalized cylinder with its Schur blocks 14 / 21 / 35 where
//! it takes 23 / 31 / 47; particle scenes the same (pipe-100: 24 against 23).
//!
//! Its structure (vertices sharing a free velocity node), the fluid's D and the values from it
//! are made once per mass factor; each step D changes on the covered elements' nodes only, and
//! only the rows that meet them are computed again.

use super::export::{Csr32, SchurPatch};
use super::CpuFluid;
use crate::fem::basis::bary_gradients;
use crate::parallel::for_each_shared;

/// Row-scaled lumping of the P2 mass (diagonal scaled to the element's area): a vertex takes
/// 1/19 of it, an edge node 16/57.
const LUMPED_SHARE: [f64; 6] = [1.0 / 19.0, 1.0 / 19.0, 1.0 / 19.0, 16.0 / 57.0, 16.0 / 57.0, 16.0 / 57.0];

pub(super) struct LaplacianLayout {
    mass_factor: f64,
    /// μ⁻¹-weighted lumped P1 pressure mass.
    lumped: Vec<f64>,
    /// The free velocity unknowns (false: Dirichlet rows) the Laplacian was made for.
    dirichlet: Vec<bool>,
    pinned: Option<usize>,
    /// Without particles: the fluid's D per velocity node and B D⁻¹ Bᵀ from it (None without a
    /// mass term).
    fluid_mass: Vec<f64>,
    fluid: Option<Csr32>,
}

/// What the Cahouet–Chabard tables need of the covered elements: D, and which pressure
/// vertices touch a particle's or an obstacle's element.
struct CoveredShare {
    mass: Vec<f64>,
    changed_nodes: Vec<bool>,
    by_particle: Vec<bool>,
    by_obstacle: Vec<bool>,
}

impl CpuFluid {
    /// The layout for `mass_factor`, made where it is missing or was for another mass factor
    /// or other Dirichlet rows. Reads B from the assembled system.
    pub(super) fn refresh_laplacian_layout(&mut self, mass_factor: f64, dirichlet: &[bool]) {
        if self.laplacian_layout.as_ref().is_some_and(|l| l.mass_factor == mass_factor && l.dirichlet == dirichlet) {
            return;
        }
        let nv = 2 * self.space.n_velocity_nodes();
        let np = self.n_dofs() - nv;
        let mu = self.problem.viscosity;
        let base_mass = self.problem.density * mass_factor;
        let mut lumped = vec![0.0f64; np];
        let mut fluid_mass = vec![0.0f64; self.space.n_velocity_nodes()];
        for t in 0..self.space.mesh.triangles.len() {
            let (_, area) = bary_gradients(&self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]));
            let el = self.space.elements[t];
            el[..3].iter().for_each(|&v| lumped[v] += area / 3.0 / mu);
            el.iter().zip(LUMPED_SHARE).for_each(|(&node, share)| fluid_mass[node] += share * area * base_mass);
        }
        let mut layout = LaplacianLayout { mass_factor, lumped, dirichlet: dirichlet.to_vec(), pinned: self.problem.pressure_is_pinned().then(|| self.space.p(0) - nv), fluid_mass, fluid: None };
        if mass_factor > 0.0 {
            let mut fluid = self.laplacian_structure(&layout);
            let rows: Vec<usize> = (0..np).collect();
            self.laplacian_rows(&layout, &layout.fluid_mass, &rows, &mut fluid);
            layout.fluid = Some(fluid);
        }
        self.laplacian_layout = Some(Box::new(layout));
    }

    /// The Cahouet–Chabard tables of the refreshed layout for `mass_factor`: the mass term's
    /// inverse (1/ŝ at particle vertices from `schur_diagonal`, or left to the device: infinite
    /// there), the Laplacian (none without a mass term) and where ŝ goes.
    pub(super) fn cahouet_chabard(&self, mass_factor: f64, schur_diagonal: Option<&[f64]>) -> (Vec<f32>, Option<Csr32>, SchurPatch) {
        let l = self.laplacian_layout.as_ref().filter(|l| l.mass_factor == mass_factor).expect("refreshed for this mass factor");
        let share = self.covered_share(l);
        let np = l.lumped.len();
        let mut mass_inverse: Vec<f32> = (0..np)
            .map(|i| match (share.by_particle[i], schur_diagonal) {
                (true, Some(s)) => (1.0 / s[i]) as f32,
                (true, None) => f32::INFINITY,
                (false, _) => (1.0 / l.lumped[i]) as f32,
            })
            .collect();
        // The pinned vertex's row is p = 0: its Uzawa residual is 0 and must stay so.
        if let Some(i) = l.pinned {
            mass_inverse[i] = 0.0;
        }
        let patch = SchurPatch {
            mass_inverse: (0..np).filter(|&i| share.by_particle[i] && Some(i) != l.pinned).map(|i| [i as u32; 2]).collect(),
            obstacle_vertices: (0..np).filter(|&i| share.by_obstacle[i] && !share.by_particle[i] && Some(i) != l.pinned).map(|i| i as u32).collect(),
            ..Default::default()
        };
        let laplacian = l.fluid.as_ref().map(|fluid| {
            let mut laplacian = fluid.clone();
            let rows = self.rows_meeting(&share.changed_nodes);
            self.laplacian_rows(l, &share.mass, &rows, &mut laplacian);
            laplacian
        });
        (mass_inverse, laplacian, patch)
    }

    /// D on the covered elements' nodes (the fluid's elsewhere) and the vertices' flags.
    fn covered_share(&self, l: &LaplacianLayout) -> CoveredShare {
        let nn = self.space.n_velocity_nodes();
        let base_mass = self.problem.density * l.mass_factor;
        let np = l.lumped.len();
        let mut share = CoveredShare { mass: l.fluid_mass.clone(), changed_nodes: vec![false; nn], by_particle: vec![false; np], by_obstacle: vec![false; np] };
        for &t in self.cover.covered_elements() {
            let (_, area) = bary_gradients(&self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]));
            let el = self.space.elements[t];
            let c = self.schur_coefficients(t, area, l.mass_factor);
            el[..3].iter().for_each(|&v| {
                share.by_particle[v] |= c.particle;
                share.by_obstacle[v] |= c.obstacle;
            });
            if c.mass != base_mass {
                for (&node, s) in el.iter().zip(LUMPED_SHARE) {
                    share.mass[node] += s * area * (c.mass - base_mass);
                    share.changed_nodes[node] = true;
                }
            }
        }
        share
    }

    /// B's entries of pressure row `i` (a velocity column and its value) and the pressure
    /// entries of velocity row `k` (Bᵀ's row), from the assembled system.
    fn b_row(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let nv = 2 * self.space.n_velocity_nodes();
        let (rp, ci) = (&self.pattern.row_ptr, &self.pattern.col_idx);
        (rp[nv + i]..rp[nv + i + 1]).filter(move |&e| ci[e] < nv).map(move |e| (ci[e], self.values[e]))
    }

    fn bt_row(&self, k: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let nv = 2 * self.space.n_velocity_nodes();
        let (rp, ci) = (&self.pattern.row_ptr, &self.pattern.col_idx);
        (rp[k]..rp[k + 1]).filter(move |&e| ci[e] >= nv).map(move |e| (ci[e] - nv, self.values[e]))
    }

    /// The structure of B D⁻¹ Bᵀ: vertices sharing a free velocity unknown, the pinned vertex
    /// alone on its row and in no other.
    fn laplacian_structure(&self, l: &LaplacianLayout) -> Csr32 {
        let np = l.lumped.len();
        let mut m = Csr32 { row_ptr: Vec::with_capacity(np + 1), ..Default::default() };
        m.row_ptr.push(0);
        let mut seen = vec![usize::MAX; np];
        let mut cols = Vec::new();
        for i in 0..np {
            cols.clear();
            cols.push(i);
            seen[i] = i;
            if Some(i) != l.pinned {
                for (k, _) in self.b_row(i).filter(|&(k, _)| !l.dirichlet[k]) {
                    for (j, _) in self.bt_row(k) {
                        if seen[j] != i && Some(j) != l.pinned {
                            seen[j] = i;
                            cols.push(j);
                        }
                    }
                }
            }
            cols.sort_unstable();
            m.col_idx.extend(cols.iter().map(|&j| j as u32));
            m.row_ptr.push(m.col_idx.len() as u32);
        }
        m.values = vec![0.0; m.col_idx.len()];
        m
    }

    /// The pressure rows whose B row meets a node in `changed` (sorted).
    fn rows_meeting(&self, changed: &[bool]) -> Vec<usize> {
        let nn = changed.len();
        let np = self.n_dofs() - 2 * nn;
        let mut meets = vec![false; np];
        for node in (0..nn).filter(|&n| changed[n]) {
            self.bt_row(node).chain(self.bt_row(nn + node)).for_each(|(i, _)| meets[i] = true);
        }
        (0..np).filter(|&i| meets[i]).collect()
    }

    /// Rows `rows` (sorted) of B D⁻¹ Bᵀ for the node masses `mass`, written into `m`'s values:
    /// each row on its own, shared out across threads (the same values on any machine).
    fn laplacian_rows(&self, l: &LaplacianLayout, mass: &[f64], rows: &[usize], m: &mut Csr32) {
        let nn = mass.len();
        let row_ptr = &m.row_ptr;
        let col_idx = &m.col_idx;
        let mut slots: Vec<(usize, &mut [f32])> = Vec::with_capacity(rows.len());
        let mut rest: &mut [f32] = &mut m.values;
        let mut offset = 0usize;
        for &i in rows {
            let (start, end) = (row_ptr[i] as usize, row_ptr[i + 1] as usize);
            let (_, tail) = std::mem::take(&mut rest).split_at_mut(start - offset);
            let (row, tail) = tail.split_at_mut(end - start);
            slots.push((i, row));
            rest = tail;
            offset = end;
        }
        for_each_shared(&mut slots, |_, (i, out)| {
            let i = *i;
            let cols = &col_idx[row_ptr[i] as usize..row_ptr[i + 1] as usize];
            let mut sums = vec![0.0f64; cols.len()];
            if Some(i) == l.pinned {
                sums[0] = 1.0;
            } else {
                for (k, b_ik) in self.b_row(i).filter(|&(k, _)| !l.dirichlet[k]) {
                    let d = mass[k % nn];
                    // (b_ik b_jk) / d: the same rounding for (i, j) and (j, i).
                    for (j, b_jk) in self.bt_row(k).filter(|&(j, _)| Some(j) != l.pinned) {
                        let at = cols.binary_search(&(j as u32)).expect("in the structure");
                        sums[at] += b_ik * b_jk / d;
                    }
                }
            }
            out.iter_mut().zip(&sums).for_each(|(o, s)| *o = *s as f32);
        });
    }
}

#[cfg(test)]
mod tests {
    use crate::cpu::CpuFluid;
    use crate::scene::Scene;

    /// The layout's Laplacian, with a particle, an obstacle and an outlet, is B D⁻¹ Bᵀ summed
    /// directly from the exported B (its pressure rows on both sides), and symmetric.
    #[test]
    fn the_layout_gives_b_d_inverse_bt() {
        let text = "[mesh]\nkind = \"channel\"\nlength = 0.3\nheight = 0.12\nnx = 30\nny = 12\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.01\n[[obstacles]]\ncenter = [0.2, 0.06]\nradius = 0.02\n[[particles]]\ncenter = [0.1, 0.05]\nradius = 0.02\ndensity = 2500.0\n[[particles]]\ncenter = [0.285, 0.06]\nradius = 0.012\ndensity = 1500.0\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 2\n";
        let mut f = CpuFluid::new(Scene::from_str(text, std::path::Path::new("t.toml")).unwrap().problem).unwrap();
        let ops = f.step_operators(1).unwrap();
        let l = ops.pressure_laplacian.as_ref().unwrap();
        let layout = f.laplacian_layout.as_ref().unwrap();
        let share = f.covered_share(layout);
        let nn = f.space.n_velocity_nodes();
        let np = ops.n_pressure;
        assert!(share.changed_nodes.iter().any(|&c| c), "the covered elements change D");
        // Columns of B: (pressure row, value) per free velocity unknown.
        let mut columns: Vec<Vec<(usize, f64)>> = vec![Vec::new(); 2 * nn];
        for i in 0..np {
            for e in ops.b.row_ptr[i] as usize..ops.b.row_ptr[i + 1] as usize {
                let k = ops.b.col_idx[e] as usize;
                if !layout.dirichlet[k] {
                    columns[k].push((i, ops.b.values[e] as f64));
                }
            }
        }
        let mut dense = vec![0.0f64; np * np];
        for (k, col) in columns.iter().enumerate() {
            for &(i, bi) in col {
                for &(j, bj) in col {
                    dense[i * np + j] += bi * bj / share.mass[k % nn];
                }
            }
        }
        let mut worst = 0.0f64;
        let scale = dense.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for i in 0..np {
            for e in l.row_ptr[i] as usize..l.row_ptr[i + 1] as usize {
                let j = l.col_idx[e] as usize;
                worst = worst.max((l.values[e] as f64 - dense[i * np + j]).abs() / scale);
                dense[i * np + j] = 0.0;
            }
        }
        assert!(worst < 1e-6, "entries differ by {worst:e} of the largest");
        assert!(dense.iter().all(|v| v.abs() <= 1e-12 * scale), "every nonzero of B D⁻¹ Bᵀ is in the structure");
        let entry = |i: usize, j: usize| (l.row_ptr[i] as usize..l.row_ptr[i + 1] as usize).find(|&e| l.col_idx[e] as usize == j).map(|e| l.values[e]);
        assert!((0..np).all(|i| (l.row_ptr[i] as usize..l.row_ptr[i + 1] as usize).all(|e| entry(l.col_idx[e] as usize, i).is_some_and(|v| (v - l.values[e]).abs() <= 1e-6 * scale as f32))), "symmetric");
        assert!((0..np).all(|i| entry(i, i).is_some_and(|d| d > 0.0)), "positive diagonal");
    }
}
