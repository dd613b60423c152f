//! The step's operators as the GPU backend uses them, built from this backend's own assembly:
//! the blocks A, Bᵀ, B of the saddle point with boundary rows applied, the history-to-load
//! operator H (so the GPU's right-hand side is H · history + f₀ + s(t) · lift), the trace
//! points of the characteristics, and the variable-coefficient Cahouet–Chabard tables.

use super::blocks::{Block, PenalizedBlock};
use super::penalized::PenalizedElements;
use super::CpuFluid;
use crate::fem::basis::{p2_values, point};
use crate::problem::{CutPenalty, Inlet};
use anyhow::{bail, Context, Result};
use std::sync::Arc;

/// A CSR matrix in f32 with u32 indices.
#[derive(Clone, Debug, Default)]
pub struct Csr32 {
    pub row_ptr: Vec<u32>,
    pub col_idx: Vec<u32>,
    pub values: Vec<f32>,
}

impl Csr32 {
    /// Rows `rows` and columns `cols` of a CSR matrix, columns renumbered from `cols.start`.
    fn block(row_ptr: &[usize], col_idx: &[usize], values: &[f64], rows: std::ops::Range<usize>, cols: std::ops::Range<usize>) -> Csr32 {
        let mut m = Csr32 { row_ptr: vec![0], ..Default::default() };
        for i in rows {
            for k in row_ptr[i]..row_ptr[i + 1] {
                let j = col_idx[k];
                if cols.contains(&j) && values[k] != 0.0 {
                    m.col_idx.push((j - cols.start) as u32);
                    m.values.push(values[k] as f32);
                }
            }
            m.row_ptr.push(m.col_idx.len() as u32);
        }
        m
    }

    /// The whole system (its nonzeros again in f64) and its blocks A, Bᵀ, B (`nv` velocity
    /// rows and columns first), in one pass over the rows. With `keep`, the velocity rows not
    /// in it keep their zero velocity entries too: a fixed structure the device assembles into.
    fn split(row_ptr: &[usize], col_idx: &[usize], values: &[f64], nv: usize, keep: Option<&[bool]>) -> (Csr32, Vec<f64>, Csr32, Csr32, Csr32) {
        let n = row_ptr.len() - 1;
        let nnz = row_ptr[n];
        let empty = |rows: usize, entries: usize| Csr32 { row_ptr: Vec::with_capacity(rows + 1), col_idx: Vec::with_capacity(entries), values: Vec::with_capacity(entries) };
        let (mut system, mut a, mut bt, mut b) = (empty(n, nnz), empty(nv, row_ptr[nv]), empty(nv, row_ptr[nv] / 4), empty(n - nv, nnz - row_ptr[nv]));
        let mut wide = Vec::with_capacity(nnz);
        for m in [&mut system, &mut a, &mut bt, &mut b] {
            m.row_ptr.push(0);
        }
        for i in 0..n {
            let structural = keep.is_some_and(|dirichlet| i < nv && !dirichlet[i]);
            for k in row_ptr[i]..row_ptr[i + 1] {
                let (j, v) = (col_idx[k], values[k]);
                if v == 0.0 && !(structural && j < nv) {
                    continue;
                }
                system.col_idx.push(j as u32);
                system.values.push(v as f32);
                wide.push(v);
                let (block, col) = match (i < nv, j < nv) {
                    (true, true) => (&mut a, j),
                    (true, false) => (&mut bt, j - nv),
                    (false, true) => (&mut b, j),
                    (false, false) => continue,
                };
                block.col_idx.push(col as u32);
                block.values.push(v as f32);
            }
            system.row_ptr.push(system.col_idx.len() as u32);
            let ends: &mut [&mut Csr32] = if i < nv { &mut [&mut a, &mut bt] } else { &mut [&mut b] };
            ends.iter_mut().for_each(|m| m.row_ptr.push(m.col_idx.len() as u32));
        }
        (system, wide, a, bt, b)
    }

    /// From triplets pushed in increasing column order with no (row, column) twice: a stable
    /// counting sort by row, in linear time (the history load has tens of millions at scale).
    fn from_column_ordered(n_rows: usize, t: &[(u32, u32, f64)]) -> Csr32 {
        let mut row_ptr = vec![0u32; n_rows + 1];
        for e in t {
            row_ptr[e.0 as usize + 1] += 1;
        }
        for i in 0..n_rows {
            row_ptr[i + 1] += row_ptr[i];
        }
        let mut fill = row_ptr[..n_rows].to_vec();
        let (mut col_idx, mut values) = (vec![0u32; t.len()], vec![0.0f32; t.len()]);
        for &(r, c, v) in t {
            let at = &mut fill[r as usize];
            col_idx[*at as usize] = c;
            values[*at as usize] = v as f32;
            *at += 1;
        }
        Csr32 { row_ptr, col_idx, values }
    }

    pub fn n_rows(&self) -> usize {
        self.row_ptr.len() - 1
    }

