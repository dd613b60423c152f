//! The Cahouet–Chabard tables (export.rs) for the device's assembly, where only the covered
//! elements change from step to step: the pressure Laplacian's structure, where each element's
//! 3×3 entries go in it, its particle-free values and the lumped mass are made once per mass
//! factor, and each step adds the covered elements' change (no sort of every element's
//! entries). The device writes ŝ at the rows it patches, so they start at 0 here.

use super::export::{Csr32, SchurPatch};
use super::CpuFluid;
use crate::fem::basis::bary_gradients;

const DROPPED: u32 = u32::MAX;

pub(super) struct LaplacianLayout {
    mass_factor: f64,
    structure: Csr32,
    /// The particle-free values (f64 sums), Dirichlet rows' diagonals included.
    base: Vec<f64>,
    /// Per element, entry (i, j) at 9t + 3i + j: its position, or DROPPED (a Dirichlet row or
    /// column).
    place: Vec<u32>,
    lumped: Vec<f64>,
    /// (position, row) of the outlet vertices' diagonals, where the device writes ŝ.
    outlet_diagonal: Vec<[u32; 2]>,
}

impl CpuFluid {
    /// The layout for `mass_factor` (> 0), made where it is missing or was for another.
    pub(super) fn refresh_laplacian_layout(&mut self, mass_factor: f64) {
        if self.laplacian_layout.as_ref().is_some_and(|l| l.mass_factor == mass_factor) {
            return;
        }
        let nv = 2 * self.space.n_velocity_nodes();
        let np = self.n_dofs() - nv;
        let mu = self.problem.viscosity;
        let base_mass = self.problem.density * mass_factor;
        let pinned = self.problem.pressure_is_pinned().then(|| self.space.p(0) - nv);
        let mut dirichlet = vec![false; np];
        for e in self.space.mesh.boundary.iter().filter(|e| e.role == crate::mesh::Role::Outlet) {
            e.v.iter().for_each(|&vtx| dirichlet[self.space.p(vtx) - nv] = true);
        }
        if let Some(i) = pinned {
            dirichlet[i] = true;
        }
        let nt = self.space.mesh.triangles.len();
        let mut lumped = vec![0.0f64; np];
        // (row, column, entry tag, value); the diagonals of Dirichlet rows are tagged DROPPED.
        let mut entries: Vec<(u32, u32, u32, f64)> = Vec::with_capacity(9 * nt);
        for t in 0..nt {
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let el = self.space.elements[t];
            let (g, area) = bary_gradients(&v);
            for i in 0..3 {
                lumped[el[i]] += area / 3.0 / mu;
                for j in 0..3 {
                    if !dirichlet[el[i]] && !dirichlet[el[j]] {
                        entries.push((el[i] as u32, el[j] as u32, (9 * t + 3 * i + j) as u32, area * (g[i][0] * g[j][0] + g[i][1] * g[j][1]) / base_mass));
                    }
                }
            }
        }
        entries.extend((0..np).filter(|&i| dirichlet[i]).map(|i| (i as u32, i as u32, DROPPED, if Some(i) == pinned { 1.0 } else { 0.0 })));
        entries.sort_by_key(|e| (e.0, e.1, e.2));
        let mut structure = Csr32 { row_ptr: vec![0; np + 1], ..Default::default() };
        let (mut base, mut place) = (Vec::new(), vec![DROPPED; 9 * nt]);
        for (k, e) in entries.iter().enumerate() {
            if k == 0 || (entries[k - 1].0, entries[k - 1].1) != (e.0, e.1) {
                structure.row_ptr[e.0 as usize + 1] += 1;
                structure.col_idx.push(e.1);
                base.push(0.0);
            }
            *base.last_mut().expect("pushed") += e.3;
            if e.2 != DROPPED {
                place[e.2 as usize] = (base.len() - 1) as u32;
            }
        }
        for i in 0..np {
            structure.row_ptr[i + 1] += structure.row_ptr[i];
        }
        let outlet_diagonal = (0..np)
            .filter(|&i| dirichlet[i] && Some(i) != pinned)
            .map(|i| {
                let at = (structure.row_ptr[i]..structure.row_ptr[i + 1]).find(|&e| structure.col_idx[e as usize] == i as u32).expect("Dirichlet rows keep their diagonal");
                [at, i as u32]
            })
            .collect();
        structure.values = vec![0.0; base.len()];
        self.laplacian_layout = Some(Box::new(LaplacianLayout { mass_factor, structure, base, place, lumped, outlet_diagonal }));
    }

