//! The Cahouet–Chabard Laplacian B D⁻¹ Bᵀ made on the device each step (shaders/laplacian.wgsl)
//! from the covered elements the device assembles, so that the host's export computes none of
//! its rows, and with a table drift the Laplacian follows the particles every step where the
//! host's tables lag. The host sends the structure (the particle-free Laplacian), the
//! particle-free D and the pinned vertex once per mass factor (cpu::LaplacianOnDevice).

use super::kernels::{Dispatch, Kernels};
use super::pcg::DeviceCsr;
use super::penalized::{PenalizedMesh, PenalizedSlots};
use super::Gpu;
use crate::cpu::LaplacianOnDevice;
use anyhow::Result;
use std::sync::Arc;

/// Uniform of laplacian.wgsl (`struct Params`).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct LaplacianParams {
    unknowns: u32,
    nodes: u32,
    rows: u32,
    pinned: u32,
    covered: u32,
    pad: [u32; 3],
}

/// The matrices the rows read: B (pressure rows, velocity columns), Bᵀ, and the Laplacian
/// whose values they write.
pub struct LaplacianTargets<'a> {
    pub b: &'a DeviceCsr,
    pub bt: &'a DeviceCsr,
    pub laplacian: &'a DeviceCsr,
}

/// The particle-free D on the device and the inverse D the rows read.
pub struct DeviceLaplacian {
    tables: Arc<Vec<f64>>,
    pinned: u32,
    particle_free_mass: wgpu::Buffer,
    inverse_mass: wgpu::Buffer,
    /// Bound in place of the parts on a step without covered elements.
    empty: wgpu::Buffer,
}

impl DeviceLaplacian {
    pub fn new(gpu: &Gpu, tables: &LaplacianOnDevice, unknowns: usize) -> Result<DeviceLaplacian> {
        Ok(DeviceLaplacian {
            tables: tables.particle_free_mass.clone(),
            pinned: tables.pinned.map_or(u32::MAX, |p| p as u32),
            particle_free_mass: gpu.upload("particle-free lumped mass", &tables.particle_free_mass)?,
            inverse_mass: gpu.zeros("laplacian inverse mass", 8 * unknowns as u64)?,
            empty: gpu.zeros("no parts", 8)?,
        })
    }

    /// Whether this was made from `tables` (the same mass factor and layout).
    pub fn holds(&self, tables: &LaplacianOnDevice) -> bool {
        Arc::ptr_eq(&self.tables, &tables.particle_free_mass)
    }

    /// The dispatches that write the Laplacian's values from this step's covered elements.
    pub fn dispatches(&self, gpu: &Gpu, k: &Kernels, mesh: &PenalizedMesh, tri_nodes: &wgpu::Buffer, slots: &PenalizedSlots, t: LaplacianTargets) -> Vec<Dispatch> {
        let unknowns = 2 * mesh.n_nodes;
        let covered = slots.parts.as_ref().filter(|_| slots.count > 0);
        let params = LaplacianParams { unknowns: unknowns as u32, nodes: mesh.n_nodes as u32, rows: t.laplacian.n as u32, pinned: self.pinned, covered: covered.is_some() as u32, pad: [0; 3] };
        let uniform = gpu.uniform("laplacian", &params);
        let (part_start, parts) = covered.map_or((&self.empty, &self.empty), |(s, p)| (s, p));
        let mass = [
            (0, &uniform),
            (1, &mesh.dirichlet),
            (2, &mesh.node_ptr),
            (3, &mesh.node_elements),
            (4, tri_nodes),
            (5, &slots.slot_of),
            (6, part_start),
            (7, parts),
            (8, &self.particle_free_mass),
            (9, &self.inverse_mass),
        ];
        let rows = [
            (0, &uniform),
            (1, &mesh.dirichlet),
            (9, &self.inverse_mass),
            (10, &t.b.row_ptr),
            (11, &t.b.col_idx),
            (12, &t.b.values),
            (13, &t.bt.row_ptr),
            (14, &t.bt.col_idx),
            (15, &t.bt.values),
            (16, &t.laplacian.row_ptr),
            (17, &t.laplacian.col_idx),
            (18, &t.laplacian.values),
        ];
        vec![
            Dispatch { entry: "laplacian_inverse_mass", bind: k.bind(gpu, "laplacian_inverse_mass", &mass), groups: k.groups(unknowns as u32, 64) },
            Dispatch { entry: "laplacian_rows", bind: k.bind(gpu, "laplacian_rows", &rows), groups: k.groups(t.laplacian.n as u32, 64) },
        ]
    }

    /// 1/D per velocity unknown as the last dispatches left it (tests and checks).
    pub fn inverse_mass(&self) -> &wgpu::Buffer {
        &self.inverse_mass
    }
}
