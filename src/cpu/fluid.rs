//! State of the CPU reference backend and its fluid stages.

use super::direct::Solver;
use crate::backend::{SolveInfo, Stages};
use crate::fem::basis::p2_eval;
use crate::fem::{Cover, Pattern, Space};
use crate::memory::Footprint;
use crate::mesh::{Located, PointLocator, Role};
use crate::particles::contact::ProjectionReport;
use crate::particles::Particle;
use crate::problem::{Problem, Scheme, TimeMode};
use anyhow::Result;

pub struct CpuFluid {
    pub problem: Problem,
    pub space: Space,
    pub pattern: Pattern,
    pub cover: Cover,
    pub(super) locator: PointLocator,
    pub(super) solver: Solver,
    /// Assembled matrix and right-hand side before boundary conditions.
    pub(super) assembled: Vec<f64>,
    pub(super) assembled_rhs: Vec<f64>,
    /// The particle-free assembled matrix, and the mass factor it was built with.
    pub(super) particle_free_values: Option<Vec<f64>>,
    pub(super) particle_free_for: Option<f64>,
    /// Elements the particles covered when the matrix was last re-assembled.
    pub(super) previously_covered: Vec<usize>,
    /// The fixed obstacles' cover (the particle-free matrix uses it).
    pub(super) obstacle_cover: Cover,
    pub particles: Vec<Particle>,
    /// Contact multipliers of the last projection, keyed by constraint, for the warm start.
    pub(super) contact_multipliers: std::collections::HashMap<(usize, usize), f64>,
    pub last_contact: ProjectionReport,
    /// Each particle's hydrodynamic force and torque in the last step, by particle id
    /// (`bodies::hydrodynamic_load`).
    pub last_hydrodynamic: std::collections::BTreeMap<usize, [f64; 3]>,
    /// With `contact.coupling = "implicit"`: each particle's velocity change by the contact
    /// projection, by id, whose force ρ ΔV (BDF mass factor) the solve includes.
    pub(super) contact_impulse: std::collections::BTreeMap<usize, [f64; 2]>,
    /// Fraction of elements re-assembled in the last step (particle scenes).
    pub last_reassembled_fraction: f64,
    pub removed: Vec<(usize, usize, f64)>,
    /// Particle-free local matrices of the elements particles have covered.
    pub(super) particle_free_local: std::collections::HashMap<usize, Box<crate::fem::element::LocalMatrix>>,
    /// Seconds of one full assembly with the particles (matrix and load), and of all partial
    /// matrix re-assemblies.
    pub full_assembly_seconds: f64,
    pub partial_assembly_seconds: f64,
    pub partial_assemblies: usize,
    /// The system actually factorized: boundary rows replaced.
    pub(super) values: Vec<f64>,
    pub(super) rhs: Vec<f64>,
    /// Mass factor (BDF coefficient / Δt) the current factorization was built with.
    pub(super) factorized_for: Option<f64>,
    pub(super) matrix_changed: bool,
    /// The factorized matrix holds a nonzero outlet backflow term.
    pub(super) backflow_in_matrix: bool,
    /// [u_x, u_y, p] at steps n and n − 1.
    pub x: Vec<f64>,
    pub(super) x_prev: Vec<f64>,
    /// History velocity per quadrature point (characteristics), BDF-combined.
    pub(super) history: Vec<[f64; 2]>,
    pub(super) boundary_nodes: Vec<(usize, Vec<Role>)>,
    /// (row, boundary column, value) removed by the symmetric elimination of boundary rows.
    pub(super) boundary_columns: Vec<(usize, usize, f64)>,
    pub(super) element_size: Vec<f64>,
    pub t: f64,
    pub step: usize,
    pub last_residual: f64,
    /// Set while exporting the pseudo-time preconditioner ρ/Δτ M + S of the GPU's steady solve
    /// (`pseudo_time_operators`): the mass factor 1/Δτ in place of the scheme's.
    pub(super) pseudo_mass_factor: Option<f64>,
    /// Refactorize at every solve even when the matrix did not change (`bench skips` measures
    /// what the reuse saves).
    pub always_refactorize: bool,
    /// The GPU factorizes the inner PCG's blocks (cluster.wgsl) and computes the Schur
    /// diagonal from them: the export leaves both out and lists where ŝ goes instead.
    pub device_blocks: bool,
    /// Where the host inverts the blocks (not `device_blocks`), it also builds the
    /// Cahouet–Chabard Schur blocks over the particle and obstacle vertices (schur_blocks.rs).
    pub host_schur_blocks: bool,
    /// The GPU adds the particles' share of the matrix (penalized.wgsl): the export sends the
    /// particle-free matrix (`particle_free_split`) and the covered elements' points instead.
    pub device_assembly: bool,
    /// With `device_assembly`, the device covers the particles itself (gpu::cover): the export
    /// lists only the covered elements at the inflow, whose share goes into the lift.
    pub device_cover: bool,
    /// With `device_assembly`, the device makes the Cahouet–Chabard Laplacian's values from
    /// the covered elements it assembles (gpu::laplacian): the export computes no rows.
    pub device_laplacian: bool,
    /// With `device_cover`, the device makes the block-Jacobi blocks from its own cover
    /// (gpu::cluster_tables): the export leaves them out.
    pub device_clusters: bool,
    /// With `device_clusters`, the device also marks the Cahouet–Chabard tables' particle
    /// vertices (`StepOperators::mark_particle_vertices`), so the export reads nothing of the
    /// host's cover, which is then not this step's (and `penalized.covered` only its last count).
    pub device_vertices: bool,
    pub(super) particle_free_split: Option<Box<super::export::ParticleFreeSplit>>,
    pub(super) laplacian_layout: Option<Box<super::laplacian_layout::LaplacianLayout>>,
    /// The velocity nodes ordered along x (then y), and each node's place in that order: the
    /// block-Jacobi blocks' order (blocks.rs), made at their first use.
    pub(super) nodes_along_x: std::sync::OnceLock<(Vec<u32>, Vec<u32>)>,
}

