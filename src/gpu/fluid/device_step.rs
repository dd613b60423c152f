//! The device step of one BDF coefficient: the particle-free matrices and loads kept on the
//! device, the particles' share assembled onto them, the Laplacian and its preconditioners,
//! and the dispatch lists of the Uzawa-CG and its refinement (uzawa.rs runs them).

use super::tables::cover_on_device;
use super::{DeviceStep, GpuFluid, ONE, RAMP};
use crate::cpu::Csr32;
use crate::gpu::aggregation::Hierarchy;
use crate::gpu::backflow::DeviceBackflow;
use crate::gpu::buffers::f64_per_binding;
use crate::gpu::cluster::{ClusterLayout, DeviceSchur};
use crate::gpu::history::{DeviceHistory, HistoryMesh, HistoryScales};
use crate::gpu::laplacian::{DeviceLaplacian, LaplacianTargets};
use crate::gpu::multigrid::DeviceHierarchy;
use crate::gpu::ops::{run, Ops};
use crate::gpu::pcg::{reduction_slices, DeviceCsr, Pcg};
use crate::gpu::penalized::{DevicePenalized, PenalizedMesh, PenalizedTargets};
use crate::gpu::refine::{DeviceSystem, RefineBuffers, Refinement};
use crate::gpu::twins::slot;
use crate::gpu::Gpu;
use anyhow::{Context, Result};
use std::sync::Arc;
/// The particle-free system (structure and f64 values) and its blocks A, Bᵀ, B on the device,
/// for the host's split `system` of them.
pub(super) struct DeviceBase {
    system: Arc<Csr32>,
    pub(super) a: DeviceCsr,
    bt: DeviceCsr,
    pub(super) b: DeviceCsr,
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
pub(super) struct DeviceLoads {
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

impl GpuFluid {
    /// The particle-free matrices of `solve` on the device (the old ones dropped first: both at
    /// once would raise the device's peak).
    pub(super) fn upload_base(&mut self, solve: &crate::cpu::StepOperators) -> Result<()> {
        if !self.base.as_ref().is_some_and(|d| Arc::ptr_eq(&d.system, &solve.system)) {
            self.base = None;
            let (gpu, per_binding) = (&self.gpu, f64_per_binding(&self.gpu, self.settings.system_binding_values));
            self.base = Some(gpu.outside_step(|| DeviceBase::upload(gpu, solve, per_binding))?);
        }
        Ok(())
    }

    /// The device step that corrects with the saddle point of `solve` (its A, Bᵀ, B and
    /// preconditioners, whose blocks are `layout`'s) the residual of `residual` (its f64 system, right-hand side and
    /// history load): the same operators for a transient step, the pseudo-time preconditioner
    /// and the steady operator for a steady solve.
    /// `check_cover`: the host exported `solve` from its cover of the particles where they
    /// are, which the device's cover must then match.
    pub(in crate::gpu) fn build_device_step(&mut self, solve: &crate::cpu::StepOperators, layout: &ClusterLayout, residual: &crate::cpu::StepOperators, check_cover: bool) -> Result<()> {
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
        self.device_step = Some(DeviceStep {
            mass_factor: residual.mass_factor,
            pcg_a,
            pcg_l,
            outer,
            check,
            staging: gpu.staging(4 * slot::COUNT as u64),
            advect,
            assemble,
            rhs_v: rhs_v.clone(),
            start,
            after_first_solve,
            first_direction,
            direction_rhs,
            update,
            next_direction,
            precondition_before,
            precondition_after,
            rhs_norm,
            correction_norm,
            keep_previous,
            multigrid: multigrid.is_some(),
            laplacian: laplacian.clone(),
            schur_blocks: pressure_blocks
                .map_or((0, 0, 0), |(t, _)| (t.block_band.len(), t.rows(), (0..t.block_band.len()).map(|b| (t.block_start[b + 1] - t.block_start[b]) as usize).max().unwrap_or(0))),
        });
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
}
