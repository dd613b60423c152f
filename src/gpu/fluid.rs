//! The fluid stages on the GPU (DESIGN.md §2, §3, §5), behind the same stage interface as the
//! CPU reference: characteristics (`trace_feet`), the right-hand side H·history + f₀ + s(t)·lift
//! by SpMV, and the saddle point by Uzawa-CG on the pressure Schur complement with inner
//! Jacobi-PCG solves of A and the variable-coefficient Cahouet–Chabard preconditioner. The
//! matrices come from the CPU's assembly when the BDF coefficient changes (twice per run);
//! everything per step stays on the device, and only convergence scalars are read back.
//!
//! With particles, rigid extraction, contact, correction and move run on the device
//! (bodies.rs). Where the device has SHADER_F64 it also covers the particles from its own
//! positions (cover.rs), adds their share of A and K onto the particle-free matrix from that
//! cover (penalized.rs), loads the history in a fixed layout of trace points (history.rs),
//! extracts the rigid motions from the cover's parts, factorizes the inner PCG's cluster blocks
//! and computes the Schur diagonal from them (cluster.rs). The host still covers the particles
//! too (without subdivision), from the particle state it reads back, for each block's unknowns
//! and band and the Cahouet–Chabard tables: each step, or (`table_drift`) only once a particle
//! has moved further than the margin its cover grew them by, which the device measures
//! (`table_drift` in bodies.wgsl, one scalar read back). Elsewhere the host assembles and
//! uploads the step's operators.

use super::backflow::DeviceBackflow;
use super::bodies::{DeviceBodies, RigidParts};
use super::cover::{CoverParticles, CoverSetup, DeviceCover};
use super::cluster::{ClusterLayout, DeviceListed, DeviceSchur};
use super::cluster_tables::{fits, DeviceClusterTables, Structures, TablesMesh};
use super::contact::DeviceProjection;
use super::kernels::Dispatch;
use super::laplacian::{DeviceLaplacian, LaplacianTargets};
use super::locate::{MeshBuffers, MeshTables};
use super::ops::{run, Ops};
use super::aggregation::Hierarchy;
use super::multigrid::DeviceHierarchy;
use super::pcg::{reduction_slices, DeviceCsr, Pcg};
use super::penalized::{DevicePenalized, PenalizedMesh, PenalizedTargets};
use super::history::{DeviceHistory, HistoryMesh, HistoryScales};
use super::buffers::{f64_per_binding, SplitValues};
use super::refine::{DeviceSystem, RefineBuffers, Refinement};
use super::twins::slot;
use super::{Gpu, Kernels};
use crate::backend::{SolveInfo, Stages};
use crate::cpu::{CpuFluid, Csr32};
use crate::problem::{Problem, TimeMode};
use anyhow::{bail, Context, Result};
use std::sync::Arc;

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
        GpuSolverSettings { inner_tol: 1e-3, outer_tol: 1e-2, laplacian_multigrid: true, device_laplacian: true, laplacian_sweeps: 2, laplacian_tol: 1e-2, inner_max_iter: 20_000, outer_max_iter: 400, check_every: 10, block_jacobi: true, schur_blocks: true, device_blocks: true, device_assembly: true, device_cover: true, refine_tol: 1e-9, max_refinements: 12, device_refinement: true, system_binding_values: None, steady_floor: 1e-7, steady_cfl: 4.0, steady_max_iter: 400, steady_outer_tol: 1e-1, steady_inner_tol: 1e-2, table_drift: 0.0, device_clusters: true, device_block_rows: crate::cpu::MAX_BLOCK }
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

/// A host export and its blocks on the device, for the steps that keep them.
struct KeptTables {
    ops: crate::cpu::StepOperators,
    layout: ClusterLayout,
}

/// The particle-free system (structure and f64 values) and its blocks A, Bᵀ, B on the device,
/// for the host's split `system` of them.
struct DeviceBase {
    system: Arc<Csr32>,
    a: DeviceCsr,
    bt: DeviceCsr,
    b: DeviceCsr,
    k: DeviceSystem,
    /// A's inverse diagonal (the particle-free one: the assembly rewrites the rows it touches).
    inv_diag: wgpu::Buffer,
    /// The step's A values, K and inverse diagonal, which the assembly adds the particles'
    /// share to: made once, refilled from the particle-free ones at each particle step
    /// (pipe-10k: about 4 GB not made again per step).
    step_copy: (wgpu::Buffer, DeviceSystem, wgpu::Buffer),
}

impl DeviceBase {
    fn upload(gpu: &Gpu, ops: &crate::cpu::StepOperators, per_binding: usize) -> Result<DeviceBase> {
        let k = DeviceSystem::upload(gpu, &ops.system.row_ptr, &ops.system.col_idx, &ops.system_f64, per_binding)?;
        let (a, inv_diag) = (upload_csr(gpu, &ops.a)?, gpu.upload("inv_diag", &ops.a.inverse_diagonal())?);
        let step_copy = (gpu.duplicate("A values", &a.values)?, k.duplicate(gpu)?, gpu.duplicate("inv_diag", &inv_diag)?);
        Ok(DeviceBase { system: ops.system.clone(), a, bt: upload_csr(gpu, &ops.bt)?, b: upload_csr(gpu, &ops.b)?, k, inv_diag, step_copy })
    }

    /// The step's copies, refilled with the particle-free values (in queue order: after every
    /// use by the step before).
    fn refilled(&self, gpu: &Gpu) -> (DeviceCsr, DeviceSystem, wgpu::Buffer) {
        let (a_values, k, inv_diag) = &self.step_copy;
        gpu.copy(&self.a.values, a_values);
        k.values.copy_from(gpu, &self.k.values);
        gpu.copy(&self.inv_diag, inv_diag);
        (DeviceCsr { values: a_values.clone(), ..self.a.clone() }, k.clone(), inv_diag.clone())
    }
}