/// Obstacles first, then particles: the body numbering of the cover.
pub(super) fn bodies(obstacles: &[crate::fem::Disk], particles: &[Particle]) -> Vec<crate::fem::Disk> {
    obstacles.iter().copied().chain(particles.iter().map(|p| crate::fem::Disk { center: p.x, radius: p.radius })).collect()
}

/// The CPU reference's peak before its first factorization: its matrices, pattern, cover and
/// first assembly. Measured: 2.17 kB per unknown at pipe-100 (123k unknowns), 1.79 kB with
/// 1,000 disks (1.27M), and above 1.92 kB at pipe-10k (12.7M: killed for memory at 24.4 GB
/// before its first factorization); the factor comes on top (direct.rs checks it).
pub const CPU_REFERENCE: Footprint =
    Footprint { bytes_per_unknown: 2_200, what: "the CPU reference's setup (before its factorization)", instead: "run the scene with --backend gpu on a GPU, or on a coarser mesh" };

impl CpuFluid {
    /// The CPU reference for `problem`; one whose setup cannot fit in the memory left stops
    /// here, before it is allocated (pipe-10k's 12.7M unknowns need about 28 GB before their
    /// factor, more than a 24 GB machine has).
    pub fn new(problem: Problem) -> Result<Self> {
        Self::build(problem, &CPU_REFERENCE, crate::memory::available_bytes())
    }

