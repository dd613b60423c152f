//! The fluid stages on the GPU (DESIGN.md §2, §3, §5), behind the same stage interface as the
//! CPU reference: characteristics (`trace_feet`), the right-hand side H·history + f₀ + s(t)·lift
//! by SpMV, and the saddle point by Uzawa-CG on the pressure Schur complement with inner
//! block-Jacobi PCG solves of A and the variable-coefficient Cahouet–Chabard preconditioner
//! (uzawa.rs). The matrices come from the CPU's assembly when the BDF coefficient changes
//! (tables.rs, device_step.rs); everything per step stays on the device, and only convergence
//! scalars are read back.
//!
//! With particles, rigid extraction, contact, correction and move run on the device
//! (bodies.rs). Where the device has SHADER_F64 it also covers the particles from its own
//! positions (cover.rs), adds their share of A and K onto the particle-free matrix from that
//! cover (penalized.rs), loads the history in a fixed layout of trace points (history.rs),
//! extracts the rigid motions from the cover's parts, factorizes the inner PCG's cluster blocks
//! and computes the Schur blocks from them (cluster.rs), and without a table drift makes the
//! blocks and the Cahouet–Chabard particle vertices from its own cover (cluster_tables.rs): the
//! host then exports only the particle-free tables at a particle step and covers the particles
//! for the first export, at output steps, and for a cluster beyond the device's limits. With a
//! drift (`table_drift`) the host covers them and keeps its tables until a particle has moved
//! further than the margin its cover grew them by, which the device measures (`table_drift`
//! in bodies.wgsl, one scalar read back). Elsewhere the host assembles and uploads the step's
//! operators.

mod device_step;
mod tables;
mod uzawa;

use super::bodies::{DeviceBodies, RigidParts};
use super::cluster_tables::DeviceClusterTables;
use super::contact::DeviceProjection;
use super::cover::DeviceCover;
use super::history::HistoryMesh;
use super::kernels::Dispatch;
use super::laplacian::DeviceLaplacian;
use super::locate::{MeshBuffers, MeshTables};
use super::multigrid::DeviceHierarchy;
use super::ops::run;
use super::pcg::{DeviceCsr, Pcg};
use super::penalized::PenalizedMesh;
use super::refine::Refinement;
use super::{Gpu, Kernels};
use crate::backend::{SolveInfo, Stages};
use crate::cpu::CpuFluid;
use crate::memory::Footprint;
use crate::problem::{Problem, TimeMode};
use anyhow::{bail, Context, Result};
use device_step::{DeviceBase, DeviceLoads};
use tables::KeptTables;

/// Slots of the outer scalar buffer beyond CG's own (twins::slot).
const RAMP: usize = 6;
const ONE: usize = 7;