    /// 1 / diagonal (1 where a row has no diagonal entry).
    pub fn inverse_diagonal(&self) -> Vec<f32> {
        (0..self.n_rows()).map(|i| (self.row_ptr[i]..self.row_ptr[i + 1]).find(|&k| self.col_idx[k as usize] as usize == i).map_or(1.0, |k| 1.0 / self.values[k as usize])).collect()
    }
}

/// Everything the GPU step needs for one mass factor (BDF coefficient / Δt).
/// The particle-free system and its blocks, split once per mass factor for the device's
/// assembly (shared with each step's export, not copied).
#[derive(Clone)]
pub(super) struct ParticleFreeSplit {
    mass_factor: f64,
    system: Arc<Csr32>,
    system_f64: Arc<Vec<f64>>,
    a: Arc<Csr32>,
    bt: Arc<Csr32>,
    b: Arc<Csr32>,
    /// Where the device loads the history, the right-hand side is particle-free too: kept with
    /// the split (pipe-10k: a few passes over 12.7M unknowns per table step not made again).
    loads: Option<ParticleFreeLoads>,
}

/// The export's right-hand sides and Dirichlet rows where they do not depend on the particles.
#[derive(Clone)]
struct ParticleFreeLoads {
    dirichlet: Vec<bool>,
    rhs_fixed: Arc<Vec<f32>>,
    inflow_lift: Arc<Vec<f32>>,
}

pub struct StepOperators {
    pub mass_factor: f64,
    /// The whole system with boundary rows, its nonzeros again in f64 (for the f64 residual of
    /// the iterative refinement), and its blocks.
    pub system: Arc<Csr32>,
    pub system_f64: Arc<Vec<f64>>,
    pub a: Arc<Csr32>,
    pub bt: Arc<Csr32>,
    pub b: Arc<Csr32>,
    /// Velocity rows × (2 × trace points): the load of the history values.
    pub history_load: Csr32,
    /// Right-hand side without history and with zero inflow, and the lift of the inflow at full
    /// strength (inflow ramp factor 1): rhs = H h + f₀ + s(t) lift. With the device's assembly
    /// the lift lacks the particles' share, which the device adds (penalized_gather).
    pub rhs_fixed: Arc<Vec<f32>>,
    pub inflow_lift: Arc<Vec<f32>>,
    /// Where the characteristics start: non-cut elements' quadrature points, cut elements' six
    /// P2 nodes (whose history the CPU interpolates there too).
    pub trace_points: Vec<[f32; 2]>,
    /// Cahouet–Chabard: μ / (lumped P1 mass), 1/ŝ at vertices of particle-covered elements (ŝ: the
    /// block-Jacobi estimate of the Schur diagonal; where the device factorizes the blocks it
    /// writes ŝ there), and the discrete Laplacian B D⁻¹ Bᵀ, D the lumped velocity mass weighted
    /// by ρ̃ c/Δt + κ χ_obstacle (on cut elements of the mean form, by `mean_form_weight`;
    /// laplacian_layout.rs).
    pub pressure_mass_inverse: Vec<f32>,
    pub pressure_laplacian: Option<Arc<Csr32>>,
    /// Where the device makes the Laplacian's values (`device_laplacian`): what it makes them
    /// from; `pressure_laplacian` is then particle-free, for its structure.
    pub laplacian_on_device: Option<super::laplacian_layout::LaplacianOnDevice>,
    /// The Laplacian without the particles (fluid and obstacles), which the multigrid
    /// hierarchy is built from.
    pub particle_free_laplacian: Option<Arc<Csr32>>,
    /// Block-Jacobi blocks of A, one per connected cluster of penalized elements (split into
    /// chunks of at most MAX_BLOCK unknowns); without inverses where the device factorizes.
    pub blocks: Vec<Block>,
    /// Where the device writes its ŝ into the Cahouet–Chabard tables (with `device_blocks`).
    pub schur_patch: Option<SchurPatch>,
    /// With `host_schur_blocks` (and the host's inverses): the Schur blocks over the particle
    /// and obstacle vertices, pressure indices with their f32 inverses, and how many groups
    /// were left to the diagonal ŝ because their estimate was not positive definite.
    pub pressure_blocks: Vec<Block>,
    pub pressure_blocks_not_definite: usize,
    /// With the device's assembly: `system` and `a` are particle-free (velocity rows keep their
    /// zeros, so the structure is fixed) and the particles' share comes as their parts.
    pub penalized: Option<PenalizedElements>,
    /// With the device's assembly of a transient step without a body force: the device places
    /// the trace points and loads the history and the buoyancy (history.wgsl); `history_load`
    /// and `trace_points` are empty and `rhs_fixed` has no load.
    pub history_on_device: bool,
    /// The outlet's backflow stabilization, which depends on u^n: not in `a` or `system`, added
    /// on the device each step.
    pub backflow: Option<super::BackflowTable>,
    pub n_velocity: usize,
    pub n_pressure: usize,
}