    /// The state for `problem`, stopped before its setup where `footprint` of its unknowns
    /// exceeds `available` bytes (None: unknown, not checked).
    pub fn build(problem: Problem, footprint: &Footprint, available: Option<u64>) -> Result<Self> {
        // Before the numbering allocates anything (a 2e6-cell channel's takes seconds and GBs).
        footprint.check(problem.mesh.p2p1_unknowns_estimate(), available)?;
        let space = Space::new(problem.mesh.clone());
        footprint.check(space.n_dofs(), available)?;
        let pattern = Pattern::new(&space);
        let locator = PointLocator::new(&space.mesh);
        let obstacle_cover = Cover::new(&space.mesh, &locator, &problem.obstacles, problem.cut_levels);
        let particles = problem.particles.clone();
        let cover = Cover::new(&space.mesh, &locator, &bodies(&problem.obstacles, &particles), problem.cut_levels);
        let solver = Solver::Pending { symmetric: !matches!(problem.mode, TimeMode::SteadyNewton { .. }) };
        let n = space.n_dofs();
        let boundary_nodes = space.node_roles.iter().enumerate().filter(|(_, r)| !r.is_empty()).map(|(i, r)| (i, r.clone())).collect();
        let element_size = (0..space.mesh.triangles.len()).map(|t| space.mesh.element_size(t)).collect();
        let npts = cover.total_points();
        let mut f = CpuFluid {
            space,
            cover,
            obstacle_cover,
            particles,
            contact_multipliers: Default::default(),
            last_contact: Default::default(),
            last_hydrodynamic: Default::default(),
            contact_impulse: Default::default(),
            last_reassembled_fraction: 0.0,
            removed: Vec::new(),
            particle_free_local: Default::default(),
            full_assembly_seconds: 0.0,
            partial_assembly_seconds: 0.0,
            partial_assemblies: 0,
            particle_free_values: None,
            particle_free_for: None,
            previously_covered: Vec::new(),
            locator,
            solver,
            assembled: vec![0.0; pattern.nnz()],
            assembled_rhs: vec![0.0; n],
            values: vec![0.0; pattern.nnz()],
            rhs: vec![0.0; n],
            pattern,
            factorized_for: None,
            matrix_changed: true,
            backflow_in_matrix: false,
            x: vec![0.0; n],
            x_prev: vec![0.0; n],
            history: vec![[0.0; 2]; npts],
            boundary_nodes,
            boundary_columns: Vec::new(),
            element_size,
            t: problem.t_start,
            step: 0,
            last_residual: 0.0,
            pseudo_mass_factor: None,
            always_refactorize: false,
            device_blocks: false,
            host_schur_blocks: false,
            device_assembly: false,
            device_cover: false,
            device_laplacian: false,
            device_clusters: false,
            device_vertices: false,
            particle_free_split: None,
            laplacian_layout: None,
            nodes_along_x: std::sync::OnceLock::new(),
            problem,
        };
        // A particle's initial V and ω are the fluid's motion inside it at t = 0.
        if f.particles.iter().any(|p| p.v != [0.0; 2] || p.omega != 0.0) {
            f.impose_rigid_motion();
            f.x_prev.clone_from(&f.x);
        }
        Ok(f)
    }

    /// Each element's size h (the rigidity penalty's and the obstacles' scale).
    pub fn element_sizes(&self) -> &[f64] {
        &self.element_size
    }

    pub fn locator(&self) -> &PointLocator {
        &self.locator
    }

    /// Sets the velocity at every P2 node (both time levels), e.g. an initial condition.
    pub fn set_velocity(&mut self, u: impl Fn([f64; 2]) -> [f64; 2]) {
        let nn = self.space.n_velocity_nodes();
        for (a, x) in self.space.nodes.iter().enumerate() {
            let v = u(*x);
            self.x[a] = v[0];
            self.x[nn + a] = v[1];
        }
        self.x_prev.clone_from(&self.x);
    }

    /// Relative change of the velocity over the last step, |u^n − u^{n−1}| / |u^n|.
    pub fn relative_change(&self) -> f64 {
        let nn = 2 * self.space.n_velocity_nodes();
        let du: f64 = (0..nn).map(|i| (self.x[i] - self.x_prev[i]).powi(2)).sum::<f64>().sqrt();
        du / (0..nn).map(|i| self.x[i].powi(2)).sum::<f64>().sqrt().max(1e-300)
    }

    pub fn n_dofs(&self) -> usize {
        self.space.n_dofs()
    }

    pub fn factorizations(&self) -> usize {
        self.solver.factorizations()
    }

    pub fn solves(&self) -> usize {
        self.solver.solves()
    }

    pub fn solver_description(&self) -> String {
        self.solver.describe()
    }

    pub fn symbolic_seconds(&self) -> f64 {
        self.solver.symbolic_seconds()
    }

    /// The BDF mass factor of the step being solved (0 for Stokes and steady Newton solves).
    pub(super) fn mass_factor(&self) -> f64 {
        if let Some(m) = self.pseudo_mass_factor {
            return m;
        }
        if !self.problem.inertia || matches!(self.problem.mode, TimeMode::SteadyNewton { .. }) {
            return 0.0;
        }
        let c0 = if self.problem.scheme == Scheme::Bdf2 && self.step >= 2 { 1.5 } else { 1.0 };
        c0 / self.problem.dt
    }

    /// Velocity of component `c` at a located point of the field `x`.
    pub(super) fn velocity_at(&self, x: &[f64], at: &Located) -> [f64; 2] {
        let el = &self.space.elements[at.triangle];
        let nn = self.space.n_velocity_nodes();
        let ux: [f64; 6] = el.map(|a| x[a]);
        let uy: [f64; 6] = el.map(|a| x[nn + a]);
        [p2_eval(at.bary, &ux), p2_eval(at.bary, &uy)]
    }

