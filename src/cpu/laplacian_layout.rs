//! The Cahouet–Chabard tables' pressure Laplacian (export.rs): the discrete B D⁻¹ Bᵀ over the
//! free velocity unknowns, D the row-scaled (HRZ) lumped velocity mass weighted as a pressure
//! gradient meets A's mass part on each element (`schur_coefficients`). Unlike the P1 Laplacian
//! with natural boundaries it sees the velocity's Dirichlet rows, so the outlet needs no rows of
//! its own. Exact solves, one V-cycle per application (throwaway probe, ε = 1e-4): the open
//! channel's Uzawa-CG takes 10 / 13 / 17 iterations at 24×8 / 48×16 / 96×32 cells where the P1
//! Laplacian takes 19 / 28 / 37; the penalized cylinder with its Schur blocks 14 / 21 / 35 where
//! it takes 23 / 31 / 47; particle scenes the same (pipe-100: 24 against 23).
//!
//! Its structure (vertices sharing a free velocity node), the particle-free D (fluid and
//! obstacles) and the values from it are made once per mass factor; the device's multigrid
//! hierarchy is built from those values, not from the first step's (on the 20 settling disks
//! the GPU step took 17 Uzawa and 200 PCG iterations where a hierarchy from the first step's
//! Laplacian took 22 and 260). Each export computes D again on the covered elements and
//! recomputes, whole, only the rows that meet a node whose D differs from the last export's,
//! into the last export's table where nothing else holds it (so a row's values never depend on
//! the history).
//!
//! Where the device assembles the particles' share it can make the Laplacian itself
//! (gpu::laplacian): the export then sends the structure, the particle-free D and the pinned
//! vertex (`LaplacianOnDevice`) and computes no rows.

use super::export::{Csr32, SchurPatch};
use super::CpuFluid;
use crate::fem::basis::bary_gradients;
use crate::parallel::for_each_shared;
use std::sync::{Arc, Mutex};

/// Row-scaled lumping of the P2 mass (diagonal scaled to the element's area): a vertex takes
/// 1/19 of it, an edge node 16/57.
const LUMPED_SHARE: [f64; 6] = [1.0 / 19.0, 1.0 / 19.0, 1.0 / 19.0, 16.0 / 57.0, 16.0 / 57.0, 16.0 / 57.0];

pub(super) struct LaplacianLayout {
    mass_factor: f64,
    /// μ⁻¹-weighted lumped P1 pressure mass.
    lumped: Vec<f64>,
    /// The free velocity unknowns (false: Dirichlet rows) the Laplacian was made for.
    dirichlet: Vec<bool>,
    /// Where each velocity row's pressure columns (Bᵀ's row) begin in the system's pattern.
    bt_start: Vec<usize>,
    pinned: Option<usize>,
    /// The fluid's D per velocity node (ρ c/Δt on every element).
    fluid_mass: Vec<f64>,
    /// The last export's D and Laplacian.
    last: Mutex<Option<(Vec<f64>, Arc<Csr32>)>>,
    /// D of the fluid and the obstacles, without the particles (what the device adds them to),
    /// and B D⁻¹ Bᵀ from it (the multigrid hierarchy's matrix: where the particles were at the
    /// first step does not shape it).
    particle_free_mass: Arc<Vec<f64>>,
    particle_free: Option<Arc<Csr32>>,
    longest_row: usize,
}

/// The longest Laplacian row the device makes (laplacian.wgsl's ROW_MAX): longer rows stay
/// on the host.
pub const DEVICE_ROW_MAX: usize = 64;

/// What the device needs to make B D⁻¹ Bᵀ from its own cover: D without the particles per
/// velocity node, and the pinned pressure vertex.
#[derive(Clone, Debug)]
pub struct LaplacianOnDevice {
    pub particle_free_mass: Arc<Vec<f64>>,
    pub pinned: Option<usize>,
}

/// The export's Cahouet–Chabard tables (cahouet_chabard).
pub(super) struct CahouetChabard {
    pub mass_inverse: Vec<f32>,
    pub laplacian: Option<Arc<Csr32>>,
    pub particle_free: Option<Arc<Csr32>>,
    pub patch: SchurPatch,
    pub on_device: Option<LaplacianOnDevice>,
}

