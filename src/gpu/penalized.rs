//! The particles' share of the velocity block assembled on the device (shaders/penalized.wgsl)
//! onto the particle-free system the host exported: the covered elements' local matrices, then
//! the velocity rows that touch them, into the f64 system of the refinement, A's f32 values and
//! A's Jacobi diagonal.

use super::buffers::SplitValues;
use super::cover::DeviceCover;
use super::kernels::{Dispatch, Kernels};
use super::ops::run;
use super::pcg::DeviceCsr;
use super::penalized_twins::{node_elements, LOCAL};
use super::Gpu;
use crate::cpu::PenalizedElements;
use anyhow::Result;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct LocalParams {
    slots: u32,
    pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GatherParams {
    rows: u32,
    nodes: u32,
    split: u32,
    pad: u32,
}

/// What does not change from step to step: each node's elements, the P2 connectivity, the
/// Dirichlet rows and their values at full inflow (cpu::CpuFluid::inflow_values).
pub struct PenalizedMesh {
    pub(super) n_nodes: usize,
    pub(super) node_ptr: wgpu::Buffer,
    pub(super) node_elements: wgpu::Buffer,
    pub(super) dirichlet: wgpu::Buffer,
    inflow: wgpu::Buffer,
}

impl PenalizedMesh {
    pub fn new(gpu: &Gpu, tri_nodes: &[u32], n_nodes: usize, dirichlet: &[bool], inflow: &[f64]) -> Result<PenalizedMesh> {
        let (ptr, elements) = node_elements(tri_nodes, n_nodes);
        let flags: Vec<u32> = dirichlet.iter().map(|&d| d as u32).collect();
        Ok(PenalizedMesh {
            n_nodes,
            node_ptr: gpu.upload("node_ptr", &ptr)?,
            node_elements: gpu.upload("node elements", &elements)?,
            dirichlet: gpu.upload("dirichlet rows", &flags)?,
            inflow: gpu.upload("inflow values", inflow)?,
        })
    }
}

/// Where the assembly writes: the system's structure and f64 values, and A (same rows, its
/// velocity columns first in each system row) with its inverse diagonal.
pub struct PenalizedTargets<'a> {
    pub system_row_ptr: &'a wgpu::Buffer,
    pub system_col_idx: &'a wgpu::Buffer,
    pub system_values: &'a SplitValues,
    pub a: &'a DeviceCsr,
    pub inv_diag: &'a wgpu::Buffer,
    /// The velocity rows' inflow lift (f32), particle-free: the particles' share is added.
    pub lift: &'a wgpu::Buffer,
}

/// The step's covered elements on the device, as the history's load reads them.
pub struct PenalizedSlots {
    pub count: usize,
    pub slot_of: wgpu::Buffer,
    /// Per slot: ρ of the body inside which the element lies, 0 on a cut element.
    pub density: wgpu::Buffer,
    /// Per slot: the 6×6 excess mass Σ w χ(ρ_i − ρ) c/Δt N_a N_b.
    pub mass_local: wgpu::Buffer,
    /// Per slot where its parts begin, and the parts (cover.wgsl's layout); None without
    /// covered elements.
    pub parts: Option<(wgpu::Buffer, wgpu::Buffer)>,
}

/// Where penalized_local reads each slot's gradients and parts.
struct CoverParts<'a> {
    gradients: &'a wgpu::Buffer,
    part_start: &'a wgpu::Buffer,
    parts: &'a wgpu::Buffer,
}

/// The dispatches that add the particles' share to the targets: local matrices, then rows.
pub struct DevicePenalized {
    pub slots: PenalizedSlots,
    dispatches: Vec<Dispatch>,
}