    /// Pressure (P1) at a point.
    pub fn pressure_at(&self, p: [f64; 2]) -> f64 {
        let at = self.locate(p);
        let t = self.space.mesh.triangles[at.triangle];
        (0..3).map(|k| at.bary[k] * self.x[self.space.p(t[k])]).sum()
    }

    pub fn velocity_at_point(&self, p: [f64; 2]) -> [f64; 2] {
        self.velocity_at(&self.x, &self.locate(p))
    }

    /// Locates a point, wrapped into a periodic channel first.
    pub(super) fn locate(&self, p: [f64; 2]) -> Located {
        self.locator.locate(self.space.mesh.wrap(p))
    }

    /// Applies boundary rows and, where the pressure has no natural boundary, pins one vertex.
    pub(super) fn apply_boundary_conditions(&mut self, t: f64, with_matrix: bool) {
        self.rhs.clone_from(&self.assembled_rhs);
        if with_matrix {
            self.values.clone_from(&self.assembled);
            if self.problem.inertia && !matches!(self.problem.mode, TimeMode::SteadyNewton { .. }) {
                self.backflow_in_matrix = self.add_backflow_stabilization();
            }
        }
        let mut rows = Vec::with_capacity(2 * self.boundary_nodes.len() + 1);
        for (node, roles) in &self.boundary_nodes {
            if let Some(g) = self.problem.dirichlet(roles, self.space.nodes[*node], t) {
                rows.push((self.space.ux(*node), g[0]));
                rows.push((self.space.uy(*node), g[1]));
            }
        }
        if self.problem.pressure_is_pinned() {
            rows.push((self.space.p(0), 0.0));
        }
        let symmetric = self.solver.symmetric();
        if symmetric {
            // Symmetric elimination: move the known column into the right-hand side. The
            // matrix's columns at boundary rows are zeroed once, when it is assembled, so the
            // right-hand side uses the column values kept from before (`boundary_columns`).
            if with_matrix {
                self.boundary_columns.clear();
                let is_row: std::collections::HashSet<usize> = rows.iter().map(|(r, _)| *r).collect();
                for (r, _) in &rows {
                    for k in self.pattern.row_ptr[*r]..self.pattern.row_ptr[*r + 1] {
                        let j = self.pattern.col_idx[k];
                        if j == *r || is_row.contains(&j) {
                            continue;
                        }
                        let row_j = &self.pattern.col_idx[self.pattern.row_ptr[j]..self.pattern.row_ptr[j + 1]];
                        let pos = self.pattern.row_ptr[j] + row_j.binary_search(r).expect("symmetric pattern");
                        if self.values[pos] != 0.0 {
                            self.boundary_columns.push((j, *r, self.values[pos]));
                            self.values[pos] = 0.0;
                        }
                    }
                }
            }
            let value: std::collections::HashMap<usize, f64> = rows.iter().cloned().collect();
            for &(j, r, a) in &self.boundary_columns {
                self.rhs[j] -= a * value[&r];
            }
        }
        let first_pressure = 2 * self.space.n_velocity_nodes();
        for (r, g) in rows {
            // Keep the LDLT pivot signs: +1 on velocity rows, −1 on a pinned pressure row.
            let diag = if symmetric && r >= first_pressure { -1.0 } else { 1.0 };
            self.rhs[r] = diag * g;
            if with_matrix {
                let d = self.pattern.diagonal_position(r);
                for k in self.pattern.row_ptr[r]..self.pattern.row_ptr[r + 1] {
                    self.values[k] = if k == d { diag } else { 0.0 };
                }
            }
        }
    }

    /// Solves the step again with `delta` (a velocity change per particle, in their order)
    /// added to the contact forces of its load: the same matrix (its factorization reused), the
    /// same u at step n; only the covered elements' load changes.
    pub(super) fn solve_with_contact_forces(&mut self, delta: &[[f64; 2]]) -> Result<()> {
        let x_prev = self.x_prev.clone();
        self.add_contact_load(delta);
        self.apply_boundary_conditions(self.t, false);
        self.matrix_changed = false;
        self.solve_system()?;
        self.x_prev = x_prev;
        Ok(())
    }