/// The right-hand side's fixed part f₀ and the inflow lift on the device, kept while the
/// host's export shares them (particle-free where the device loads the history: pipe-10k's
/// 100 MB, 2 × 12.7M floats, not uploaded again per table step).
struct DeviceLoads {
    rhs_fixed: Arc<Vec<f32>>,
    inflow_lift: Arc<Vec<f32>>,
    fixed: (wgpu::Buffer, wgpu::Buffer),
    lift_p: wgpu::Buffer,
    /// The velocity rows' lift, and the step's copy the device's assembly adds the particles'
    /// share to.
    lift_v: (wgpu::Buffer, wgpu::Buffer),
}

impl DeviceLoads {
    fn upload(gpu: &Gpu, ops: &crate::cpu::StepOperators, nv: usize) -> Result<DeviceLoads> {
        let lift_v = gpu.upload("lift v", &ops.inflow_lift[..nv])?;
        Ok(DeviceLoads {
            rhs_fixed: ops.rhs_fixed.clone(),
            inflow_lift: ops.inflow_lift.clone(),
            fixed: (gpu.upload("rhs fixed v", &ops.rhs_fixed[..nv])?, gpu.upload("rhs fixed p", &ops.rhs_fixed[nv..])?),
            lift_p: gpu.upload("lift p", &ops.inflow_lift[nv..])?,
            lift_v: (gpu.duplicate("lift v step", &lift_v)?, lift_v),
        })
    }

    fn holds(&self, ops: &crate::cpu::StepOperators) -> bool {
        Arc::ptr_eq(&self.rhs_fixed, &ops.rhs_fixed) && Arc::ptr_eq(&self.inflow_lift, &ops.inflow_lift)
    }

    /// The step's velocity lift, refilled (in queue order: after every use by the step before).
    fn refilled_lift(&self, gpu: &Gpu) -> wgpu::Buffer {
        let (step, pristine) = &self.lift_v;
        gpu.copy(pristine, step);
        step.clone()
    }
}

fn upload_csr(gpu: &Gpu, m: &Csr32) -> Result<DeviceCsr> {
    DeviceCsr::upload(gpu, &m.row_ptr, &m.col_idx, &m.values)
}

/// The smallest relative change per step that steady marching on the GPU resolves: its fields
/// are f32 (the 44×8 DFG channel marched to 1e-6 in 92 steps on both backends; the f32 change
/// itself flickers near 1e-7).
pub const MARCH_CHANGE_FLOOR: f64 = 1e-7;