impl DevicePenalized {
    pub fn new(gpu: &Gpu, k: &Kernels, pen: &PenalizedElements, mesh: &PenalizedMesh, tri_nodes: &wgpu::Buffer, t: PenalizedTargets) -> Result<DevicePenalized> {
        let count = pen.elements.len();
        let slot_of = gpu.upload("slot_of", &pen.slot_of)?;
        let density = gpu.upload("slot density", &pen.density)?;
        let mass_local = gpu.zeros("excess mass", (8 * 36 * count) as u64)?;
        if count == 0 {
            return Ok(DevicePenalized { slots: PenalizedSlots { count, slot_of, density, mass_local, parts: None }, dispatches: Vec::new() });
        }
        let gradients = gpu.upload("penalized gradients", &pen.gradients)?;
        let part_start = gpu.upload("penalized part_start", &pen.part_start)?;
        let parts = gpu.upload("penalized parts", &pen.parts)?;
        let slots = PenalizedSlots { count, slot_of, density, mass_local, parts: Some((part_start.clone(), parts.clone())) };
        Self::record(gpu, k, slots, CoverParts { gradients: &gradients, part_start: &part_start, parts: &parts }, mesh, tri_nodes, t)
    }

    fn record(gpu: &Gpu, k: &Kernels, slots: PenalizedSlots, parts: CoverParts, mesh: &PenalizedMesh, tri_nodes: &wgpu::Buffer, t: PenalizedTargets) -> Result<DevicePenalized> {
        let count = slots.count;
        if count == 0 {
            return Ok(DevicePenalized { slots, dispatches: Vec::new() });
        }
        let local = gpu.uniform("penalized local", &LocalParams { slots: count as u32, pad: [0; 3] });
        let (gradients, part_start, parts) = (parts.gradients, parts.part_start, parts.parts);
        let delta = gpu.zeros("penalized local matrices", (8 * LOCAL * count) as u64)?;
        let rows = 2 * mesh.n_nodes;
        let gather = gpu.uniform("penalized gather", &GatherParams { rows: rows as u32, nodes: mesh.n_nodes as u32, split: t.system_values.split, pad: 0 });
        let local_binds = [(0, &local), (1, gradients), (2, part_start), (3, parts), (6, &delta), (19, &slots.mass_local)];
        let local_dispatch = Dispatch { entry: "penalized_local", bind: k.bind(gpu, "penalized_local", &local_binds), groups: k.groups(count as u32, 1) };
        let gather_binds = [
            (6, &delta),
            (7, &gather),
            (8, &mesh.dirichlet),
            (9, &mesh.node_ptr),
            (10, &mesh.node_elements),
            (11, tri_nodes),
            (12, &slots.slot_of),
            (13, t.system_row_ptr),
            (14, t.system_col_idx),
            (15, &t.a.row_ptr),
            (16, &t.system_values.lo),
            (22, &t.system_values.hi),
            (17, &t.a.values),
            (18, t.inv_diag),
            (20, &mesh.inflow),
            (21, t.lift),
        ];
        let gather_dispatch = Dispatch { entry: "penalized_gather", bind: k.bind(gpu, "penalized_gather", &gather_binds), groups: k.groups(rows as u32, 64) };
        Ok(DevicePenalized { slots, dispatches: vec![local_dispatch, gather_dispatch] })
    }

    /// The same from the device's cover (cover.wgsl): its slots, gradients, densities and
    /// parts, for its `count` covered elements.
    pub fn from_cover(gpu: &Gpu, k: &Kernels, cover: &DeviceCover, count: usize, mesh: &PenalizedMesh, tri_nodes: &wgpu::Buffer, t: PenalizedTargets) -> Result<DevicePenalized> {
        let mass_local = gpu.zeros("excess mass", (8 * 36 * count.max(1)) as u64)?;
        let parts = (count > 0).then(|| (cover.part_start.clone(), cover.parts.clone()));
        let slots = PenalizedSlots { count, slot_of: cover.slot_of.clone(), density: cover.slot_density.clone(), mass_local, parts };
        let parts = CoverParts { gradients: &cover.gradients, part_start: &cover.part_start, parts: &cover.parts };
        Self::record(gpu, k, slots, parts, mesh, tri_nodes, t)
    }

    /// Adds the share once more to the targets (once per step: they start particle-free).
    pub fn run(&self, gpu: &Gpu, k: &Kernels) {
        if !self.dispatches.is_empty() {
            run(gpu, k, &[&self.dispatches]);
        }
    }

    pub fn dispatches(&self) -> &[Dispatch] {
        &self.dispatches
    }
}