    /// cahouet_chabard's tables with ŝ left to the device, from the layout of `mass_factor`
    /// and the covered elements alone.
    pub(super) fn cahouet_chabard_from_layout(&self, mass_factor: f64) -> (Vec<f32>, Option<Csr32>, SchurPatch) {
        let l = self.laplacian_layout.as_ref().filter(|l| l.mass_factor == mass_factor).expect("refreshed for this mass factor");
        let nv = 2 * self.space.n_velocity_nodes();
        let pinned = self.problem.pressure_is_pinned().then(|| self.space.p(0) - nv);
        let base_mass = self.problem.density * mass_factor;
        let mut values = l.base.clone();
        let mut by_particle = vec![false; l.lumped.len()];
        let mut by_obstacle = vec![false; l.lumped.len()];
        for &t in self.cover.covered_elements() {
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let el = self.space.elements[t];
            let (g, area) = bary_gradients(&v);
            let c = self.schur_coefficients(t, area, mass_factor);
            (0..3).for_each(|i| by_particle[el[i]] |= c.particle);
            (0..3).for_each(|i| by_obstacle[el[i]] |= c.obstacle);
            for (i, j) in (0..3).flat_map(|i| (0..3).map(move |j| (i, j))) {
                let at = l.place[9 * t + 3 * i + j];
                if at != DROPPED {
                    let gg = area * (g[i][0] * g[j][0] + g[i][1] * g[j][1]);
                    values[at as usize] += gg / c.mass - gg / base_mass;
                }
            }
        }
        let mut mass_inverse: Vec<f32> = (0..l.lumped.len()).map(|i| if by_particle[i] { f32::INFINITY } else { (1.0 / l.lumped[i]) as f32 }).collect();
        if let Some(i) = pinned {
            mass_inverse[i] = 0.0;
        }
        let outlet: std::collections::HashSet<u32> = l.outlet_diagonal.iter().map(|p| p[1]).collect();
        let obstacle_vertices = super::export::obstacle_vertices(&by_obstacle, &by_particle, |i| Some(i) == pinned || outlet.contains(&(i as u32)));
        let patch = SchurPatch { mass_inverse: (0..l.lumped.len()).filter(|&i| by_particle[i] && Some(i) != pinned).map(|i| [i as u32; 2]).collect(), laplacian_diagonal: l.outlet_diagonal.clone(), obstacle_vertices, ..Default::default() };
        let laplacian = Csr32 { row_ptr: l.structure.row_ptr.clone(), col_idx: l.structure.col_idx.clone(), values: values.iter().map(|v| *v as f32).collect() };
        (mass_inverse, Some(laplacian), patch)
    }
}

#[cfg(test)]
mod tests {
    use crate::cpu::CpuFluid;
    use crate::scene::Scene;

    /// The tables from the layout are the full build's, where the device writes ŝ.
    #[test]
    fn the_layout_gives_the_full_cahouet_chabard_tables() {
        let text = "[mesh]\nkind = \"channel\"\nlength = 0.3\nheight = 0.12\nnx = 30\nny = 12\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.01\n[[particles]]\ncenter = [0.1, 0.05]\nradius = 0.02\ndensity = 2500.0\n[[particles]]\ncenter = [0.285, 0.06]\nradius = 0.012\ndensity = 1500.0\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 2\n";
        let mut f = CpuFluid::new(Scene::from_str(text, std::path::Path::new("t.toml")).unwrap().problem).unwrap();
        let mass_factor = 200.0;
        let np = f.n_dofs() - 2 * f.space.n_velocity_nodes();
        let (m_full, l_full, p_full) = f.cahouet_chabard(mass_factor, &vec![0.0; np]);
        f.refresh_laplacian_layout(mass_factor);
        let (m, l, p) = f.cahouet_chabard_from_layout(mass_factor);
        let (l, l_full) = (l.unwrap(), l_full.unwrap());
        assert_eq!((&l.row_ptr, &l.col_idx), (&l_full.row_ptr, &l_full.col_idx));
        let worst = l.values.iter().zip(&l_full.values).map(|(a, b)| (a - b).abs() / b.abs().max(1e-30)).fold(0.0f32, f32::max);
        assert!(worst < 1e-6, "Laplacian values differ by {worst:e}");
        assert_eq!(p.mass_inverse, p_full.mass_inverse);
        assert_eq!(p.laplacian_diagonal, p_full.laplacian_diagonal);
        assert!(!p.mass_inverse.is_empty() && !p.laplacian_diagonal.is_empty());
        // Unpatched rows: the lumped mass exactly; patched rows are the device's to write.
        let patched: std::collections::HashSet<u32> = p.mass_inverse.iter().map(|e| e[0]).collect();
        assert!((0..np).filter(|i| !patched.contains(&(*i as u32))).all(|i| m[i] == m_full[i]));
    }
}