/// Whether the GPU step can run this problem, and why not.
pub fn supports(problem: &Problem) -> Result<()> {
    if matches!(problem.mode, TimeMode::SteadyNewton { .. }) && !problem.particles.is_empty() {
        bail!("the GPU's steady solve has no particles (they move); use a transient scene or --backend cpu");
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
        let mut host = CpuFluid::new(problem)?;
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
            settings: GpuSolverSettings { table_drift: host.problem.gpu_table_drift, ..GpuSolverSettings::default() },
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
            (true, true) if self.last_block_failures > 0 => format!("block-Jacobi-PCG (blocks factorized on the device, {} velocity or Schur blocks left to their diagonal)", self.last_block_failures),
            (true, true) => "block-Jacobi-PCG (blocks factorized on the device)".to_string(),
        };
        let assembly = match self.last_penalized_elements {
            0 => String::new(),
            n => format!("; the particles' share of A and K and the history load assembled on the device ({n} covered elements last step, covered on the {})", if self.last_cover_on_device { "device" } else { "host" }),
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

    /// The BDF coefficient over Δt of the step about to be solved (as the CPU's).
    fn mass_factor(&self) -> f64 {
        let p = &self.host.problem;
        if !p.inertia || matches!(p.mode, TimeMode::SteadyNewton { .. }) {
            0.0
        } else if p.scheme == crate::problem::Scheme::Bdf2 && self.step >= 2 {
            1.5 / p.dt
        } else {
            1.0 / p.dt
        }
    }

    /// Builds the device operators when the step's BDF coefficient changes.
    pub(super) fn prepare(&mut self) -> Result<()> {
        if self.device_step.as_ref().is_some_and(|d| d.mass_factor == self.mass_factor()) {
            return Ok(());
        }
        // begin_step dropped the host's tables where they no longer hold.
        let kept = self.host_tables.take();
        let fresh = kept.is_none();
        let KeptTables { ops, layout } = match kept {
            Some(t) => t,
            None => {
                let clock = std::time::Instant::now();
                let ops = self.host.step_operators(self.step)?;
                let (ops, step_seconds, device_summary) = self.with_device_blocks(ops)?;
                let layout = self.cluster_layout(&ops, device_summary)?;
                if self.bodies.is_some() {
                    self.table_exports += 1;
                    self.host_table_seconds += clock.elapsed().as_secs_f64() - step_seconds;
                }
                KeptTables { ops, layout }
            }
        };
        // The device's cover is checked against the host's where both cover the same disks.
        self.build_device_step(&ops, &layout, &ops, fresh && self.table_margin() == 0.0)?;
        if self.bodies.is_some() && self.table_margin() > 0.0 {
            self.host_tables = Some(KeptTables { ops, layout });
        }
        Ok(())
    }

    /// The particle-free matrices of `solve` on the device (the old ones dropped first: both at
    /// once would raise the device's peak).
    fn upload_base(&mut self, solve: &crate::cpu::StepOperators) -> Result<()> {
        if !self.base.as_ref().is_some_and(|d| Arc::ptr_eq(&d.system, &solve.system)) {
            self.base = None;
            let (gpu, per_binding) = (&self.gpu, f64_per_binding(&self.gpu, self.settings.system_binding_values));
            self.base = Some(gpu.outside_step(|| DeviceBase::upload(gpu, solve, per_binding))?);
        }
        Ok(())
    }

    /// The particles read back and covered on the host, grown by `margin` (the drift its
    /// tables hold for), so that every element a particle covers until then is in a cluster (a
    /// block that holds part of a penalized element fails: 20 disks at h ≈ R took 16 times the
    /// inner iterations).
    fn cover_on_host(&mut self, margin: f64) -> Result<()> {
        self.pull_particles()?;
        self.host.cover_particles_grown(margin);
        self.host_covers += 1;
        Ok(())
    }

    /// `ops` with the tables the device makes from its cover, where the export left them out
    /// (`host.device_clusters`): the blocks, and with `host.device_vertices` the particle
    /// vertices (else they are checked against the export's). The cover runs here, before the
    /// layout lists the blocks, and the step's assembly reads that cover. The host covers the
    /// particles and makes the blocks where a cluster is beyond the device's limits. Also
    /// returns the seconds of that cover and of the particle-free matrices' upload (the step's
    /// own work, run early, not the tables'), and the tables' summary where the blocks are the
    /// device's.
    fn with_device_blocks(&mut self, mut ops: crate::cpu::StepOperators) -> Result<(crate::cpu::StepOperators, f64, Option<[u32; 5]>)> {
        let Some(pen) = ops.penalized.as_ref().filter(|_| self.host.device_clusters) else { return Ok((ops, 0.0, None)) };
        let from_device = self.host.device_vertices;
        let clock = std::time::Instant::now();
        self.upload_base(&ops)?;
        let (gpu, k) = (&self.gpu, &self.kernels);
        let bodies = self.bodies.as_ref().context("a particle scene has device bodies")?;
        // No drift margin here. Where the host covered, it did so where the device holds the
        // particles (the counts must agree); elsewhere its last count only sizes the cover.
        let covered = cover_on_device(&mut self.cover, gpu, k, &self.host, &self.initial, bodies, (pen.covered, !from_device), ops.mass_factor)?;
        let step_seconds = clock.elapsed().as_secs_f64();
        self.covered_now = Some(covered);
        if covered == 0 {
            return Ok((ops, step_seconds, None));
        }
        let patch = ops.schur_patch.as_ref().context("the device's blocks go with the device's factorization")?;
        if !self.cluster_tables.as_ref().is_some_and(|t| t.holds(&patch.dirichlet)) {
            let (place_node, node_place) = self.host.nodes_along_x();
            self.cluster_tables = None;
            let mesh = TablesMesh { tri_nodes: &self.mesh.tri_nodes, n_vertices: self.np, dirichlet: &patch.dirichlet, place_node, node_place };
            self.cluster_tables = Some(DeviceClusterTables::new(gpu, &mesh)?);
        }
        let (tables, cover, a) = (self.cluster_tables.as_mut().expect("made above"), self.cover.as_ref().expect("covered above"), &self.base.as_ref().expect("uploaded above").a);
        let max_rows = self.settings.device_block_rows.min(crate::cpu::MAX_BLOCK);
        let b = &self.base.as_ref().expect("uploaded above").b;
        let summary = tables.run(gpu, k, (&cover.slot_elements, &cover.slot_particle), covered, Structures { a: (&a.row_ptr, &a.col_idx), b: (&b.row_ptr, &b.col_idx) }, max_rows)?;
        self.last_cluster_summary = Some((summary, tables.rounds));
        let vertices = tables.particle_vertices(gpu)?;
        match from_device {
            true => ops.mark_particle_vertices(&vertices)?,
            false => {
                let listed: Vec<u32> = patch.mass_inverse.iter().map(|p| p[0]).collect();
                let device: Vec<u32> = vertices.iter().copied().filter(|&i| Some(i) != patch.pinned).collect();
                if device != listed {
                    bail!("the device marked {} particle vertices where the host's cover gives {} (step positions in f32 on both)", device.len(), listed.len());
                }
            }
        }
        if !fits(&summary, max_rows) {
            if from_device {
                self.cover_on_host(0.0)?;
            }
            let dirichlet = &ops.schur_patch.as_ref().expect("checked above").dirichlet;
            ops.blocks = self.host.cluster_blocks(dirichlet, &ops.a);
            return Ok((ops, step_seconds, None));
        }
        self.device_cluster_steps += 1;
        ops.schur_patch.as_mut().expect("checked above").vertex_blocks = Some(tables.vertex_blocks(gpu)?);
        ops.blocks = tables.blocks(gpu, &summary)?;
        Ok((ops, step_seconds, Some(summary)))
    }

    /// The block-Jacobi groups and Schur blocks of `ops`, on the device; `device_summary`: the
    /// blocks are the device's cluster tables' (of that run), which then give the unknowns'
    /// group and row.
    pub(super) fn cluster_layout(&self, ops: &crate::cpu::StepOperators, device_summary: Option<[u32; 5]>) -> Result<ClusterLayout> {
        let blocks = match self.settings.block_jacobi {
            true => &ops.blocks[..],
            false => &[],
        };
        let device = match (device_summary, &self.cluster_tables) {
            (Some(summary), Some(tables)) if self.settings.block_jacobi => Some(DeviceListed { tables, kernels: &self.kernels, summary }),
            _ => None,
        };
        ClusterLayout::new(&self.gpu, blocks, &ops.b, ops.schur_patch.as_ref(), self.settings.schur_blocks, &ops.pressure_blocks, device)
    }

    /// How far the host's tables let a particle move before they are made again (m).
    fn table_margin(&self) -> f64 {
        match self.host.device_cover {
            true => self.settings.table_drift * self.h_min,
            false => 0.0,
        }
    }

    /// Whether the host's tables (kept only with a margin) still serve this particle step:
    /// made for this BDF coefficient, and no particle has moved further than the margin since
    /// (one scalar read back).
    fn host_tables_hold(&self) -> Result<bool> {
        let (Some(t), Some(b)) = (&self.host_tables, &self.bodies) else { return Ok(false) };
        if t.ops.mass_factor != self.mass_factor() || self.table_margin() <= 0.0 {
            return Ok(false);
        }
        Ok(b.drift(&self.gpu, &self.kernels)? <= self.table_margin())
    }

    /// Whether the host leaves the blocks' inverses and ŝ to the device, and the particles'
    /// share of the matrix (which needs the device's f64 copy of K, and its blocks: the host
    /// no longer sees that matrix).
    pub(super) fn choose_block_export(&mut self) {
        let s = &self.settings;
        self.host.device_blocks = s.device_blocks && s.block_jacobi && self.kernels.has("cluster_factor");
        self.host.host_schur_blocks = s.schur_blocks && s.block_jacobi && !self.host.device_blocks;
        // The f64 system may take two storage bindings, not more (its pattern bounds it).
        let k_fits = SplitValues::fits(self.host.pattern.col_idx.len(), f64_per_binding(&self.gpu, s.system_binding_values));
        self.host.device_assembly = self.host.device_blocks && s.device_assembly && s.device_refinement && k_fits && self.kernels.has("penalized_local");
        // With a body force the host keeps the history load, on its own (subdivided) cover.
        let pb = &self.host.problem;
        self.host.device_laplacian = self.host.device_assembly && s.device_laplacian && s.laplacian_multigrid && self.kernels.has("laplacian_rows");
        self.host.device_cover = self.host.device_assembly && s.device_cover && self.bodies.is_some() && pb.body_force.is_none() && self.kernels.has("cover_moments") && pb.cut_levels <= crate::gpu::cover::MAX_LEVELS;
        self.host.device_clusters = self.host.device_cover && s.device_clusters && s.table_drift == 0.0;
    }

    /// The device step that corrects with the saddle point of `solve` (its A, Bᵀ, B and
    /// preconditioners, whose blocks are `layout`'s) the residual of `residual` (its f64 system, right-hand side and
    /// history load): the same operators for a transient step, the pseudo-time preconditioner
    /// and the steady operator for a steady solve.
    /// `check_cover`: the host exported `solve` from its cover of the particles where they
    /// are, which the device's cover must then match.
    pub(super) fn build_device_step(&mut self, solve: &crate::cpu::StepOperators, layout: &ClusterLayout, residual: &crate::cpu::StepOperators, check_cover: bool) -> Result<()> {
        self.refresh_laplacian_hierarchy(solve.particle_free_laplacian.as_deref());
        // The step before is dropped (a particle step) or replaced below, never run again: its
        // buffers may serve this one.
        self.device_step = None;
        self.refinement = None;
        self.gpu.begin_step_buffers();
        let built = self.build_step_buffers(solve, layout, residual, check_cover);
        self.gpu.end_step_buffers();
        built
    }

    /// build_device_step's work, between the step pool's begin and end: whatever outlives the
    /// step is made outside it.
    fn build_step_buffers(&mut self, solve: &crate::cpu::StepOperators, layout: &ClusterLayout, residual: &crate::cpu::StepOperators, check_cover: bool) -> Result<()> {
        if solve.penalized.is_some() {
            self.upload_base(solve)?;
        }
        let (gpu, k) = (&self.gpu, &self.kernels);
        let (nv, np) = (self.nv, self.np);
        let vec = |name: &str, n: usize| gpu.zeros(name, 4 * n as u64);
        let per_binding = f64_per_binding(gpu, self.settings.system_binding_values);
        // The device's assembly starts each step from the particle-free matrices, which stay
        // on the device while the host's split is the same: A, K and A's inverse diagonal are
        // copied there.
        let (a, bt, b, device_system, inv_diag) = match &solve.penalized {
            Some(_) => {
                let base = self.base.as_ref().expect("uploaded");
                let (a, k, inv_diag) = base.refilled(gpu);
                (a, base.bt.clone(), base.b.clone(), Some(k), inv_diag)
            }
            None => (upload_csr(gpu, &solve.a)?, upload_csr(gpu, &solve.bt)?, upload_csr(gpu, &solve.b)?, None, gpu.upload("inv_diag", &solve.a.inverse_diagonal())?),
        };
        let pcg_a = Pcg::with_device_blocks(gpu, k, &a, inv_diag, &layout.blocks)?;
        let (rhs_v, rhs_p) = (vec("rhs v", nv)?, vec("rhs p", np)?);
        let (tmp_v, du, dp, r, z, d, sd) = (vec("tmp v", nv)?, vec("du", nv)?, vec("dp", np)?, vec("r", np)?, vec("z", np)?, vec("d", np)?, vec("Sd", np)?);
        let (corr_v, corr_p) = (vec("correction rhs v", nv)?, vec("correction rhs p", np)?);
        let buffers = RefineBuffers { u: &self.u, p: &self.p, rhs_v: &rhs_v, rhs_p: &rhs_p, corr_v: &corr_v, corr_p: &corr_p, du: &du, dp: &dp };
        let mut refinement = match device_system {
            Some(system) => Refinement::with_device_system(gpu, k, residual.system.n_rows(), nv, system, buffers)?,
            None => Refinement::new(gpu, k, &residual.system.row_ptr, &residual.system.col_idx, &residual.system_f64, nv, buffers, self.settings.device_refinement, per_binding)?,
        };
        // The inflow lift: the device's assembly adds the particles' share to it.
        if !self.loads.as_ref().is_some_and(|l| l.holds(residual)) {
            self.loads = None;
            self.loads = Some(gpu.outside_step(|| DeviceLoads::upload(gpu, residual, nv))?);
        }
        let loads = self.loads.as_ref().expect("uploaded");
        let lift_v = loads.refilled_lift(gpu);
        // The particles' share of A and K, on the device, before anything reads them.
        let slots = match &solve.penalized {
            Some(pen) => {
                let covered_now = self.covered_now.take();
                let on_device = self.host.device_cover && covered_now.unwrap_or(pen.covered) > 0;
                let mut covered = pen.covered;
                if on_device {
                    covered = match covered_now {
                        Some(c) => c,
                        None => {
                            let bodies = self.bodies.as_ref().context("a particle scene has device bodies")?;
                            cover_on_device(&mut self.cover, gpu, k, &self.host, &self.initial, bodies, (pen.covered, check_cover), solve.mass_factor)?
                        }
                    };
                }
                self.last_cover_on_device = on_device;
                let system = refinement.device_system().context("the device's assembly needs the device's f64 refinement")?;
                let mesh = match &self.penalized_mesh {
                    Some(m) => m,
                    None => {
                        let dirichlet = &solve.schur_patch.as_ref().context("the device's assembly goes with the device's blocks")?.dirichlet;
                        let mesh = gpu.outside_step(|| PenalizedMesh::new(gpu, &self.tables.tri_nodes, nv / 2, dirichlet, &self.host.inflow_values()))?;
                        self.penalized_mesh.insert(mesh)
                    }
                };
                let targets = PenalizedTargets { system_row_ptr: &system.row_ptr, system_col_idx: &system.col_idx, system_values: &system.values, a: &a, inv_diag: &pcg_a.inv_diag, lift: &lift_v };
                let assembly = match (on_device, &self.cover) {
                    (true, Some(cover)) => DevicePenalized::from_cover(gpu, k, cover, covered, mesh, &self.mesh.tri_nodes, targets)?,
                    _ => DevicePenalized::new(gpu, k, pen, mesh, &self.mesh.tri_nodes, targets)?,
                };
                assembly.run(gpu, k);
                self.last_penalized_elements = assembly.slots.count;
                Some(assembly.slots)
            }
            None => {
                self.last_cover_on_device = false;
                None
            }
        };
        let assembled_here = slots.is_some();
        let laplacian = solve.pressure_laplacian.as_ref().map(|l| upload_csr(gpu, l)).transpose()?;
        self.last_laplacian_on_device = false;
        if let (Some(tables), Some(l)) = (&solve.laplacian_on_device, &laplacian) {
            let slots = slots.as_ref().context("the device makes the Laplacian from the covered elements it assembles")?;
            if !self.laplacian_maker.as_ref().is_some_and(|m| m.holds(tables)) {
                self.laplacian_maker = Some(gpu.outside_step(|| DeviceLaplacian::new(gpu, tables, nv))?);
            }
            let (maker, mesh) = (self.laplacian_maker.as_ref().expect("made above"), self.penalized_mesh.as_ref().expect("made by the assembly"));
            run(gpu, k, &[&maker.dispatches(gpu, k, mesh, &self.mesh.tri_nodes, slots, LaplacianTargets { b: &b, bt: &bt, laplacian: l })]);
            self.last_laplacian_on_device = true;
        }
        let multigrid = self.laplacian_hierarchy.as_ref().zip(laplacian.as_ref());
        // Without the V-cycle the Laplacian's Jacobi PCG, with its inverse diagonal (read back
        // once where the device made the values).
        let pcg_l = match (solve.pressure_laplacian.as_ref().zip(laplacian.as_ref()), multigrid) {
            (Some((l, dev)), None) => {
                let made = self.last_laplacian_on_device.then(|| gpu.read::<f32>(&dev.values, l.values.len())).transpose()?;
                let values = made.map_or_else(|| l.clone(), |values| Arc::new(Csr32 { values, ..(**l).clone() }));
                Some(Pcg::new(gpu, k, dev, &values.inverse_diagonal())?)
            }
            _ => None,
        };
        let minv = gpu.upload("pressure mass inverse", &solve.pressure_mass_inverse)?;
        if solve.schur_patch.is_some() {
            self.last_block_failures = DeviceSchur::new(gpu, k, (&a, &pcg_a.inv_diag), &b, layout, &minv)?.run(gpu, k)?;
        } else {
            self.last_block_failures = solve.pressure_blocks_not_definite as u32;
        }
        let pressure_blocks = layout.pressure.as_ref();
        // The levels from this step's Laplacian, once its ŝ rows are written.
        if let Some((mg, l)) = multigrid {
            run(gpu, k, &[&mg.setup(gpu, k, l)]);
        }
        let mut outer_init = [0.0f32; slot::COUNT];
        outer_init[ONE] = 1.0;
        let outer = gpu.upload("uzawa scalars", &outer_init)?;
        let check = gpu.upload("check scalars", &outer_init)?;
        let (_, m) = reduction_slices(nv.max(np));
        let partials = gpu.zeros("partials", 4 * m as u64)?;
        let o = Ops { gpu, k, scalars: &outer, partials: &partials };
        let c = Ops { gpu, k, scalars: &check, partials: &partials };
        let bdf2 = self.host.problem.scheme == crate::problem::Scheme::Bdf2 && self.step >= 2;
        let (advect, load) = match (&slots, residual.history_on_device) {
            (Some(slots), true) => {
                let hm = match &self.history_mesh {
                    Some(m) => m,
                    None => self.history_mesh.insert(gpu.outside_step(|| HistoryMesh::new(gpu, &self.host.space))?),
                };
                let pm = self.penalized_mesh.as_ref().expect("made by the assembly");
                let pb = &self.host.problem;
                let scales = HistoryScales { rho: pb.density, dt: pb.dt, mass_factor: residual.mass_factor, gravity: pb.gravity };
                let dh = DeviceHistory::new(gpu, k, hm, pm, slots, &self.mesh.tri_nodes, scales, &rhs_v)?;
                let tp = self.tables.params(dh.n_points, pb.dt, bdf2);
                (self.mesh.trace_dispatch(gpu, k, &tp, &dh.points, &self.u, &self.u_prev, &dh.history), dh.load)
            }
            _ => {
                let h = upload_csr(gpu, &residual.history_load)?;
                let points = gpu.upload("trace points", &residual.trace_points)?;
                let hist = vec("history", 2 * residual.trace_points.len())?;
                let tp = self.tables.params(residual.trace_points.len(), self.host.problem.dt, bdf2);
                (self.mesh.trace_dispatch(gpu, k, &tp, &points, &self.u, &self.u_prev, &hist), o.spmv(&h, &hist, &rhs_v))
            }
        };
        let advect = vec![advect];
        let ((fixed_v, fixed_p), lift_p) = (&loads.fixed, &loads.lift_p);
        let mut assemble = vec![load, o.axpy(nv, ONE, 1.0, fixed_v, &rhs_v), o.axpy(nv, RAMP, 1.0, &lift_v, &rhs_v), o.copy(np, fixed_p, &rhs_p), o.axpy(np, RAMP, 1.0, lift_p, &rhs_p)];
        let backflow = match &residual.backflow {
            Some(table) => DeviceBackflow::new(gpu, k, table, &solve.a, &a.values, &self.u, nv / 2, assembled_here)?,
            None => None,
        };
        let zeros = vec("zeros", nv.max(np))?;
        // The Uzawa-CG solves the refinement's correction K [δu; δp] = [corr_v; corr_p] from 0.
        let start = vec![o.copy(nv, &corr_v, &pcg_a.b), o.copy(nv, &zeros, &pcg_a.x), o.copy(np, &zeros, &dp)];
        let after_first_solve = vec![o.copy(nv, &pcg_a.x, &du), o.spmv(&b, &du, &r), o.axpy(np, ONE, -1.0, &corr_p, &r)];
        let mut precondition_before = vec![o.mul(np, &r, &minv, &z)];
        // The Schur blocks overwrite the mass term on their rows.
        precondition_before.extend(pressure_blocks.iter().filter(|(_, d)| d.rows > 0).map(|(_, d)| d.apply(gpu, k, &r, &z)));
        let mut precondition_after = Vec::new();
        if let Some((mg, l)) = multigrid {
            let cycled = vec("laplacian cycle", np)?;
            precondition_before.extend(mg.cycle(gpu, k, l, &r, &cycled));
            precondition_before.push(o.axpy(np, ONE, 1.0, &cycled, &z));
        }
        if let Some(l) = &pcg_l {
            precondition_before.extend([o.copy(np, &r, &l.b), o.copy(np, &zeros, &l.x)]);
            precondition_after.push(o.axpy(np, ONE, 1.0, &l.x, &z));
        }
        let mut first_direction = vec![o.copy(np, &z, &d)];
        first_direction.extend(o.dot(np, &r, &z, slot::RZ));
        first_direction.extend(o.dot(np, &r, &r, slot::TRUE_RR));
        let direction_rhs = vec![o.spmv(&bt, &d, &tmp_v), o.copy(nv, &tmp_v, &pcg_a.b), o.copy(nv, &zeros, &pcg_a.x)];
        let mut update = vec![o.spmv(&b, &pcg_a.x, &sd)];
        update.extend(o.dot(np, &d, &sd, slot::PAP));
        update.extend([o.scalar("cg_alpha"), o.axpy(np, slot::ALPHA, 1.0, &d, &dp), o.axpy(nv, slot::ALPHA, -1.0, &pcg_a.x, &du), o.axpy(np, slot::ALPHA, -1.0, &sd, &r)]);
        let mut next_direction = Vec::new();
        next_direction.extend(o.dot(np, &r, &z, slot::RZ_NEW));
        next_direction.extend(o.dot(np, &r, &r, slot::TRUE_RR));
        next_direction.extend([o.scalar("cg_beta"), o.xpay(np, slot::BETA, &z, &d)]);
        let mut rhs_norm = Vec::new();
        rhs_norm.extend(c.dot(nv, &rhs_v, &rhs_v, 2));
        rhs_norm.extend(c.dot(np, &rhs_p, &rhs_p, 3));
        let mut correction_norm = Vec::new();
        correction_norm.extend(c.dot(nv, &corr_v, &corr_v, 0));
        correction_norm.extend(c.dot(np, &corr_p, &corr_p, 1));
        let keep_previous = vec![o.copy(nv, &self.u, &self.u_prev)];
        if let (Some(b), Some(table)) = (backflow, &residual.backflow) {
            // u^n is the device's u until the solve overwrites it: the term goes with the load.
            let base = table.system_index.iter().map(|&i| residual.system_f64[i as usize]).collect();
            refinement.set_patch(gpu, k, &table.system_index, base, &b.term, assembled_here)?;
            assemble.push(b.dispatch);
        }
        self.device_step = Some(DeviceStep { mass_factor: residual.mass_factor, pcg_a, pcg_l, outer, check, staging: gpu.staging(4 * slot::COUNT as u64), advect, assemble, rhs_v: rhs_v.clone(), start, after_first_solve, first_direction, direction_rhs, update, next_direction, precondition_before, precondition_after, rhs_norm, correction_norm, keep_previous, multigrid: multigrid.is_some(), laplacian: laplacian.clone(), schur_blocks: pressure_blocks.map_or((0, 0, 0), |(t, _)| (t.block_band.len(), t.rows(), (0..t.block_band.len()).map(|b| (t.block_start[b + 1] - t.block_start[b]) as usize).max().unwrap_or(0))) });
        self.refinement = Some(refinement);
        Ok(())
    }

    /// The Laplacian's hierarchy for `laplacian`'s structure: kept where it fits, built on the
    /// host from this (particle-free) matrix where it does not (its first step, or a new mesh), dropped without
    /// a Laplacian or with multigrid off.
    fn refresh_laplacian_hierarchy(&mut self, laplacian: Option<&crate::cpu::Csr32>) {
        let Some(l) = laplacian.filter(|_| self.settings.laplacian_multigrid) else {
            self.laplacian_hierarchy = None;
            return;
        };
        let size = (l.n_rows(), l.col_idx.len());
        if self.laplacian_hierarchy.as_ref().is_some_and(|h| h.hierarchy.fits(&l.row_ptr, &l.col_idx)) || self.laplacian_uncoarsened.as_ref().is_some_and(|u| u.0 == size) {
            return;
        }
        // Without a hierarchy (coarsening stalled, or its tables beyond the device's limits)
        // the Laplacian keeps its Jacobi PCG.
        let built = Hierarchy::new(&l.row_ptr, &l.col_idx, &l.values).map(|h| DeviceHierarchy::new(&self.gpu, h, self.settings.laplacian_sweeps));
        (self.laplacian_hierarchy, self.laplacian_uncoarsened) = match built {
            Some(Ok(h)) => (Some(h), None),
            Some(Err(e)) => (None, Some((size, format!("the V-cycle's tables do not fit the device: {e:#}")))),
            None => (None, Some((size, "the Laplacian did not coarsen".into()))),
        };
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
                format!("one smoothed-aggregation V-cycle ({} levels, {} to {} rows, operator complexity {:.2}, {sweeps} l1-Jacobi sweeps a side; {cycles} cycles last step)", h.depth(), h.rows(0), h.rows(h.depth() - 1), h.operator_complexity())
            }
            _ => {
                let why = self.laplacian_uncoarsened.as_ref().map_or(String::new(), |u| format!("; {}", u.1));
                format!("Jacobi-PCG to {:.0e} ({} iterations last step{why})", self.settings.laplacian_tol, self.last.laplacian_iterations)
            }
        };
        format!("{solver}{made}")
    }

    fn precondition(&self, d: &DeviceStep, report: &mut UzawaReport) -> Result<()> {
        run(&self.gpu, &self.kernels, &[&d.precondition_before]);
        report.laplacian_cycles += d.multigrid as usize;
        if let Some(l) = &d.pcg_l {
            let s = &self.settings;
            let r = l.solve_device(&self.gpu, &self.kernels, s.laplacian_tol, s.inner_max_iter, s.check_every)?;
            report.laplacian_iterations += r.iterations;
            run(&self.gpu, &self.kernels, &[&d.precondition_after]);
        }
        Ok(())
    }

    fn inner_solve(&self, d: &DeviceStep, report: &mut UzawaReport, what: &str) -> Result<()> {
        let s = &self.settings;
        let r = d.pcg_a.solve_device(&self.gpu, &self.kernels, s.inner_tol, s.inner_max_iter, s.check_every)?;
        report.inner_iterations += r.iterations;
        if !r.true_relative_residual.is_finite() || r.true_relative_residual > 1e2 * s.inner_tol {
            bail!("step {}, t = {:.6e} s, stage solve, field velocity: the inner PCG ({what}) stalled at true relative residual {:.3e} after {} iterations", self.step, self.t, r.true_relative_residual, r.iterations);
        }
        Ok(())
    }

    /// The inflow ramp s(t) of the right-hand side H·history + f₀ + s(t)·lift, for the assembly.
    pub(super) fn write_inflow_ramp(&self) {
        let d = self.device_step.as_ref().expect("prepared");
        let ramp = self.host.problem.inlet.map_or(0.0, |i| i.ramp(self.t)) as f32;
        self.gpu.queue.write_buffer(&d.outer, (4 * RAMP) as u64, bytemuck::bytes_of(&ramp));
    }

    /// The f32 Uzawa-CG on the correction K [δu; δp] = [corr_v; corr_p], from zero.
    pub(super) fn correction_solve(&self, report: &mut UzawaReport) -> Result<()> {
        let d = self.device_step.as_ref().expect("prepared");
        let (gpu, k) = (&self.gpu, &self.kernels);
        run(gpu, k, &[&d.start]);
        self.inner_solve(d, report, "initial velocity")?;
        run(gpu, k, &[&d.after_first_solve]);
        self.precondition(d, report)?;
        run(gpu, k, &[&d.first_direction]);
        let rr0 = gpu.read_via::<f32>(&d.staging, &d.outer, slot::COUNT)?[slot::TRUE_RR] as f64;
        let mut rr = rr0;
        let mut iterations = 0;
        while rr > (self.settings.outer_tol * self.settings.outer_tol) * rr0 && rr > 0.0 && iterations < self.settings.outer_max_iter {
            run(gpu, k, &[&d.direction_rhs]);
            self.inner_solve(d, report, "Schur direction")?;
            run(gpu, k, &[&d.update]);
            self.precondition(d, report)?;
            run(gpu, k, &[&d.next_direction]);
            iterations += 1;
            rr = gpu.read_via::<f32>(&d.staging, &d.outer, slot::COUNT)?[slot::TRUE_RR] as f64;
            if !rr.is_finite() {
                bail!("step {}, t = {:.6e} s, stage solve, field pressure: Uzawa-CG produced a non-finite residual after {} iterations", self.step, self.t, report.outer_iterations + iterations);
            }
        }
        report.outer_iterations += iterations;
        Ok(())
    }

    /// Runs `list` and reads the sum of check slots `slots` back.
    pub(super) fn check_sum(&self, list: &[Dispatch], slots: [usize; 2]) -> Result<f64> {
        let d = self.device_step.as_ref().expect("prepared");
        run(&self.gpu, &self.kernels, &[list]);
        let c: Vec<f32> = self.gpu.read_via(&d.staging, &d.check, slot::COUNT)?;
        Ok(c[slots[0]] as f64 + c[slots[1]] as f64)
    }

    /// The step's saddle point by mixed-precision iterative refinement (refine.rs): the residual
    /// of the f64 iterate, scaled by the previous residual's norm, is corrected by the f32
    /// Uzawa-CG until it is below `refine_tol` of the right-hand side or stops falling.
    fn solve_refined(&mut self) -> Result<UzawaReport> {
        let mut refine = self.refinement.take().expect("prepared");
        let result = self.refinement_loop(&mut refine);
        self.refinement = Some(refine);
        result
    }

    fn refinement_loop(&self, refine: &mut Refinement) -> Result<UzawaReport> {
        let d = self.device_step.as_ref().expect("prepared");
        let (gpu, k, s) = (&self.gpu, &self.kernels, &self.settings);
        let mut report = UzawaReport { on_device: refine.on_device(), ..Default::default() };
        refine.begin(gpu, k)?;
        let norm_b = self.check_sum(&d.rhs_norm, [2, 3])?.sqrt();
        let mut scale = if norm_b > 0.0 { norm_b as f32 } else { 1.0 };
        let mut previous = f64::INFINITY;
        let clock = std::time::Instant::now();
        let mut correcting = 0.0;
        loop {
            refine.residual(gpu, k, scale);
            let norm_r = scale as f64 * self.check_sum(&d.correction_norm, [0, 1])?.sqrt();
            let rel = if norm_b > 0.0 { norm_r / norm_b } else { norm_r };
            if !rel.is_finite() {
                bail!("step {}, t = {:.6e} s, stage solve, field velocity/pressure: the refinement's residual is not finite after {} refinements", self.step, self.t, report.refinements);
            }
            report.true_relative_residual = rel;
            // Stop at the target, or when a correction no longer halves the residual (f32
            // cannot resolve this matrix any further).
            if rel <= s.refine_tol || report.refinements >= s.max_refinements || rel > 0.5 * previous || norm_r == 0.0 {
                break;
            }
            previous = rel;
            let t0 = std::time::Instant::now();
            self.correction_solve(&mut report)?;
            correcting += t0.elapsed().as_secs_f64();
            refine.update(gpu, k, scale)?;
            scale = norm_r as f32;
            report.refinements += 1;
        }
        run(gpu, k, &[&d.keep_previous]);
        refine.finish(gpu, k);
        gpu.wait()?;
        report.correction_seconds = correcting;
        report.refinement_seconds = clock.elapsed().as_secs_f64() - correcting;
        Ok(report)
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
        let report = b.project(&self.gpu, &self.kernels)?;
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

/// Covers the particles on the device where they are now (the contact's grid rebuilt first),
/// in `slot` (made, or remade larger, as the parts need), and returns how many elements it
/// covered. `(host_covered, check)`: the host's count, and whether its cover is of the same
/// disks at the same positions (then the counts must agree).
#[allow(clippy::too_many_arguments)]
fn cover_on_device(slot: &mut Option<DeviceCover>, gpu: &Gpu, k: &Kernels, host: &crate::cpu::CpuFluid, initial: &[crate::particles::Particle], bodies: &DeviceBodies, (host_covered, check): (usize, bool), mass_factor: f64) -> Result<usize> {
    bodies.contact.build_grid(gpu, k);
    let mut needed = 2 * host_covered + 64;
    loop {
        if slot.as_ref().is_none_or(|c| (c.params.capacity as usize) < needed) {
            let setup = CoverSetup::new(host, initial, &bodies.contact.layout.prm, mass_factor, needed)?;
            let b = &bodies.contact.buffers;
            // Kept from step to step, outside the step's pool.
            *slot = Some(gpu.outside_step(|| DeviceCover::new(gpu, k, &setup, CoverParticles { shape: &b.shape, cell_start: &b.cell_start, sorted: &b.sorted }))?);
        }
        let cover = slot.as_mut().expect("made");
        cover.run(gpu, k, mass_factor);
        let (covered, parts) = cover.totals(gpu)?;
        if parts > cover.params.capacity as usize {
            needed = 2 * parts;
            continue;
        }
        if check && covered != host_covered {
            bail!("the device's cover found {covered} covered elements where the host's found {host_covered} (step positions in f32 on both)");
        }
        return Ok(covered);
    }
}