    /// Factorizes if the matrix changed, solves, and checks the result.
    pub(super) fn solve_system(&mut self) -> Result<SolveInfo> {
        self.solver.analyse(&self.pattern, 2 * self.space.n_velocity_nodes())?;
        let (step, t) = (self.step, self.t);
        let singular = move || {
            format!("step {step}, t = {t:.6e} s, stage solve, field velocity/pressure: the step matrix could not be factorized; it is singular in f64; its scale is set by fluid.density / time.dt, fluid.viscosity and penalty.epsilon (their ranges: docs/scenes.md)")
        };
        let factorized = self.matrix_changed || self.always_refactorize || !self.solver.is_factorized();
        let (sol, rel) = match &mut self.solver {
            Solver::Pending { .. } => unreachable!("analysed above"),
            Solver::Lu(s) => {
                if factorized {
                    s.factorize(&self.pattern, &self.values).map_err(|e| crate::backend::NumericalFailure(format!("{}: {e:#}", singular())))?;
                }
                let mut sol = self.rhs.clone();
                s.solve_in_place(&mut sol)?;
                let mut r = vec![0.0; sol.len()];
                self.pattern.spmv(&self.values, &sol, &mut r);
                let num: f64 = r.iter().zip(&self.rhs).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
                let den: f64 = self.rhs.iter().map(|b| b * b).sum::<f64>().sqrt().max(1e-300);
                (sol, num / den)
            }
            Solver::Ldlt(s) => {
                if factorized {
                    s.factorize(&self.pattern, &self.values).map_err(|e| crate::backend::NumericalFailure(format!("{}: {e:#}", singular())))?;
                }
                s.solve(&self.pattern, &self.values, &self.rhs, 1e-13, 8)?
            }
        };
        self.matrix_changed = false;
        if !rel.is_finite() || sol.iter().any(|v| !v.is_finite()) {
            return Err(
                crate::backend::NumericalFailure(format!("step {}, t = {:.6e} s, stage solve: the velocity/pressure solution is not finite (relative residual {rel:.3e})", self.step, self.t)).into()
            );
        }
        self.last_residual = rel;
        self.x_prev = std::mem::replace(&mut self.x, sol);
        Ok(SolveInfo { relative_residual: rel, factorized })
    }
}

impl Stages for CpuFluid {
    fn backend_name(&self) -> &'static str {
        "cpu"
    }

    fn begin_step(&mut self) -> Result<()> {
        self.step += 1;
        self.t += self.problem.dt;
        if !self.particles.is_empty() {
            self.cover_particles();
        }
        let m = self.mass_factor();
        if self.factorized_for != Some(m) {
            self.matrix_changed = true;
        }
        Ok(())
    }

    fn advect(&mut self) -> Result<()> {
        if self.problem.inertia {
            self.characteristics();
        }
        Ok(())
    }

    fn assemble(&mut self) -> Result<()> {
        if self.particles.is_empty() {
            // Outlet backflow now, or in the factorized matrix, means new matrix values.
            let backflow = self.backflow_in_matrix || self.has_outlet_backflow();
            let with_matrix = self.matrix_changed || backflow;
            if self.matrix_changed {
                self.assemble_system(true, None);
            } else {
                self.assemble_rhs();
            }
            if with_matrix {
                self.matrix_changed = true;
            }
            self.apply_boundary_conditions(self.t, with_matrix);
            if with_matrix {
                self.factorized_for = Some(self.mass_factor());
            }
            return Ok(());
        }
        let m = self.mass_factor();
        if self.particle_free_for != Some(m) {
            self.assemble_particle_free_matrix();
            self.particle_free_for = Some(m);
        }
        let previously = std::mem::take(&mut self.previously_covered);
        let touched = self.reassemble_particle_elements(&previously);
        self.previously_covered = self.cover.covered_elements().to_vec();
        self.last_reassembled_fraction = touched as f64 / self.space.mesh.triangles.len() as f64;
        self.assemble_rhs();
        self.apply_boundary_conditions(self.t, true);
        self.matrix_changed = true;
        self.factorized_for = Some(m);
        Ok(())
    }

    fn rigid(&mut self) -> Result<()> {
        self.rigid_velocities();
        Ok(())
    }

    fn contact(&mut self) -> Result<()> {
        self.project_contacts()
    }

    fn correct(&mut self) -> Result<()> {
        self.impose_rigid_motion();
        Ok(())
    }

    fn move_bodies(&mut self) -> Result<()> {
        self.advance_particles();
        Ok(())
    }

    fn solve(&mut self) -> Result<SolveInfo> {
        self.solve_system()
    }

    fn time(&self) -> f64 {
        self.t
    }

    fn step_index(&self) -> usize {
        self.step
    }

    fn fields(&self) -> Result<(Vec<f64>, Vec<f64>)> {
        let nn = self.space.n_velocity_nodes();
        Ok((self.x[..2 * nn].to_vec(), self.x[2 * nn..].to_vec()))
    }
}