impl StepOperators {
    /// The particle vertices (increasing) where the device marked them (`device_vertices`):
    /// 1/ŝ goes there, the mass term's inverse is left to the device.
    pub fn mark_particle_vertices(&mut self, vertices: &[u32]) -> Result<()> {
        let patch = self.schur_patch.as_mut().context("the device's vertices go with the device's factorization")?;
        for &i in vertices.iter().filter(|&&i| Some(i) != patch.pinned) {
            self.pressure_mass_inverse[i as usize] = f32::INFINITY;
            patch.mass_inverse.push([i; 2]);
        }
        Ok(())
    }

    /// Whether a problem's step has this form: scene coefficients (no manufactured ones).
    pub fn check_problem(p: &crate::problem::Problem) -> Result<()> {
        if p.viscosity_field.is_some() || p.exact_dirichlet.is_some() {
            bail!("the GPU step supports scene problems only (no manufactured coefficients)");
        }
        Ok(())
    }
}

/// The mass coefficient a pressure gradient sees on a cut element whose velocity penalty acts on
/// the mean over the covered part, A_T = α M_T + κ/|B∩T| m mᵀ (m_a = ∫_{B∩T} N_a): for a constant
/// load g = M_T 1, Sherman–Morrison gives gᵀA_T⁻¹g = (|T|/α)(1 − κ φ / (α + κ q/|B∩T|)),
/// φ = |B∩T|/|T|, q = mᵀM_T⁻¹m. The pointwise weight α + κφ would make these elements as stiff
/// as covered ones, which only the mean mode is. Exact-Schur PCG to 1e-6 on the penalized channel
/// of `bench solver` at 48×16 cells, ε = 1e-6 (measured): 137 iterations with the pointwise
/// weight, 41 with this one (the pointwise cut form, whose weight is exact, takes 30).
fn mean_form_weight(alpha: f64, kappa: f64, area: f64, covered: f64, m: &[f64; 6]) -> f64 {
    let inverse = spd_inverse(&p2_mass(area), 6).expect("the P2 mass matrix is positive definite");
    let q: f64 = (0..36).map(|k| m[k / 6] * inverse[k] * m[k % 6]).sum();
    let kept = 1.0 - kappa * (covered / area) / (alpha + kappa * q / covered);
    // Cauchy–Schwarz bounds φ|B∩T|/q by 1; round-off at φ → 1 must not make the weight negative.
    alpha / kept.max(alpha / (alpha + kappa))
}

/// The P2 mass matrix of a triangle of `area` (row-major 6×6; the 7-point rule is exact for it).
fn p2_mass(area: f64) -> Vec<f64> {
    let mut mass = vec![0.0; 36];
    for (l, w) in crate::fem::quadrature::RULE7 {
        let n = p2_values(l);
        (0..36).for_each(|k| mass[k] += w * area * n[k / 6] * n[k % 6]);
    }
    mass
}

/// The entries of the Cahouet–Chabard tables that take the block-Jacobi ŝ: `mass_inverse`
/// (pressure index, 1/ŝ there); and per velocity unknown whether it is a Dirichlet row.
#[derive(Clone, Debug, Default)]
pub struct SchurPatch {
    pub mass_inverse: Vec<[u32; 2]>,
    pub dirichlet: Vec<bool>,
    /// The pinned pressure vertex (p = 0 there: never a particle vertex).
    pub pinned: Option<u32>,
    /// Per pressure vertex the velocity block its Schur block joins (NONE: none), where the
    /// device made the blocks and found them (gpu::cluster_tables); else the listing finds them.
    pub vertex_blocks: Option<Vec<u32>>,
    /// Pressure vertices touching an element an obstacle covers part of (none of the above):
    /// the device's Schur blocks cover them too.
    pub obstacle_vertices: Vec<u32>,
}

/// Of one element, for the Schur tables: see `CpuFluid::schur_coefficients`.
pub(super) struct SchurCoefficients {
    pub(super) mass: f64,
    pub(super) particle: bool,
    pub(super) obstacle: bool,
}

/// The inverse of a symmetric positive-definite dense matrix (row-major), by Cholesky.
pub(crate) fn spd_inverse(a: &[f64], m: usize) -> Option<Vec<f64>> {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::cholesky::llt::{factor, inverse};
    // faer's blocked Cholesky and inverse, one thread each: penalized_blocks shares the blocks
    // out across threads (faer would not split one of this size).
    let par = faer::Par::Seq;
    let mut l = faer::Mat::from_fn(m, m, |i, j| a[i * m + j]);
    let mut mem = MemBuffer::try_new(factor::cholesky_in_place_scratch::<f64>(m, par, Default::default()).or(inverse::inverse_scratch::<f64>(m, par))).ok()?;
    factor::cholesky_in_place(l.as_mut(), Default::default(), par, MemStack::new(&mut mem), Default::default()).ok()?;
    let mut inv = faer::Mat::<f64>::zeros(m, m);
    inverse::inverse(inv.as_mut(), l.as_ref(), par, MemStack::new(&mut mem));
    // Only the lower triangle is written.
    let out: Vec<f64> = (0..m).flat_map(|i| (0..m).map(move |j| (i, j))).map(|(i, j)| inv[(i.max(j), i.min(j))]).collect();
    out.iter().all(|v| v.is_finite()).then_some(out)
}

