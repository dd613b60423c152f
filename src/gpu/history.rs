//! The history's load on the device (shaders/history.wgsl) for the steps whose covered
//! elements the device assembles: trace points in a fixed layout of seven per element, placed
//! from the step's cover, and the load summed per velocity row with the particles' buoyancy, in
//! place of the host's history operator, its buoyancy load and their upload.

use super::history_twins::rule_table;
use super::kernels::{Dispatch, Kernels};
use super::ops::run;
use super::penalized::{PenalizedMesh, PenalizedSlots};
use super::Gpu;
use crate::fem::Space;
use anyhow::Result;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct HistoryParams {
    elements: u32,
    rows: u32,
    nodes: u32,
    pad: u32,
    rho: f64,
    inv_dt: f64,
    excess_scale: f64,
    pad2: f64,
    gravity: [f64; 2],
}

/// The mesh's corners, areas and rule (fixed).
pub struct HistoryMesh {
    elements: usize,
    rule: wgpu::Buffer,
    corners: wgpu::Buffer,
    areas: wgpu::Buffer,
}

impl HistoryMesh {
    pub fn new(gpu: &Gpu, space: &Space) -> Result<HistoryMesh> {
        let m = &space.mesh;
        let corners: Vec<f64> = m.triangles.iter().flat_map(|t| t.iter().flat_map(|&i| m.points[i])).collect();
        let areas: Vec<f64> = (0..m.triangles.len()).map(|t| m.area(t)).collect();
        Ok(HistoryMesh { elements: m.triangles.len(), rule: gpu.upload("rule", &rule_table())?, corners: gpu.upload("corners", &corners)?, areas: gpu.upload("areas", &areas)? })
    }
}

/// The step's trace points and history, and the dispatch that loads the history into `rhs_v`.
pub struct DeviceHistory {
    pub n_points: usize,
    pub points: wgpu::Buffer,
    pub history: wgpu::Buffer,
    pub load: Dispatch,
}

/// ρ, Δt, the BDF mass factor of the step and gravity.
pub struct HistoryScales {
    pub rho: f64,
    pub dt: f64,
    pub mass_factor: f64,
    pub gravity: [f64; 2],
}

impl DeviceHistory {
    /// Places this step's trace points (once) and binds the load into `rhs_v`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(gpu: &Gpu, k: &Kernels, hm: &HistoryMesh, pm: &PenalizedMesh, slots: &PenalizedSlots, tri_nodes: &wgpu::Buffer, scales: HistoryScales, rhs_v: &wgpu::Buffer) -> Result<DeviceHistory> {
        let n_points = 7 * hm.elements;
        let rows = 2 * pm.n_nodes;
        let params = gpu.uniform(
            "history",
            &HistoryParams {
                elements: hm.elements as u32,
                rows: rows as u32,
                nodes: pm.n_nodes as u32,
                pad: 0,
                rho: scales.rho,
                inv_dt: 1.0 / scales.dt,
                excess_scale: 1.0 / scales.mass_factor,
                pad2: 0.0,
                gravity: scales.gravity,
            },
        );
        let points = gpu.zeros("trace points", 8 * n_points as u64)?;
        let history = gpu.zeros("history", 8 * n_points as u64)?;
        let common = [(0, &params), (1, &hm.rule), (4, &slots.slot_of), (5, &slots.density)];
        let mut place = common.to_vec();
        place.extend([(2, &hm.corners), (11, &points)]);
        let place = Dispatch { entry: "history_points", bind: k.bind(gpu, "history_points", &place), groups: k.groups(n_points as u32, 64) };
        run(gpu, k, &[std::slice::from_ref(&place)]);
        let mut load = common.to_vec();
        load.extend([(3, &hm.areas), (6, &slots.mass_local), (7, &pm.dirichlet), (8, &pm.node_ptr), (9, &pm.node_elements), (10, tri_nodes), (12, &history), (13, rhs_v)]);
        let load = Dispatch { entry: "history_load", bind: k.bind(gpu, "history_load", &load), groups: k.groups(rows as u32, 64) };
        Ok(DeviceHistory { n_points, points, history, load })
    }
}
