//! The convection load N(w) = ∫ ρ (w·∇)w·v of the steady solves on the device
//! (shaders/convection.wgsl): the tables it reads and its dispatch.

use super::kernels::{Dispatch, Kernels};
use super::Gpu;
use crate::cpu::CpuFluid;
use crate::fem::basis::bary_gradients;
use anyhow::Result;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ConvectionParams {
    n_nodes: u32,
    density: f32,
    pad: [u32; 2],
}

/// What `convection_load` reads besides w: the elements of each free velocity node and each
/// element's nodes and geometry.
pub struct ConvectionTables {
    pub n_nodes: u32,
    pub density: f32,
    pub node_ptr: Vec<u32>,
    /// 8 · element + local node.
    pub node_refs: Vec<u32>,
    pub elem_nodes: Vec<u32>,
    /// Per element: [∇λ0, ∇λ1], [∇λ2, area, 0].
    pub elem_geom: Vec<[f32; 4]>,
}

impl ConvectionTables {
    /// For the host's mesh; nodes whose rows are Dirichlet rows at time `t` get no elements.
    pub fn new(host: &CpuFluid, t: f64) -> ConvectionTables {
        let space = &host.space;
        let n = space.n_velocity_nodes();
        let dirichlet = host.dirichlet_rows(t);
        let mut count = vec![0u32; n + 1];
        for el in &space.elements {
            for &a in el {
                if !dirichlet[space.ux(a)] {
                    count[a + 1] += 1;
                }
            }
        }
        for a in 0..n {
            count[a + 1] += count[a];
        }
        let node_ptr = count.clone();
        let mut node_refs = vec![0u32; node_ptr[n] as usize];
        let mut fill = count;
        for (t, el) in space.elements.iter().enumerate() {
            for (local, &a) in el.iter().enumerate() {
                if !dirichlet[space.ux(a)] {
                    node_refs[fill[a] as usize] = 8 * t as u32 + local as u32;
                    fill[a] += 1;
                }
            }
        }
        let mut elem_geom = Vec::with_capacity(2 * space.elements.len());
        for tri in &space.mesh.triangles {
            let (g, area) = bary_gradients(&tri.map(|i| space.mesh.points[i]));
            let f = |v: f64| v as f32;
            elem_geom.push([f(g[0][0]), f(g[0][1]), f(g[1][0]), f(g[1][1])]);
            elem_geom.push([f(g[2][0]), f(g[2][1]), f(area), 0.0]);
        }
        let elem_nodes = space.elements.iter().flat_map(|el| el.map(|a| a as u32)).collect();
        ConvectionTables { n_nodes: n as u32, density: host.problem.density as f32, node_ptr, node_refs, elem_nodes, elem_geom }
    }

    /// `convection_load` from the device's `w` into `load` (both 2 · n_nodes long).
    pub fn dispatch(&self, gpu: &Gpu, k: &Kernels, w: &wgpu::Buffer, load: &wgpu::Buffer) -> Result<Dispatch> {
        let params = gpu.uniform("convection", &ConvectionParams { n_nodes: self.n_nodes, density: self.density, pad: [0; 2] });
        let (ptr, refs) = (gpu.upload("convection node_ptr", &self.node_ptr)?, gpu.upload("convection node_refs", &self.node_refs)?);
        let (nodes, geom) = (gpu.upload("convection elem_nodes", &self.elem_nodes)?, gpu.upload("convection elem_geom", &self.elem_geom)?);
        let bind = k.bind(gpu, "convection_load", &[(0, &params), (1, &ptr), (2, &refs), (3, &nodes), (4, &geom), (5, w), (6, load)]);
        Ok(Dispatch { entry: "convection_load", bind, groups: k.groups(self.n_nodes, 64) })
    }
}