const P2_NODES: [[f64; 3]; 6] = [[1., 0., 0.], [0., 1., 0.], [0., 0., 1.], [0.5, 0.5, 0.], [0., 0.5, 0.5], [0.5, 0., 0.5]];

impl CpuFluid {
    /// Builds the operators of the step after `step` (which fixes the BDF coefficient).
    pub fn step_operators(&mut self, step: usize) -> Result<StepOperators> {
        StepOperators::check_problem(&self.problem)?;
        let n = self.n_dofs();
        // x is zero for the export (no backflow in the matrix): the state's x is set aside, not
        // copied (12M unknowns at pipe-10k); x_prev is only read by the advection, which the
        // export does not run.
        let saved = (self.step, self.t, std::mem::replace(&mut self.x, vec![0.0; n]), std::mem::take(&mut self.history), self.problem.inlet);
        self.step = step;
        let mass_factor = self.mass_factor();
        // On the device's assembly the matrix is the particle-free one, split once per mass
        // factor, and the particles' share goes out as their points.
        let on_device = self.device_assembly && self.device_blocks && self.penalized_assembly_applies();
        // The device's history load reads the covered elements the device assembles, and adds
        // their buoyancy: without a body force that is all of f₀'s load (the history is zero
        // here). Elsewhere the host's load reads a zero history (one value per trace point).
        let history_on_device = on_device && mass_factor > 0.0 && self.problem.body_force.is_none();
        if !history_on_device {
            self.history = vec![[0.0; 2]; self.cover.total_points()];
        }
        let late = 1e30;
        let nv = 2 * self.space.n_velocity_nodes();
        // The split holds loads only where they were made with the history on the device.
        let kept_loads = match &self.particle_free_split {
            Some(c) if on_device && c.mass_factor == mass_factor => c.loads.clone(),
            _ => None,
        };
        let fresh_split = !on_device || self.particle_free_split.as_ref().is_none_or(|c| c.mass_factor != mass_factor);
        let ParticleFreeLoads { dirichlet, rhs_fixed, inflow_lift } = match kept_loads {
            Some(loads) => loads,
            None => self.fresh_loads(on_device, history_on_device, fresh_split, late, saved.4),
        };
        let keep = on_device.then_some(&dirichlet[..]);
        // The Cahouet–Chabard Laplacian reads B from this assembly; its layout is made once per
        // mass factor, and each step changes only the rows next to covered elements.
        self.refresh_laplacian_layout(mass_factor, &dirichlet);
        if on_device && fresh_split {
            let (system, system_f64, a, bt, b) = Csr32::split(&self.pattern.row_ptr, &self.pattern.col_idx, &self.values, nv, keep);
            let loads = history_on_device.then(|| ParticleFreeLoads { dirichlet: dirichlet.clone(), rhs_fixed: rhs_fixed.clone(), inflow_lift: inflow_lift.clone() });
            self.particle_free_split =
                Some(Box::new(ParticleFreeSplit { mass_factor, system: Arc::new(system), system_f64: Arc::new(system_f64), a: Arc::new(a), bt: Arc::new(bt), b: Arc::new(b), loads }));
        }
        // The history load and everything built from the matrix read the assembly only: a few
        // threads, each part computed as on one (the same values on any machine).
        let this = &*self;
        let ((history_load, trace_points), (system, system_f64, a, bt, b, blocks, backflow, tables, penalized)) = std::thread::scope(|s| {
            let penalized = on_device.then(|| s.spawn(|| this.penalized_elements(mass_factor)));
            // Where the device writes ŝ the tables need no blocks: they are made beside them.
            let device_tables = this.device_blocks.then(|| s.spawn(|| this.cahouet_chabard(mass_factor, None, on_device && this.device_laplacian, on_device && this.device_vertices)));
            let history = s.spawn(|| match history_on_device {
                true => (Csr32 { row_ptr: vec![0; nv + 1], ..Default::default() }, Vec::new()),
                false => this.history_operator(mass_factor, &dirichlet),
            });
            let (system, system_f64, a, bt, b) = match &this.particle_free_split {
                Some(c) if on_device => (c.system.clone(), c.system_f64.clone(), c.a.clone(), c.bt.clone(), c.b.clone()),
                _ => {
                    let (system, system_f64, a, bt, b) = Csr32::split(&this.pattern.row_ptr, &this.pattern.col_idx, &this.values, nv, None);
                    (Arc::new(system), Arc::new(system_f64), Arc::new(a), Arc::new(bt), Arc::new(b))
                }
            };
            let blocks = match on_device && this.device_clusters {
                true => Vec::new(),
                false => this.penalized_blocks(&dirichlet, &a, !this.device_blocks),
            };
            let backflow = this.backflow_table(&a, &system, &dirichlet);
            // The device writes ŝ wherever the tables use it: the host's estimate (from a
            // matrix it no longer has, on the device's assembly) is left out there.
            let tables = match device_tables {
                Some(t) => t.join().expect("the Cahouet–Chabard tables' thread"),
                None => this.cahouet_chabard(mass_factor, Some(&this.schur_diagonal(&blocks, &dirichlet)), false, false),
            };
            let penalized = penalized.map(|p| p.join().expect("the covered points' thread"));
            (history.join().expect("the history load's thread"), (system, system_f64, a, bt, b, blocks, backflow, tables, penalized))
        });
        let super::laplacian_layout::CahouetChabard {
            mass_inverse: pressure_mass_inverse,
            laplacian: pressure_laplacian,
            particle_free: particle_free_laplacian,
            patch: mut schur_patch,
            on_device: laplacian_on_device,
        } = tables?;
        let host_schur = (self.host_schur_blocks && !self.device_blocks).then(|| {
            let vertices: Vec<u32> = schur_patch.mass_inverse.iter().map(|p| p[0]).chain(schur_patch.obstacle_vertices.iter().copied()).collect();
            self.host_schur_blocks(&blocks, &dirichlet, &vertices)
        });
        schur_patch.dirichlet = dirichlet;
        (self.step, self.t, self.x, self.history) = (saved.0, saved.1, saved.2, saved.3);
        self.matrix_changed = true;
        self.factorized_for = None;
        Ok(StepOperators {
            mass_factor,
            system,
            system_f64,
            a,
            bt,
            b,
            history_load,
            rhs_fixed,
            inflow_lift,
            trace_points,
            pressure_mass_inverse,
            pressure_laplacian,
            particle_free_laplacian,
            laplacian_on_device,
            blocks: blocks.iter().map(PenalizedBlock::narrow).collect(),
            schur_patch: self.device_blocks.then_some(schur_patch),
            pressure_blocks_not_definite: host_schur.as_ref().map_or(0, |h| h.not_definite),
            pressure_blocks: host_schur.map_or_else(Vec::new, |h| h.blocks),
            penalized,
            history_on_device,
            backflow,
            n_velocity: nv,
            n_pressure: n - nv,
        })
    }

