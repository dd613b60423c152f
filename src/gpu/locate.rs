//! The mesh as the characteristics kernel reads it: f32 vertices, triangle vertex and P2 node
//! lists, the bucket grid of the CPU locator (or, on a structured rectangle, only its squares:
//! index arithmetic), and the kernel's parameter block.

use super::kernels::{Dispatch, Kernels};
use super::Gpu;
use crate::fem::Space;
use crate::mesh::PointLocator;
use anyhow::Result;

/// Uniform block of `trace_feet` (layout of `struct Trace` in characteristics.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct TraceParams {
    pub n_points: u32,
    pub n_nodes: u32,
    pub grid_nx: u32,
    pub grid_ny: u32,
    pub lo: [f32; 2],
    pub cell: [f32; 2],
    pub dt: f32,
    /// x-period of a periodic channel, 0 without one.
    pub period: f32,
    pub bdf2: u32,
    /// Rings of grid cells searched for the nearest point of a foot outside the mesh.
    pub max_rings: u32,
    /// 1 on a structured rectangle: the grid is its squares, located by index arithmetic, and
    /// a foot outside is clamped to the rectangle (its nearest point); the bucket tables are
    /// not read.
    pub structured: u32,
    pub pad: [u32; 3],
}

/// Rings searched for a foot outside the mesh: feet lie within a few cells of the boundary at
/// the CFL numbers the runs report, and the CPU twin uses the same bound.
pub const MAX_RINGS: u32 = 8;

pub struct MeshTables {
    pub vertices: Vec<[f32; 2]>,
    pub tri_vertices: Vec<u32>,
    pub tri_nodes: Vec<u32>,
    pub cell_start: Vec<u32>,
    pub cell_items: Vec<u32>,
    pub lo: [f32; 2],
    pub cell: [f32; 2],
    pub n: [u32; 2],
    pub n_nodes: u32,
    pub period: f32,
    pub structured: bool,
}

impl MeshTables {
    pub fn new(space: &Space, locator: &PointLocator) -> MeshTables {
        let m = &space.mesh;
        let (lo, cell, n, start, items) = match m.grid {
            // Bindings cannot be empty: one unread entry each.
            Some(n) => {
                let (lo, hi) = m.bounds();
                (lo, [(hi[0] - lo[0]) / n[0] as f64, (hi[1] - lo[1]) / n[1] as f64], n, &[0u32, 0][..], &[0u32][..])
            }
            None => locator.grid(),
        };
        MeshTables {
            vertices: m.points.iter().map(|p| [p[0] as f32, p[1] as f32]).collect(),
            tri_vertices: m.triangles.iter().flat_map(|t| t.map(|v| v as u32)).collect(),
            tri_nodes: space.elements.iter().flat_map(|e| e.map(|a| a as u32)).collect(),
            cell_start: start.to_vec(),
            cell_items: items.to_vec(),
            lo: [lo[0] as f32, lo[1] as f32],
            cell: [cell[0] as f32, cell[1] as f32],
            n: [n[0] as u32, n[1] as u32],
            n_nodes: space.n_velocity_nodes() as u32,
            period: m.period.unwrap_or(0.0) as f32,
            structured: m.grid.is_some(),
        }
    }

    pub fn params(&self, n_points: usize, dt: f64, bdf2: bool) -> TraceParams {
        TraceParams {
            n_points: n_points as u32,
            n_nodes: self.n_nodes,
            grid_nx: self.n[0],
            grid_ny: self.n[1],
            lo: self.lo,
            cell: self.cell,
            dt: dt as f32,
            period: self.period,
            bdf2: bdf2 as u32,
            max_rings: MAX_RINGS,
            structured: self.structured as u32,
            pad: [0; 3],
        }
    }
}

/// The mesh tables on the device, uploaded once per mesh.
pub struct MeshBuffers {
    pub vertices: wgpu::Buffer,
    pub tri_vertices: wgpu::Buffer,
    pub tri_nodes: wgpu::Buffer,
    cell_start: wgpu::Buffer,
    cell_items: wgpu::Buffer,
}

impl MeshTables {
    pub fn upload(&self, gpu: &Gpu) -> Result<MeshBuffers> {
        Ok(MeshBuffers {
            vertices: gpu.upload("vertices", &self.vertices)?,
            tri_vertices: gpu.upload("tri_vertices", &self.tri_vertices)?,
            tri_nodes: gpu.upload("tri_nodes", &self.tri_nodes)?,
            cell_start: gpu.upload("cell_start", &self.cell_start)?,
            cell_items: gpu.upload("cell_items", &self.cell_items)?,
        })
    }
}

impl MeshBuffers {
    /// `trace_feet` over `params.n_points` points, writing `history`.
    #[allow(clippy::too_many_arguments)]
    pub fn trace_dispatch(&self, gpu: &Gpu, k: &Kernels, params: &TraceParams, points: &wgpu::Buffer, u_now: &wgpu::Buffer, u_prev: &wgpu::Buffer, history: &wgpu::Buffer) -> Dispatch {
        let u = gpu.uniform("trace", params);
        let binds = [(0, &u), (1, points), (2, &self.vertices), (3, &self.tri_vertices), (4, &self.tri_nodes), (5, &self.cell_start), (6, &self.cell_items), (7, u_now), (8, u_prev), (9, history)];
        Dispatch { entry: "trace_feet", bind: k.bind(gpu, "trace_feet", &binds), groups: k.groups(params.n_points, 64) }
    }
}