/// Solver settings of the GPU step.
#[derive(Clone, Copy, Debug)]
pub struct GpuSolverSettings {
    /// Inner A solves: true relative residual. In f32 a penalized A's solves stall at a floor
    /// that grows as 1/ε (the iterate's own rounding; on the 20-disk block 1.0e-3, 1.2e-2 and
    /// 0.11 at ε = 1e-3, 1e-4, 1e-5); a stalled solve ends there (pcg.rs) and the outer
    /// iteration goes on.
    pub inner_tol: f64,
    /// Outer Uzawa-CG: continuity residual relative to its initial size. Each correction only
    /// needs to shrink the f64 residual: on the penalized channel at 48×16 cells, ε = 1e-6,
    /// 1e-2 / 1e-3 (outer / inner) took 58 outer and 1,240 inner iterations over 4 refinements
    /// where 1e-3 / 1e-4 took 85 and 3,620 (lavapipe, the same final residual).
    pub outer_tol: f64,
    /// The Cahouet–Chabard preconditioner's Laplacian: one smoothed-aggregation V-cycle
    /// (multigrid.rs), where the Laplacian coarsens; else (or with `false`) a Jacobi-PCG solve.
    pub laplacian_multigrid: bool,
    /// With the device's assembly, the device makes the Laplacian's values each step from the
    /// elements it covers (laplacian.rs); else the host's export computes them.
    pub device_laplacian: bool,
    /// l1-Jacobi sweeps on each side of the V-cycle's coarse corrections. Two cost a few
    /// pressure-sized SpMVs more per Uzawa iteration than one, against its ten velocity-sized
    /// inner iterations, and save Uzawa iterations (measured before the Schur blocks): 50
    /// coupled 20-disk GPU steps took 1,277 with two, 1,364 with one (1,221 with the Jacobi-PCG
    /// Laplacian at 1e-2); 8 disks at pipe-100's h = R/3 over two steps 149 / 160 with two,
    /// 141 / 167 with one.
    pub laplacian_sweeps: usize,
    /// The Jacobi-PCG Laplacian solve's true relative residual. Before the V-cycle it dominated
    /// the step's PCG iterations: on 8 disks at pipe-100's h = R/3 (lavapipe, two steps) 1e-3
    /// took 12,650 and 14,290 Laplacian iterations beside 148 and 160 Uzawa, 1e-2 takes 7,200
    /// and 6,910 with 150 and 156 (the same inner counts and residuals); 1e-1 took 3,280 and
    /// 4,090 but 140 and 181 Uzawa.
    pub laplacian_tol: f64,
    pub inner_max_iter: usize,
    pub outer_max_iter: usize,
    /// Iterations between convergence read-backs of the inner solves.
    pub check_every: usize,
    /// Block Jacobi over connected clusters of penalized elements for A (else point Jacobi).
    pub block_jacobi: bool,
    /// With block Jacobi: the Cahouet–Chabard mass term over each cluster's particle (and
    /// obstacle) vertices by the inverse of the dense Schur estimate B Â⁻¹ Bᵀ there (built on
    /// the device, cluster.rs, or by the host where it inverts the blocks,
    /// cpu/schur_blocks.rs), not by its diagonal (or the μ-scaled mass). With exact solves (`pipeflow bench saddle`) it keeps the outer count flat:
    /// 19–22 iterations on the 20-disk scene at 25×10 to 100×40 cells and ε = 1e-2 and 1e-4,
    /// where the diagonal takes 23–69 and 30–200.
    pub schur_blocks: bool,
    /// The blocks' inverses and the Schur diagonal from them computed on the device
    /// (cluster.wgsl, where it has SHADER_F64), else on the host and uploaded.
    pub device_blocks: bool,
    /// With the device's blocks: the inner PCG applies them through their f32 band factors
    /// (two triangular sweeps, band_solve.wgsl) instead of their dense inverses, which it reads
    /// 3.4 times less (pipe-100: 5.6M band entries against 19.1M); the inverses are still made
    /// for ŝ and the Schur blocks.
    pub band_factors: bool,
    /// The particles' share of A and K assembled on the device (penalized.wgsl) onto the
    /// particle-free matrix, where it factorizes the blocks and refines on the device.
    pub device_assembly: bool,
    /// With the device's assembly, the particles covered on the device too (cover.wgsl), from
    /// its own positions, for the assembly and the history's load.
    pub device_cover: bool,
    /// Iterative refinement: the f64 residual target relative to the right-hand side, the most
    /// f32 correction solves per step, and whether the f64 residual runs on the device where it
    /// has SHADER_F64 (else on the host, with a read-back per refinement).
    pub refine_tol: f64,
    pub max_refinements: usize,
    pub device_refinement: bool,
    /// The most f64 values of the system matrix in one storage binding (None: as many as the
    /// adapter's limit allows; tests set a few to split a small system over two bindings).
    pub system_binding_values: Option<usize>,
    /// Steady solves: the smallest relative nonlinear residual asked for (N(u) is f32), the
    /// pseudo-time step of the preconditioner in cells at the inflow speed, and the most
    /// iterations (each one f32 solve; the scene's Newton limit is for Newton's method).
    pub steady_floor: f64,
    pub steady_cfl: f64,
    pub steady_max_iter: usize,
    /// Steady solves: the tolerances of each correction's Uzawa-CG and inner PCG. Loose: the
    /// next iterate's residual is exact, and on the DFG channel at 44×8 cells 1e-1 / 1e-2 took
    /// 134 corrections and 8,560 PCG iterations where 1e-2 / 1e-3 took 130 and 27,950
    /// (3e-1 / 1e-2: 168 and 8,540).
    pub steady_outer_tol: f64,
    pub steady_inner_tol: f64,
    /// With the device's cover: how far the particles may move (in the smallest element size)
    /// before the host covers them again and remakes the preconditioners' tables
    /// (the clusters of the blocks, the Cahouet–Chabard tables, the Schur vertices). Until then
    /// the device's own cover sets the matrix, the history load and the rigid parts each step,
    /// and the device factorizes the blocks of the current matrix over the earlier clusters:
    /// only the preconditioner lags, and the particles are not read back. The host's cover
    /// grows the disks by that margin, so that the clusters hold every element a particle
    /// covers until then (without it 20 disks at h ≈ R took 16 times the inner iterations):
    /// larger blocks, more device work. On lavapipe that costs more than it saves (24 steps
    /// of 20 disks at pipe-100's h = R/3: 0 / 0.25 / 0.5 made the tables at 24 / 17 / 10
    /// steps, in 309 / 353 / 620 s, with 607 / 583 / 584 Uzawa iterations); it is for a
    /// hardware GPU at scale, where the host's share bounds the step. 0 (the default, the
    /// scene's `solver.gpu_table_drift`): every step.
    pub table_drift: f64,
    /// With the device's cover and no drift margin, the device makes the block-Jacobi blocks
    /// and marks the Cahouet–Chabard particle vertices from it (cluster_tables.wgsl), then
    /// gives each unknown its group and row (dof_tables.wgsl): the host groups the blocks and,
    /// once its first export's layout says the device makes the
    /// Laplacian, covers the particles no more (the positions are not read back). A cluster
    /// beyond the device's limits has the host cover them and make that step's blocks.
    pub device_clusters: bool,
    /// The most unknowns of a block the device makes (cpu::MAX_BLOCK, the host's; tests lower
    /// it to take the host's path).
    pub device_block_rows: usize,
}