/// A covered element as the Cahouet–Chabard tables see it: its index, area and coefficients.
type CoveredElement = (usize, f64, super::export::SchurCoefficients);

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
        let (rp, ci) = (&self.pattern.row_ptr, &self.pattern.col_idx);
        let bt_start = (0..nv).map(|k| rp[k] + ci[rp[k]..rp[k + 1]].partition_point(|&c| c < nv)).collect();
        let pinned = self.problem.pressure_is_pinned().then(|| self.space.p(0) - nv);
        let mut layout = LaplacianLayout {
            mass_factor,
            lumped,
            dirichlet: dirichlet.to_vec(),
            bt_start,
            pinned,
            fluid_mass,
            last: Mutex::new(None),
            particle_free_mass: Arc::default(),
            particle_free: None,
            longest_row: 0,
        };
        if mass_factor > 0.0 {
            let mut fluid = self.laplacian_structure(&layout);
            let rows: Vec<usize> = (0..np).collect();
            self.laplacian_rows(&layout, &layout.fluid_mass, &rows, &mut fluid);
            layout.longest_row = fluid.row_ptr.windows(2).map(|w| (w[1] - w[0]) as usize).max().unwrap_or(0);
            let fluid = Arc::new(fluid);
            let particle_free_mass = self.node_mass(&layout, &self.covered_coefficients(&layout, false));
            layout.particle_free = Some(match particle_free_mass == layout.fluid_mass {
                true => fluid.clone(),
                false => {
                    let mut particle_free = (*fluid).clone();
                    self.laplacian_rows(&layout, &particle_free_mass, &rows, &mut particle_free);
                    Arc::new(particle_free)
                }
            });
            layout.particle_free_mass = Arc::new(particle_free_mass);
        }
        self.laplacian_layout = Some(Box::new(layout));
    }

    /// The Cahouet–Chabard tables of the refreshed layout for `mass_factor`: the mass term's
    /// inverse (1/ŝ at particle vertices from `schur_diagonal`, or left to the device: infinite
    /// there), the Laplacian (none without a mass term) and the particle-free one, where ŝ
    /// goes, and, where `device_rows` asks for it and the rows fit, what the device makes the
    /// Laplacian's values from (the Laplacian is then the particle-free one, for its structure).
    /// With `device_vertices` the device marks the particle vertices (the patch lists none) and
    /// the host's cover is not read: the device must then make the Laplacian.
    pub(super) fn cahouet_chabard(&self, mass_factor: f64, schur_diagonal: Option<&[f64]>, device_rows: bool, device_vertices: bool) -> anyhow::Result<CahouetChabard> {
        let l = self.laplacian_layout.as_ref().filter(|l| l.mass_factor == mass_factor).expect("refreshed for this mass factor");
        let fits_device = l.particle_free.is_some() && l.longest_row <= DEVICE_ROW_MAX;
        if device_vertices && !(device_rows && fits_device) {
            anyhow::bail!("the device marks the particle vertices only where it makes the Laplacian (its longest row is {}, the device's {DEVICE_ROW_MAX})", l.longest_row);
        }
        let covered = match device_vertices {
            true => Vec::new(),
            false => self.covered_coefficients(l, true),
        };
        let (by_particle, by_obstacle) = self.vertex_flags(l, &covered);
        let np = l.lumped.len();
        let mut mass_inverse: Vec<f32> = (0..np)
            .map(|i| match (by_particle[i], schur_diagonal) {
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
            mass_inverse: (0..np).filter(|&i| by_particle[i] && Some(i) != l.pinned).map(|i| [i as u32; 2]).collect(),
            obstacle_vertices: (0..np).filter(|&i| by_obstacle[i] && !by_particle[i] && Some(i) != l.pinned).map(|i| i as u32).collect(),
            pinned: l.pinned.map(|i| i as u32),
            ..Default::default()
        };
        let on_device = (device_rows && fits_device).then(|| LaplacianOnDevice { particle_free_mass: l.particle_free_mass.clone(), pinned: l.pinned });
        if on_device.is_some() {
            return Ok(CahouetChabard { mass_inverse, laplacian: l.particle_free.clone(), particle_free: l.particle_free.clone(), patch, on_device });
        }
        // D only where the host makes the rows.
        let laplacian = l.particle_free.as_ref().map(|particle_free| {
            let mass = self.node_mass(l, &covered);
            let mut last = l.last.lock().expect("no export panicked holding the last tables");
            let (last_mass, mut laplacian) = last.take().unwrap_or_else(|| ((*l.particle_free_mass).clone(), particle_free.clone()));
            let changed: Vec<bool> = mass.iter().zip(&last_mass).map(|(a, b)| a != b).collect();
            let rows = self.rows_meeting(l, &changed);
            self.laplacian_rows(l, &mass, &rows, Arc::make_mut(&mut laplacian));
            *last = Some((mass, laplacian.clone()));
            laplacian
        });
        Ok(CahouetChabard { mass_inverse, laplacian, particle_free: l.particle_free.clone(), patch, on_device: None })
    }

    /// Whether the last layout's Laplacian has rows the device can make (None before the first
    /// layout): the structure, and so its longest row, does not depend on the mass factor.
    pub fn laplacian_fits_device(&self) -> Option<bool> {
        self.laplacian_layout.as_ref().map(|l| l.particle_free.is_some() && l.longest_row <= DEVICE_ROW_MAX)
    }

    /// Nonzeros of the last layout's Laplacian (None without one).
    pub fn laplacian_structure_nonzeros(&self) -> Option<usize> {
        self.laplacian_layout.as_ref()?.particle_free.as_ref().map(|l| l.col_idx.len())
    }

    /// The covered elements' coefficients (the particles' share only with `particles`),
    /// computed across threads, in element order.
    fn covered_coefficients(&self, l: &LaplacianLayout, particles: bool) -> Vec<CoveredElement> {
        let covered = self.cover.covered_elements();
        let mut coefficients: Vec<Option<CoveredElement>> = (0..covered.len()).map(|_| None).collect();
        for_each_shared(&mut coefficients, |n, slot| {
            let t = covered[n];
            let (_, area) = bary_gradients(&self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]));
            *slot = Some((t, area, self.schur_coefficients(t, area, l.mass_factor, particles)));
        });
        coefficients.into_iter().flatten().collect()
    }

    /// Which pressure vertices touch a particle's or an obstacle's element.
    fn vertex_flags(&self, l: &LaplacianLayout, covered: &[CoveredElement]) -> (Vec<bool>, Vec<bool>) {
        let np = l.lumped.len();
        let (mut by_particle, mut by_obstacle) = (vec![false; np], vec![false; np]);
        for (t, _, c) in covered {
            for &v in &self.space.elements[*t][..3] {
                by_particle[v] |= c.particle;
                by_obstacle[v] |= c.obstacle;
            }
        }
        (by_particle, by_obstacle)
    }

    /// D: the fluid's, with each covered element's coefficient added on its nodes in element
    /// order.
    fn node_mass(&self, l: &LaplacianLayout, covered: &[CoveredElement]) -> Vec<f64> {
        let base_mass = self.problem.density * l.mass_factor;
        let mut mass = l.fluid_mass.clone();
        for (t, area, c) in covered.iter().filter(|(_, _, c)| c.mass != base_mass) {
            for (&node, s) in self.space.elements[*t].iter().zip(LUMPED_SHARE) {
                mass[node] += s * area * (c.mass - base_mass);
            }
        }
        mass
    }

    /// B's entries of pressure row `i` (a velocity column and its value) and the pressure
    /// entries of velocity row `k` (Bᵀ's row), from the assembled system: a row's columns are
    /// sorted, velocity before pressure (fem::pattern).
    fn b_row(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let nv = 2 * self.space.n_velocity_nodes();
        let (start, end) = (self.pattern.row_ptr[nv + i], self.pattern.row_ptr[nv + i + 1]);
        let split = start + self.pattern.col_idx[start..end].partition_point(|&c| c < nv);
        (start..split).map(move |e| (self.pattern.col_idx[e], self.values[e]))
    }

    fn bt_row<'a>(&'a self, l: &'a LaplacianLayout, k: usize) -> impl Iterator<Item = (usize, f64)> + 'a {
        let nv = l.dirichlet.len();
        (l.bt_start[k]..self.pattern.row_ptr[k + 1]).map(move |e| (self.pattern.col_idx[e] - nv, self.values[e]))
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
                    for (j, _) in self.bt_row(l, k) {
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

    /// The pressure rows whose B row meets a node in `changed` (sorted), each row tested on
    /// its own across threads.
    fn rows_meeting(&self, l: &LaplacianLayout, changed: &[bool]) -> Vec<usize> {
        let nn = changed.len();
        let mut meets = vec![false; l.lumped.len()];
        for_each_shared(&mut meets, |i, meets| *meets = self.b_row(i).any(|(k, _)| changed[node_of(k, nn)]));
        meets.iter().enumerate().filter(|(_, &m)| m).map(|(i, _)| i).collect()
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
        let np = row_ptr.len() - 1;
        for_each_shared(&mut slots, |_, (i, out)| {
            let i = *i;
            let cols = &col_idx[row_ptr[i] as usize..row_ptr[i + 1] as usize];
            if Some(i) == l.pinned {
                out[0] = 1.0;
                return;
            }
            // Sums by column in a dense row of this thread's, read out and cleared at the
            // structure's columns (no search per product).
            DENSE_ROW.with_borrow_mut(|sums| {
                sums.resize(np, 0.0);
                for (k, b_ik) in self.b_row(i).filter(|&(k, _)| !l.dirichlet[k]) {
                    let inverse_mass = 1.0 / mass[node_of(k, nn)];
                    // (b_ik b_jk) (1/d): the same rounding for (i, j) and (j, i).
                    for (j, b_jk) in self.bt_row(l, k).filter(|&(j, _)| Some(j) != l.pinned) {
                        sums[j] += b_ik * b_jk * inverse_mass;
                    }
                }
                for (o, &j) in out.iter_mut().zip(cols) {
                    *o = std::mem::take(&mut sums[j as usize]) as f32;
                }
            });
        });
    }
}

/// The velocity node of unknown `k` (x components first, then y, `nodes` each).
fn node_of(k: usize, nodes: usize) -> usize {
    if k < nodes {
        k
    } else {
        k - nodes
    }
}

thread_local! {
    static DENSE_ROW: std::cell::RefCell<Vec<f64>> = const { std::cell::RefCell::new(Vec::new()) };
}

#[cfg(test)]
mod tests {
    use crate::cpu::CpuFluid;
    use crate::scene::Scene;

    const SCENE: &str = "[mesh]\nkind = \"channel\"\nlength = 0.3\nheight = 0.12\nnx = 30\nny = 12\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.01\n[[obstacles]]\ncenter = [0.2, 0.06]\nradius = 0.02\n[[particles]]\ncenter = [0.1, 0.05]\nradius = 0.02\ndensity = 2500.0\n[[particles]]\ncenter = [0.285, 0.06]\nradius = 0.012\ndensity = 1500.0\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 2\n";

    fn fluid() -> CpuFluid {
        CpuFluid::new(Scene::from_str(SCENE, std::path::Path::new("t.toml")).unwrap().problem).unwrap()
    }

    /// The layout's Laplacian, with a particle, an obstacle and an outlet, is B D⁻¹ Bᵀ summed
    /// directly from the exported B (its pressure rows on both sides), and symmetric.
    #[test]
    fn the_layout_gives_b_d_inverse_bt() {
        let mut f = fluid();
        let ops = f.step_operators(1).unwrap();
        let l = ops.pressure_laplacian.as_ref().unwrap();
        let layout = f.laplacian_layout.as_ref().unwrap();
        let mass = f.node_mass(layout, &f.covered_coefficients(layout, true));
        let nn = f.space.n_velocity_nodes();
        let np = ops.n_pressure;
        assert!(mass != layout.fluid_mass, "the covered elements change D");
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
                    dense[i * np + j] += bi * bj / mass[k % nn];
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
        assert!(
            (0..np).all(|i| (l.row_ptr[i] as usize..l.row_ptr[i + 1] as usize).all(|e| entry(l.col_idx[e] as usize, i).is_some_and(|v| (v - l.values[e]).abs() <= 1e-6 * scale as f32))),
            "symmetric"
        );
        assert!((0..np).all(|i| entry(i, i).is_some_and(|d| d > 0.0)), "positive diagonal");
    }

    /// An export after the particles moved, which recomputes only the rows whose D changed, gives
    /// the same table as a first export there.
    #[test]
    fn the_tables_do_not_depend_on_the_last_export() {
        let mut moved = fluid();
        moved.step_operators(1).unwrap();
        let shift = |f: &mut CpuFluid| f.particles.iter_mut().for_each(|p| p.x[0] += 0.0037);
        shift(&mut moved);
        moved.cover_particles();
        let again = moved.step_operators(1).unwrap().pressure_laplacian.unwrap();
        let mut fresh = fluid();
        shift(&mut fresh);
        fresh.cover_particles();
        let first = fresh.step_operators(1).unwrap().pressure_laplacian.unwrap();
        assert_eq!(again.values, first.values);
        let unmoved = fluid().step_operators(1).unwrap().pressure_laplacian.unwrap();
        assert_ne!(again.values, unmoved.values, "the move changed the table");
    }
}