    /// The export's Dirichlet rows, f₀ (no history, no inflow) and the lift (full inflow minus
    /// f₀), with the matrix assembled for them (particle-free `on_device`, refreshed with
    /// `fresh_split`); `inlet` is the scene's.
    fn fresh_loads(&mut self, on_device: bool, history_on_device: bool, fresh_split: bool, late: f64, inlet: Option<Inlet>) -> ParticleFreeLoads {
        let dirichlet = self.dirichlet_rows(late);
        self.problem.inlet = inlet.map(|i| Inlet { u_max: 0.0, ..i });
        match on_device {
            true if fresh_split => self.assemble_particle_free(),
            true => {}
            false => self.assemble_system(true, None),
        }
        match (on_device, history_on_device, self.problem.body_force.is_none()) {
            (false, _, _) => {}
            (true, true, _) => self.assembled_rhs.iter_mut().for_each(|v| *v = 0.0),
            (true, false, true) => {
                let covered = self.cover.covered_elements().to_vec();
                self.assemble_rhs_of(&covered)
            }
            (true, false, false) => self.assemble_rhs(),
        }
        self.apply_boundary_conditions(late, fresh_split);
        let rhs_fixed = self.rhs.clone();
        self.problem.inlet = inlet;
        self.apply_boundary_conditions(late, false);
        let inflow_lift: Vec<f32> = self.rhs.iter().zip(&rhs_fixed).map(|(a, b)| (a - b) as f32).collect();
        ParticleFreeLoads { dirichlet, rhs_fixed: Arc::new(rhs_fixed.iter().map(|v| *v as f32).collect()), inflow_lift: Arc::new(inflow_lift) }
    }

    /// The operators of the step after `step` with the mass factor `mass_factor` in place of the
    /// scheme's: the GPU steady solve's preconditioner ρ/Δτ M + S (mass_factor = 1/Δτ).
    pub fn pseudo_time_operators(&mut self, step: usize, mass_factor: f64) -> Result<StepOperators> {
        self.pseudo_mass_factor = Some(mass_factor);
        let ops = self.step_operators(step);
        self.pseudo_mass_factor = None;
        ops
    }

    /// Exports (step_operators) with the boundary columns eliminated, as the symmetric solver
    /// does: the GPU's steady solve works on the symmetric Stokes operator and adds the
    /// convection as a load, where this mirror's own Newton solve would be nonsymmetric.
    pub fn export_symmetric(&mut self) {
        self.solver = super::direct::Solver::Pending { symmetric: true };
    }

    /// Which velocity rows carry a Dirichlet condition at time `t`.
    pub fn dirichlet_rows(&self, t: f64) -> Vec<bool> {
        let mut d = vec![false; 2 * self.space.n_velocity_nodes()];
        for (node, roles) in &self.boundary_nodes {
            if self.problem.dirichlet(roles, self.space.nodes[*node], t).is_some() {
                d[self.space.ux(*node)] = true;
                d[self.space.uy(*node)] = true;
            }
        }
        d
    }