impl Default for GpuSolverSettings {
    fn default() -> Self {
        GpuSolverSettings {
            inner_tol: 1e-3,
            outer_tol: 1e-2,
            laplacian_multigrid: true,
            device_laplacian: true,
            laplacian_sweeps: 2,
            laplacian_tol: 1e-2,
            inner_max_iter: 20_000,
            outer_max_iter: 400,
            check_every: 10,
            block_jacobi: true,
            schur_blocks: true,
            device_blocks: true,
            band_factors: false,
            device_assembly: true,
            device_cover: true,
            refine_tol: 1e-9,
            max_refinements: 12,
            device_refinement: true,
            system_binding_values: None,
            steady_floor: 1e-7,
            steady_cfl: 4.0,
            steady_max_iter: 400,
            steady_outer_tol: 1e-1,
            steady_inner_tol: 1e-2,
            table_drift: 0.0,
            device_clusters: true,
            device_block_rows: crate::cpu::MAX_BLOCK,
        }
    }
}

/// What the last solve did.
#[derive(Clone, Copy, Debug, Default)]
pub struct UzawaReport {
    pub outer_iterations: usize,
    pub inner_iterations: usize,
    pub laplacian_iterations: usize,
    /// V-cycles applied to the Laplacian (one per preconditioning, with multigrid).
    pub laplacian_cycles: usize,
    /// f32 correction solves of the iterative refinement, and whether its f64 residual ran on
    /// the device (SHADER_F64) or on the host.
    pub refinements: usize,
    pub on_device: bool,
    /// Wall seconds in the refinement's own work (f64 residuals, their norms, updates) and in
    /// the f32 correction solves.
    pub refinement_seconds: f64,
    pub correction_seconds: f64,
    /// ‖rhs − K x‖ / ‖rhs‖ of the whole saddle point, from the f64 iterate and matrix.
    pub true_relative_residual: f64,
}

/// The device operators and dispatch lists of one BDF coefficient.
pub(super) struct DeviceStep {
    mass_factor: f64,
    pcg_a: Pcg,
    pcg_l: Option<Pcg>,
    pub(super) outer: wgpu::Buffer,
    check: wgpu::Buffer,
    /// Where the outer and check scalars come back, reused by every outer iteration.
    staging: wgpu::Buffer,
    advect: Vec<Dispatch>,
    pub(super) assemble: Vec<Dispatch>,
    /// The velocity part of the right-hand side the assembly writes.
    pub(super) rhs_v: wgpu::Buffer,
    start: Vec<Dispatch>,
    after_first_solve: Vec<Dispatch>,
    first_direction: Vec<Dispatch>,
    direction_rhs: Vec<Dispatch>,
    update: Vec<Dispatch>,
    next_direction: Vec<Dispatch>,
    precondition_before: Vec<Dispatch>,
    precondition_after: Vec<Dispatch>,
    /// ‖rhs‖² into check slots 2 + 3, ‖corr‖² into 0 + 1.
    pub(super) rhs_norm: Vec<Dispatch>,
    pub(super) correction_norm: Vec<Dispatch>,
    keep_previous: Vec<Dispatch>,
    /// Whether the preconditioner applies the Laplacian's V-cycle (else its PCG, or nothing).
    multigrid: bool,
    /// The Cahouet–Chabard Laplacian the preconditioner applies.
    laplacian: Option<DeviceCsr>,
    /// The Schur blocks' pressure blocks, rows and largest block (0 without).
    schur_blocks: (usize, usize, usize),
}

pub struct GpuFluid {
    pub gpu: Gpu,
    pub kernels: Kernels,
    pub settings: GpuSolverSettings,
    pub(super) host: CpuFluid,
    pub(super) nv: usize,
    pub(super) np: usize,
    pub(super) u: wgpu::Buffer,
    u_prev: wgpu::Buffer,
    pub(super) p: wgpu::Buffer,
    tables: MeshTables,
    mesh: MeshBuffers,
    pub(super) device_step: Option<DeviceStep>,
    pub(super) refinement: Option<Refinement>,
    /// The particle stages, and each slot's particle as it started (id, radius, density).
    bodies: Option<DeviceBodies>,
    initial: Vec<crate::particles::Particle>,
    /// The device slot of each host particle, and the step of each slot's last logged removal
    /// (a re-injected particle leaves again later: 0 until its first).
    slots: Vec<usize>,
    logged: Vec<u32>,
    pub step: usize,
    pub t: f64,
    pub last: UzawaReport,
    /// Blocks of the last device factorization that were not positive definite (point Jacobi
    /// on their rows instead).
    pub last_block_failures: u32,
    /// The fixed tables of the device's assembly of the particles' share and of its history
    /// load, made at their first use, and the particle-free matrices it starts from.
    penalized_mesh: Option<PenalizedMesh>,
    history_mesh: Option<HistoryMesh>,
    base: Option<DeviceBase>,
    loads: Option<DeviceLoads>,
    /// Covered elements the device assembled in the last step (0: the host assembled).
    pub last_penalized_elements: usize,
    /// The device's cover of the particles, made at its first use, and whether the last step's
    /// assembly read it (else the host's export).
    cover: Option<DeviceCover>,
    pub last_cover_on_device: bool,
    /// The covered count where this step's cover already ran (for the device's blocks).
    covered_now: Option<usize>,
    /// The device's block tables (made at their first use), and the table steps whose blocks
    /// it made.
    cluster_tables: Option<DeviceClusterTables>,
    pub device_cluster_steps: usize,
    /// The last device tables' summary (clusters, covered nodes, rows, the largest cluster's
    /// nodes and rows) and their label rounds.
    pub last_cluster_summary: Option<([u32; 5], usize)>,
    /// The Cahouet–Chabard Laplacian's multigrid hierarchy, kept while its structure is the
    /// same (None: not built, or the Laplacian did not coarsen).
    laplacian_hierarchy: Option<DeviceHierarchy>,
    /// (rows, nonzeros) of a Laplacian without a hierarchy, and why: not tried again each step.
    laplacian_uncoarsened: Option<((usize, usize), String)>,
    /// What the device makes the Laplacian's values from (made at its first use), and
    /// whether it made them in the last step.
    laplacian_maker: Option<DeviceLaplacian>,
    pub last_laplacian_on_device: bool,
    /// The host's last export of a particle step (its tables) and its blocks on the device,
    /// kept while the particles stay within `settings.table_drift` of where it covered them;
    /// the smallest element size.
    host_tables: Option<KeptTables>,
    h_min: f64,
    /// Particle steps so far, the host's exports of their tables, and the exports for which
    /// the host covered the particles itself (each reads the positions back; the others' tables
    /// come from the device's cover: `host.device_vertices`).
    pub particle_steps: usize,
    pub table_exports: usize,
    pub host_covers: usize,
    /// Seconds spent on those tables so far (the read-back, the host's cover, the export, the
    /// device's blocks where it makes them, and the blocks' listing and upload): the share a
    /// GPU step waits for. The device's cover, which the assembly reads, is not counted.
    pub host_table_seconds: f64,
}

/// The smallest relative change per step that steady marching on the GPU resolves: its fields
/// are f32 (the 44×8 DFG channel marched to 1e-6 in 92 steps on both backends; the f32 change
/// itself flickers near 1e-7).
pub const MARCH_CHANGE_FLOOR: f64 = 1e-7;

/// The host's state beside a hardware GPU, which never factorizes: 10.1 GB measured for
/// pipe-10k's 12.7M unknowns once covered (0.8 kB per unknown; its table steps peaked at
/// 22.9 GB).
const HOST_MIRROR: Footprint = Footprint { bytes_per_unknown: 800, what: "the GPU step's host mirror", instead: "use a coarser mesh" };