    /// The velocity block A of the last assembled step (boundary rows applied) and its
    /// block-Jacobi blocks: what the GPU's inner solver works on, for any scene, particles
    /// included (for the solver benchmark).
    pub fn velocity_operator(&self) -> (Csr32, Vec<Block>) {
        let nv = 2 * self.space.n_velocity_nodes();
        let a = Csr32::block(&self.pattern.row_ptr, &self.pattern.col_idx, &self.values, 0..nv, 0..nv);
        let dirichlet = self.dirichlet_rows(self.t);
        let blocks = self.penalized_blocks(&dirichlet, &a, true).iter().map(PenalizedBlock::narrow).collect();
        (a, blocks)
    }

    /// ρ̃ at a quadrature point: the fluid's density, blended with a particle's by its cover χ.
    fn density_at(&self, qp: &crate::fem::cover::QuadPoint) -> f64 {
        let (rho, n_obstacles) = (self.problem.density, self.problem.obstacles.len() as u32);
        if qp.chi > 0.0 && qp.body >= n_obstacles {
            rho + qp.chi * (self.particles[(qp.body - n_obstacles) as usize].density - rho)
        } else {
            rho
        }
    }

    /// H (the history's load, ρ̃/Δt ∫ h·v) with rows at Dirichlet velocity unknowns left
    /// empty, and the trace points.
    fn history_operator(&self, mass_factor: f64, dirichlet: &[bool]) -> (Csr32, Vec<[f32; 2]>) {
        let scale = if mass_factor > 0.0 { self.problem.density / self.problem.dt } else { 0.0 };
        let nn = self.space.n_velocity_nodes();
        let mut triplets = Vec::new();
        let mut points = Vec::with_capacity(self.cover.total_points());
        for t in 0..self.space.mesh.triangles.len() {
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let el = self.space.elements[t];
            let cut = self.cover.is_cut(t);
            let first = points.len() as u32;
            if cut {
                points.extend(P2_NODES.iter().map(|&l| point(&v, l)));
            }
            // A cut element's hundreds of points reach the history through its six nodes:
            // their 6×6 weights are summed here, not once per point.
            let mut local = [[0.0f64; 6]; 6];
            self.cover.for_each_point(t, |qp| {
                let n = p2_values(qp.bary);
                let c = scale * qp.weight * self.density_at(qp) / self.problem.density;
                if !cut {
                    let q = points.len() as u32;
                    points.push(point(&v, qp.bary));
                    for a in 0..6 {
                        triplets.push((el[a] as u32, 2 * q, c * n[a]));
                        triplets.push(((nn + el[a]) as u32, 2 * q + 1, c * n[a]));
                    }
                } else {
                    for a in 0..6 {
                        for (b, nb) in n.iter().enumerate() {
                            local[a][b] += c * n[a] * nb;
                        }
                    }
                }
            });
            if cut {
                for a in 0..6 {
                    for (b, w) in local[a].iter().enumerate() {
                        let col = 2 * (first + b as u32);
                        triplets.push((el[a] as u32, col, *w));
                        triplets.push(((nn + el[a]) as u32, col + 1, *w));
                    }
                }
            }
        }
        triplets.retain(|e| !dirichlet[e.0 as usize] && e.2 != 0.0);
        // Columns grow with the points, and each element's nodes are distinct.
        let h = Csr32::from_column_ordered(2 * nn, &triplets);
        (h, points.iter().map(|p| [p[0] as f32, p[1] as f32]).collect())
    }

    /// What the Schur tables need of element `t`: the mean of A's mass coefficient as the
    /// pressure Laplacian sees it (ρ̃ c/Δt plus an obstacle's velocity penalty; a particle's
    /// rigidity penalty acts on D(u), not on u), and whether a particle covers part of it.
    /// Without `particles`, the element as if no particle covered it.
    pub(super) fn schur_coefficients(&self, t: usize, area: f64, mass_factor: f64, particles: bool) -> SchurCoefficients {
        let pb = &self.problem;
        let n_obstacles = pb.obstacles.len() as u32;
        let mut c = SchurCoefficients { mass: pb.density * mass_factor, particle: false, obstacle: false };
        if !self.cover.is_covered(t) {
            return c;
        }
        let kappa = pb.penalty(self.element_size[t]);
        let mean_form = self.cover.is_cut(t) && pb.cut_penalty == CutPenalty::Mean;
        // Mean form: the obstacle's moments ∫_{B∩T} N_a and covered area, for the effective weight.
        let (mut moments, mut covered) = ([0.0; 6], 0.0);
        let mut pointwise = 0.0;
        self.cover.for_each_point(t, |qp| {
            if qp.chi == 0.0 {
                return;
            }
            let w = qp.weight / area;
            if qp.body < n_obstacles {
                c.obstacle = true;
                pointwise += w * qp.chi * kappa;
                if mean_form {
                    let n = p2_values(qp.bary);
                    covered += qp.weight * qp.chi;
                    (0..6).for_each(|a| moments[a] += qp.weight * qp.chi * n[a]);
                }
            } else if particles {
                c.mass += w * (self.density_at(qp) - pb.density) * mass_factor;
                c.particle |= qp.chi > crate::fem::cover::HELD_CHI;
            }
        });
        c.mass = if mean_form && covered > 0.0 { mean_form_weight(c.mass, kappa, area, covered, &moments) } else { c.mass + pointwise };
        c
    }