/// On a software adapter the device's buffers are host memory too: 2.2 kB per unknown on
/// lavapipe (0.268 GB at 123k unknowns, 1.078 GB at 487k) beside the mirror's 0.8 kB.
const SOFTWARE_ADAPTER: Footprint =
    Footprint { bytes_per_unknown: 3_000, what: "the GPU step on a software adapter (its buffers are host memory) with its host mirror", instead: "use a hardware GPU, or a coarser mesh" };

/// Whether the GPU step can run this problem, and why not.
pub fn supports(problem: &Problem) -> Result<()> {
    if matches!(problem.mode, TimeMode::SteadyNewton { .. }) && !problem.particles.is_empty() {
        bail!("the GPU's steady solve has no particles (they move); use a transient scene or --backend cpu");
    }
    if problem.contact.implicit && !problem.particles.is_empty() {
        bail!("key `contact.coupling`: \"implicit\" runs on the CPU reference only; use --backend cpu, or coupling = \"explicit\" on the GPU");
    }
    if problem.force_scale.is_some() && !problem.particles.is_empty() {
        bail!("key `forces`: the particles' hydrodynamic forces are computed by the CPU reference only; run this scene with --backend cpu, or remove [forces] for a GPU run");
    }
    if let TimeMode::SteadyMarch { tol, .. } = problem.mode {
        if tol < MARCH_CHANGE_FLOOR {
            bail!("key `time.steady_tol`: steady marching to a relative change of {tol:.1e} cannot end on the GPU, whose f32 fields resolve changes down to about {MARCH_CHANGE_FLOOR:.0e}; raise it to at least {MARCH_CHANGE_FLOOR:.0e}, or use steady_method = \"newton\" or --backend cpu");
        }
    }
    crate::cpu::StepOperators::check_problem(problem)
}

impl GpuFluid {
    pub fn new(problem: Problem, gpu: Gpu) -> Result<GpuFluid> {
        supports(&problem)?;
        let kernels = Kernels::new(&gpu)?;
        let footprint = if gpu.adapter.hardware { &HOST_MIRROR } else { &SOFTWARE_ADAPTER };
        let mut host = CpuFluid::build(problem, footprint, crate::memory::available_bytes())?;
        if matches!(host.problem.mode, TimeMode::SteadyNewton { .. }) {
            // The steady solve (steady.rs) lags the convection: its operator is Stokes.
            host.export_symmetric();
        }
        let nv = 2 * host.space.n_velocity_nodes();
        let np = host.n_dofs() - nv;
        let tables = MeshTables::new(&host.space, host.locator());
        let mesh = tables.upload(&gpu)?;
        let t = host.t;
        let initial = host.particles.clone();
        let bodies = match initial.is_empty() {
            true => None,
            false => {
                let c = host.problem.contact;
                let r_min = initial.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
                Some(DeviceBodies::new(&gpu, &kernels, &host, DeviceProjection { method: c.method, tolerance: c.tolerance * r_min, max_iter: c.max_iter, check_every: 20 })?)
            }
        };
        // The initial field (the particles' initial motion inside them).
        let u0: Vec<f32> = host.x[..nv].iter().map(|v| *v as f32).collect();
        let h_min = host.element_sizes().iter().copied().fold(f64::INFINITY, f64::min);
        let mut g = GpuFluid {
            u: gpu.upload("u", &u0)?,
            u_prev: gpu.upload("u_prev", &u0)?,
            p: gpu.zeros("p", 4 * np as u64)?,
            gpu,
            kernels,
            settings: GpuSolverSettings { table_drift: host.problem.gpu_table_drift, band_factors: host.problem.gpu_band_factors, ..GpuSolverSettings::default() },
            host,
            nv,
            np,
            tables,
            mesh,
            device_step: None,
            refinement: None,
            bodies,
            slots: (0..initial.len()).collect(),
            logged: vec![0; initial.len()],
            initial,
            step: 0,
            t,
            last: UzawaReport::default(),
            last_block_failures: 0,
            penalized_mesh: None,
            history_mesh: None,
            base: None,
            loads: None,
            last_penalized_elements: 0,
            cover: None,
            last_cover_on_device: false,
            covered_now: None,
            cluster_tables: None,
            device_cluster_steps: 0,
            last_cluster_summary: None,
            laplacian_hierarchy: None,
            laplacian_uncoarsened: None,
            laplacian_maker: None,
            last_laplacian_on_device: false,
            host_tables: None,
            h_min,
            particle_steps: 0,
            table_exports: 0,
            host_covers: 0,
            host_table_seconds: 0.0,
        };
        if let Some(b) = g.bodies.as_mut() {
            b.bind_fluid(&g.gpu, &g.kernels, &g.u);
        }
        Ok(g)
    }

    /// The host's particles from the device: those still present, in slot order, and the
    /// removals not yet logged.
    fn pull_particles(&mut self) -> Result<()> {
        let Some(b) = &self.bodies else { return Ok(()) };
        let d = b.read(&self.gpu)?;
        let dt = self.host.problem.dt;
        let h = &mut self.host;
        h.particles.clear();
        self.slots.clear();
        for (s, p0) in self.initial.iter().enumerate() {
            if d.removed[s] > self.logged[s] {
                let step = d.removed[s] as usize;
                h.removed.push((p0.id, step, self.t - (self.step - step) as f64 * dt));
                self.logged[s] = d.removed[s];
            }
            if d.shape[s][2] > 0.0 {
                let v = |a: f32| a as f64;
                h.particles.push(crate::particles::Particle { x: [v(d.shape[s][0]), v(d.shape[s][1])], v: [v(d.v[s][0]), v(d.v[s][1])], omega: v(d.omega[s]), theta: v(d.theta[s]), ..*p0 });
                self.slots.push(s);
            }
        }
        Ok(())
    }

    pub fn host(&self) -> &CpuFluid {
        &self.host
    }

    pub fn host_mut(&mut self) -> &mut CpuFluid {
        &mut self.host
    }

    /// Reads u^n, u^{n−1} and p back into the host mirror, with step and time.
    pub fn sync_host(&mut self) -> Result<()> {
        let u: Vec<f32> = self.gpu.read(&self.u, self.nv)?;
        let u_prev: Vec<f32> = self.gpu.read(&self.u_prev, self.nv)?;
        let p: Vec<f32> = self.gpu.read(&self.p, self.np)?;
        let h = &mut self.host;
        for (i, v) in u.iter().chain(&p).enumerate() {
            h.x[i] = *v as f64;
        }
        let mut prev: Vec<f64> = u_prev.iter().map(|v| *v as f64).collect();
        prev.extend(p.iter().map(|v| *v as f64));
        h.set_previous(prev);
        h.step = self.step;
        h.t = self.t;
        h.last_residual = self.last.true_relative_residual;
        self.pull_particles()?;
        // The outputs' indicator reads the host's cover, which the tables grew, left behind or
        // left to the device.
        if self.host_tables.is_some() || self.host.device_vertices {
            self.host.cover_particles();
        }
        Ok(())
    }

    /// Continues from a saved state: fields uploaded, operators rebuilt at the next step.
    pub fn restore(&mut self, s: crate::checkpoint::FluidState) -> Result<()> {
        if s.x.len() != self.nv + self.np || s.x_prev.len() != s.x.len() {
            bail!("the saved state has {} unknowns, this problem {}", s.x.len(), self.nv + self.np);
        }
        let f32s = |v: &[f64]| -> Vec<f32> { v.iter().map(|x| *x as f32).collect() };
        self.gpu.queue.write_buffer(&self.u, 0, bytemuck::cast_slice(&f32s(&s.x[..self.nv])));
        self.gpu.queue.write_buffer(&self.u_prev, 0, bytemuck::cast_slice(&f32s(&s.x_prev[..self.nv])));
        self.gpu.queue.write_buffer(&self.p, 0, bytemuck::cast_slice(&f32s(&s.x[self.nv..])));
        self.step = s.step;
        self.t = s.t;
        self.device_step = None;
        self.refinement = None;
        self.host_tables = None;
        self.host.restore(s)?;
        if let Some(b) = &self.bodies {
            let slot_of: std::collections::HashMap<usize, usize> = self.initial.iter().enumerate().map(|(s, p)| (p.id, s)).collect();
            self.slots = self.host.particles.iter().map(|p| slot_of[&p.id]).collect();
            // Slots the saved state no longer holds were removed, and logged, before it; the
            // removals of the others before it are logged too.
            let before = self.step.max(1) as u32;
            self.logged = vec![before; self.initial.len()];
            b.restore(&self.gpu, &self.host.particles, &self.slots, before);
        }
        Ok(())
    }