    /// ŝ_i = b_iᵀ Â⁻¹ b_i, b_i = Bᵀe_i: the diagonal of B Â⁻¹ Bᵀ, Â⁻¹ the inner solves'
    /// block-Jacobi preconditioner (dense block inverses, point Jacobi elsewhere).
    fn schur_diagonal(&self, blocks: &[PenalizedBlock], dirichlet: &[bool]) -> Vec<f64> {
        let nv = dirichlet.len();
        let (rp, ci, vals) = (&self.pattern.row_ptr, &self.pattern.col_idx, &self.values);
        let mut place = vec![None; nv];
        for (b, block) in blocks.iter().enumerate().filter(|(_, b)| b.inverse.is_some()) {
            for (l, &d) in block.dofs.iter().enumerate() {
                place[d] = Some((b, l));
            }
        }
        let diagonal: Vec<f64> = (0..nv).map(|k| (rp[k]..rp[k + 1]).find(|&e| ci[e] == k).map_or(0.0, |e| vals[e])).collect();
        let mut in_blocks: Vec<(usize, usize, f64)> = Vec::new();
        (nv..self.n_dofs())
            .map(|row| {
                in_blocks.clear();
                let mut s = 0.0;
                for e in rp[row]..rp[row + 1] {
                    let (k, b) = (ci[e], vals[e]);
                    if k >= nv || dirichlet[k] || b == 0.0 {
                        continue;
                    }
                    match place[k] {
                        Some((blk, l)) => in_blocks.push((blk, l, b)),
                        None => s += b * b / diagonal[k],
                    }
                }
                for &(blk, l, b) in &in_blocks {
                    let (m, inv) = (blocks[blk].dofs.len(), blocks[blk].inverse.as_ref().expect("placed blocks have inverses"));
                    s += in_blocks.iter().filter(|e| e.0 == blk).map(|&(_, l2, b2)| b * inv[l * m + l2] * b2).sum::<f64>();
                }
                s
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use crate::backend::{step, StageTimes, Stages};
    use crate::cpu::CpuFluid;
    use crate::scene::Scene;

    /// The mean-form weight is Sherman–Morrison's gᵀA_T⁻¹g for A_T = α M + κ/|B∩T| m mᵀ and
    /// g = M 1 (solved directly here), and a wholly covered element gets the pointwise α + κ.
    #[test]
    fn the_mean_form_weight_is_the_element_response_to_a_constant_gradient() {
        let area = 0.0275;
        let mass = super::p2_mass(area);
        let times = |w: [f64; 6]| std::array::from_fn::<f64, 6, _>(|a| (0..6).map(|b| mass[6 * a + b] * w[b]).sum());
        let (alpha, kappa) = (100.0, 1e7);
        let g = times([1.0; 6]);
        let m = times([0.9, 0.1, 0.0, 0.4, 0.05, 0.3]);
        let covered: f64 = m.iter().sum();
        let a: Vec<f64> = (0..36).map(|k| alpha * mass[k] + kappa / covered * m[k / 6] * m[k % 6]).collect();
        let inverse = super::spd_inverse(&a, 6).unwrap();
        let response: f64 = (0..36).map(|k| g[k / 6] * inverse[k] * g[k % 6]).sum();
        let weight = super::mean_form_weight(alpha, kappa, area, covered, &m);
        assert!((area / weight - response).abs() < 1e-9 * response, "weight {weight}: |T|/weight {} against gᵀA⁻¹g {response}", area / weight);
        assert!(weight > alpha && weight < alpha + kappa * covered / area);
        let full = super::mean_form_weight(alpha, kappa, area, area, &g);
        assert!((full - (alpha + kappa)).abs() < 1e-6 * kappa, "wholly covered: {full}");
    }

    /// The affine right-hand side H h + f₀ + s lift equals the CPU's assembled one.
    #[test]
    fn the_exported_rhs_reproduces_the_cpu_rhs() {
        let text = "[mesh]\nkind = \"channel\"\nlength = 0.6\nheight = 0.2\nnx = 24\nny = 8\n[fluid]\ndensity = 1.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 1.5\nramp_time = 0.05\n[[obstacles]]\ncenter = [0.2, 0.1]\nradius = 0.05\n[time]\nmode = \"transient\"\ndt = 0.01\nsteps = 3\n";
        exported_rhs_matches(text, 0.05);
    }

    /// Nothing penalized, no blocks (the block inverses were shared out over zero chunks).
    #[test]
    fn a_scene_with_nothing_penalized_exports_no_blocks() {
        let text = "[mesh]\nkind = \"channel\"\nlength = 0.6\nheight = 0.2\nnx = 12\nny = 4\n[fluid]\ndensity = 1.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 1.5\n[time]\nmode = \"transient\"\ndt = 0.01\nsteps = 3\n";
        let scene = crate::scene::Scene::from_str(text, std::path::Path::new("plain.toml")).unwrap();
        let mut f = CpuFluid::new(scene.problem).unwrap();
        let ops = f.step_operators(0).unwrap();
        assert!(ops.blocks.is_empty());
        assert_eq!(ops.a.n_rows(), ops.n_velocity);
    }

    /// Heavy particles carry their density into the history's load (ρ̃/Δt ∫ h·v).
    #[test]
    fn the_exported_rhs_of_a_particle_step_reproduces_the_cpu_rhs() {
        let text = "[mesh]\nkind = \"channel\"\nlength = 0.3\nheight = 0.12\nnx = 25\nny = 10\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\ngravity = [0.0, -9.81]\n[inlet]\nu_max = 0.01\nramp_time = 0.05\n[[particle_sets]]\ncount = 6\nradius = 0.011\ndensity = 2500.0\nregion = [0.02, 0.0, 0.28, 0.12]\nseed = 5\nmin_gap = 0.002\n[penalty]\nepsilon = 1.0e-2\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 3\n";
        exported_rhs_matches(text, 0.05);
    }

    /// Where the device loads the history, the export keeps f₀, the lift and the Dirichlet rows
    /// with the particle-free split: a later export at the same mass factor shares them, and
    /// they equal those made afresh after the particles moved.
    #[test]
    fn the_particle_free_loads_are_kept_with_the_split() {
        let text = "[mesh]\nkind = \"channel\"\nlength = 0.3\nheight = 0.12\nnx = 25\nny = 10\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\ngravity = [0.0, -9.81]\n[inlet]\nu_max = 0.01\nramp_time = 0.05\n[[particle_sets]]\ncount = 6\nradius = 0.011\ndensity = 2500.0\nregion = [0.02, 0.0, 0.28, 0.12]\nseed = 5\nmin_gap = 0.002\n[penalty]\nepsilon = 1.0e-2\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 3\n";
        let mut f = CpuFluid::new(Scene::from_str(text, std::path::Path::new("t.toml")).unwrap().problem).unwrap();
        (f.device_blocks, f.device_assembly, f.device_cover, f.device_laplacian) = (true, true, true, true);
        f.cover_particles();
        let first = f.step_operators(2).unwrap();
        assert!(first.history_on_device, "the device loads the history here");
        f.particles.iter_mut().for_each(|p| p.x[0] += 0.004);
        f.cover_particles();
        let kept = f.step_operators(3).unwrap();
        assert!(std::sync::Arc::ptr_eq(&kept.rhs_fixed, &first.rhs_fixed) && std::sync::Arc::ptr_eq(&kept.inflow_lift, &first.inflow_lift), "the second export shares the first one's loads");
        f.particle_free_split = None;
        let fresh = f.step_operators(3).unwrap();
        assert!(!std::sync::Arc::ptr_eq(&fresh.rhs_fixed, &first.rhs_fixed));
        assert_eq!(kept.rhs_fixed, fresh.rhs_fixed);
        assert_eq!(kept.inflow_lift, fresh.inflow_lift);
        assert!(fresh.inflow_lift.iter().any(|&v| v != 0.0), "the lift carries the inflow");
        let dirichlet = |o: &super::StepOperators| o.schur_patch.as_ref().expect("device blocks").dirichlet.clone();
        assert_eq!(dirichlet(&kept), dirichlet(&fresh));
        assert_eq!(kept.penalized.as_ref().map(|p| p.covered), fresh.penalized.as_ref().map(|p| p.covered));
    }

    /// The affine right-hand side H h + f₀ + s(t) lift of step 2 equals the CPU's own.
    fn exported_rhs_matches(text: &str, ramp_time: f64) {
        let scene = Scene::from_str(text, std::path::Path::new("t.toml")).unwrap();
        let mut f = CpuFluid::new(scene.problem.clone()).unwrap();
        let mut times = StageTimes::default();
        step(&mut f, &mut times).unwrap();
        if !f.particles.is_empty() {
            f.cover_particles();
        }
        let ops = f.step_operators(2).unwrap();
        // The CPU's own step 2 up to its right-hand side.
        f.begin_step().unwrap();
        f.advect().unwrap();
        f.assemble().unwrap();
        let (_, _, rhs) = f.step_system();
        let s = (0.5 * std::f64::consts::PI * f.t / ramp_time).sin().powi(2);
        let traced = f.history_at_trace_points(&ops.trace_points);
        let h = &ops.history_load;
        let nv = ops.n_velocity;
        let mut max_rel: f64 = 0.0;
        let scale = rhs.iter().map(|v| v.abs()).fold(0.0, f64::max);
        for i in 0..rhs.len() {
            let mut r = ops.rhs_fixed[i] as f64 + s * ops.inflow_lift[i] as f64;
            if i < nv {
                for k in h.row_ptr[i]..h.row_ptr[i + 1] {
                    r += h.values[k as usize] as f64 * traced[h.col_idx[k as usize] as usize];
                }
            }
            max_rel = max_rel.max((r - rhs[i]).abs() / scale);
        }
        assert!(max_rel < 1e-5, "exported rhs differs from the CPU's by {max_rel:.2e} of its largest entry");
    }
}