    /// The solver, and what its last solve did (for the run summary).
    pub fn solver_description(&self) -> String {
        let place = if self.last.on_device { "device" } else { "host" };
        let a = match (self.settings.block_jacobi, self.host.device_blocks) {
            (false, _) => "Jacobi-PCG".to_string(),
            (true, false) if self.last_block_failures > 0 => format!("block-Jacobi-PCG (blocks inverted on the host, {} Schur blocks left to their diagonal)", self.last_block_failures),
            (true, false) => "block-Jacobi-PCG (blocks inverted on the host)".to_string(),
            (true, true) => {
                let applied = if self.settings.band_factors { ", applied through their band factors, ŝ from their columns" } else { "" };
                match self.last_block_failures {
                    0 => format!("block-Jacobi-PCG (blocks factorized on the device{applied})"),
                    n => format!("block-Jacobi-PCG (blocks factorized on the device{applied}, {n} velocity or Schur blocks left to their diagonal)"),
                }
            }
        };
        let assembly = match self.last_penalized_elements {
            0 => String::new(),
            n => format!(
                "; the particles' share of A and K and the history load assembled on the device ({n} covered elements last step, covered on the {})",
                if self.last_cover_on_device { "device" } else { "host" }
            ),
        };
        let blocks = match self.schur_block_shape() {
            (0, _, _) => String::new(),
            (n, rows, largest) => format!(", its mass term by {n} Schur blocks over {rows} particle and obstacle vertices (largest {largest})"),
        };
        let clusters = match self.last_cluster_summary {
            Some((s, rounds)) => format!(" (last: {} clusters, the largest {} unknowns, {rounds} label rounds)", s[0], s[4]),
            None => String::new(),
        };
        let tables = match self.particle_steps {
            0 => String::new(),
            n => format!("; the host exported the preconditioners' tables at {} of {n} steps (again once the particles moved {} smallest elements), in {:.3} s in all, covering the particles itself at {} of them; the device made the block-Jacobi blocks at {} of them{clusters}", self.table_exports, self.settings.table_drift, self.host_table_seconds, self.host_covers, self.device_cluster_steps),
        };
        format!("f64 iterative refinement (residuals on the {place}) of f32 Uzawa-CG corrections on the pressure (Cahouet–Chabard, its Laplacian by {}{blocks}) with {a} for A; last step {} refinements, {} Uzawa and {} inner PCG iterations{assembly}{tables}", self.laplacian_description(), self.last.refinements, self.last.outer_iterations, self.last.inner_iterations)
    }

    /// The last step's Schur blocks: how many, over how many vertices, the largest (zeros
    /// without).
    pub fn schur_block_shape(&self) -> (usize, usize, usize) {
        self.device_step.as_ref().map_or((0, 0, 0), |d| d.schur_blocks)
    }

    /// Where the device holds K's f64 values: how many are in the first of the two bindings,
    /// of how many (None: the host refines).
    pub fn system_split(&self) -> Option<(usize, usize)> {
        let values = &self.refinement.as_ref()?.device_system()?.values;
        Some((values.split as usize, values.len))
    }

    /// The values of this step's Cahouet–Chabard Laplacian, read back (tests and checks).
    pub fn laplacian_values(&self) -> Result<Option<Vec<f32>>> {
        let Some(l) = self.device_step.as_ref().and_then(|d| d.laplacian.as_ref()) else { return Ok(None) };
        let nonzeros = self.host.laplacian_structure_nonzeros().context("a Laplacian on the device has a host structure")?;
        Ok(Some(self.gpu.read(&l.values, nonzeros)?))
    }

    /// Read-backs from its device so far (each waits for the queue to drain).
    pub fn read_backs(&self) -> u64 {
        self.gpu.read_backs()
    }

    /// The most device memory its buffers held at once so far (bytes).
    pub fn peak_buffer_bytes(&self) -> u64 {
        self.gpu.peak_buffer_bytes()
    }

    /// Bytes of buffers its device has made so far.
    pub fn made_buffer_bytes(&self) -> u64 {
        self.gpu.made_buffer_bytes()
    }

    pub fn adapter_name(&self) -> &str {
        &self.gpu.adapter.name
    }

    /// The Laplacian's part of the solver description.
    fn laplacian_description(&self) -> String {
        let made = match self.last_laplacian_on_device {
            true => ", its values made on the device from the covered elements each step",
            false => "",
        };
        let solver = match (&self.laplacian_hierarchy, self.last.laplacian_cycles) {
            (Some(h), cycles) if cycles > 0 => {
                let sweeps = h.sweeps;
                let h = &h.hierarchy;
                format!(
                    "one smoothed-aggregation V-cycle ({} levels, {} to {} rows, operator complexity {:.2}, {sweeps} l1-Jacobi sweeps a side; {cycles} cycles last step)",
                    h.depth(),
                    h.rows(0),
                    h.rows(h.depth() - 1),
                    h.operator_complexity()
                )
            }
            _ => {
                let why = self.laplacian_uncoarsened.as_ref().map_or(String::new(), |u| format!("; {}", u.1));
                format!("Jacobi-PCG to {:.0e} ({} iterations last step{why})", self.settings.laplacian_tol, self.last.laplacian_iterations)
            }
        };
        format!("{solver}{made}")
    }
}

impl Stages for GpuFluid {
    fn backend_name(&self) -> &'static str {
        "gpu"
    }

    fn begin_step(&mut self) -> Result<()> {
        self.step += 1;
        self.t += self.host.problem.dt;
        self.choose_block_export();
        if self.bodies.is_some() {
            // The penalized operators follow the particles: covered on the device where it can
            // (its assembly, history load and rigid parts: prepare), and on the host for the
            // preconditioners' tables when those are due.
            self.particle_steps += 1;
            // The device's cover gives every table once the layout says the device makes the
            // Laplacian (not known before the first export).
            let h = &self.host;
            self.host.device_vertices = h.device_clusters && h.device_laplacian && h.laplacian_fits_device() == Some(true);
            if !self.host.device_vertices && !self.host_tables_hold()? {
                let clock = std::time::Instant::now();
                self.cover_on_host(self.table_margin())?;
                self.host_tables = None;
                self.bodies.as_ref().expect("a particle scene").mark_tables(&self.gpu);
                self.host_table_seconds += clock.elapsed().as_secs_f64();
            }
            self.device_step = None;
            self.refinement = None;
        }
        self.prepare()?;
        if let Some(b) = self.bodies.as_mut() {
            match (self.last_cover_on_device, &self.cover) {
                (true, Some(c)) => b.bind_parts(&self.gpu, &self.kernels, [&c.rigid_start, &c.rigid_elem, &c.rigid_moments, &c.rigid_corners], &self.u, &self.mesh.tri_nodes),
                _ => b.set_parts(&self.gpu, &self.kernels, &RigidParts::from_host(&self.host, &self.slots, self.initial.len()), &self.u, &self.mesh.tri_nodes)?,
            }
        }
        Ok(())
    }

    fn advect(&mut self) -> Result<()> {
        if self.host.problem.inertia {
            let d = self.device_step.as_ref().expect("prepared");
            run(&self.gpu, &self.kernels, &[&d.advect]);
        }
        Ok(())
    }

    fn assemble(&mut self) -> Result<()> {
        self.write_inflow_ramp();
        let d = self.device_step.as_ref().expect("prepared");
        run(&self.gpu, &self.kernels, &[&d.assemble]);
        Ok(())
    }

    fn solve(&mut self) -> Result<SolveInfo> {
        self.last = self.solve_refined()?;
        self.gpu.check()?;
        Ok(SolveInfo { relative_residual: self.last.true_relative_residual, factorized: false })
    }

    fn rigid(&mut self) -> Result<()> {
        if let Some(b) = &self.bodies {
            b.rigid(&self.gpu, &self.kernels);
        }
        Ok(())
    }

    fn contact(&mut self) -> Result<()> {
        let Some(b) = self.bodies.as_mut() else { return Ok(()) };
        let (step, t) = (self.step, self.t);
        let report = b.project(&self.gpu, &self.kernels).map_err(|e| e.context(format!("step {step}, t = {t:.6e} s, stage contact, field particle velocities")))?;
        if !report.converged {
            let r_min = self.initial.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
            return Err(report.not_converged(self.step, self.t, r_min));
        }
        self.host.last_contact = report;
        Ok(())
    }

    fn correct(&mut self) -> Result<()> {
        if let Some(b) = &self.bodies {
            b.correct(&self.gpu, &self.kernels);
        }
        Ok(())
    }

    fn move_bodies(&mut self) -> Result<()> {
        if let Some(b) = self.bodies.as_mut() {
            b.advance(&self.gpu, &self.kernels, self.step);
        }
        Ok(())
    }

    fn settle(&self) -> Result<()> {
        self.gpu.wait()
    }

    fn time(&self) -> f64 {
        self.t
    }

    fn step_index(&self) -> usize {
        self.step
    }

    fn fields(&self) -> Result<(Vec<f64>, Vec<f64>)> {
        let u: Vec<f32> = self.gpu.read(&self.u, self.nv)?;
        let p: Vec<f32> = self.gpu.read(&self.p, self.np)?;
        Ok((u.iter().map(|v| *v as f64).collect(), p.iter().map(|v| *v as f64).collect()))
    }
}
