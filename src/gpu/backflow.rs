//! The outlet's backflow stabilization on the device (shaders/backflow.wgsl). It depends on
//! u^n, so the exported A and K leave it out; each step's assembly adds it to A's outlet
//! entries from the device's u, and the refinement patches the same term into its f64 K.

use super::kernels::{Dispatch, Kernels};
use super::Gpu;
use crate::cpu::{BackflowTable, Csr32};
use anyhow::Result;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct BackflowParams {
    n_entries: u32,
    n_nodes: u32,
    pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Term {
    point: u32,
    coef: f32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Entry {
    index: u32,
    base: f32,
}

pub struct DeviceBackflow {
    /// outlet_backflow over the table's entries, writing A's values and `term`.
    pub dispatch: Dispatch,
    /// The term of each entry, for the f64 system's patch.
    pub term: wgpu::Buffer,
}

impl DeviceBackflow {
    /// For the table of the exported `a` (whose device values are `a_values`) and the device
    /// velocity `u` of `n_nodes` P2 nodes; None where the term touches nothing.
    /// With `rebase`, each entry's base is taken from the device's `a_values` (where the device
    /// assembled them) instead of the exported `a`.
    #[allow(clippy::too_many_arguments)] // one argument per binding or setting, as the kernels take them
    pub fn new(gpu: &Gpu, k: &Kernels, table: &BackflowTable, a: &Csr32, a_values: &wgpu::Buffer, u: &wgpu::Buffer, n_nodes: usize, rebase: bool) -> Result<Option<DeviceBackflow>> {
        let n = table.a_index.len();
        if n == 0 {
            return Ok(None);
        }
        let params = gpu.uniform("backflow", &BackflowParams { n_entries: n as u32, n_nodes: n_nodes as u32, pad: [0; 2] });
        let terms: Vec<Term> = table.term_point.iter().zip(&table.term_coef).map(|(&point, &coef)| Term { point, coef }).collect();
        let entries: Vec<Entry> = table.a_index.iter().map(|&index| Entry { index, base: a.values[index as usize] }).collect();
        let points = gpu.upload("outlet points", &table.points)?;
        let term_ptr = gpu.upload("backflow term_ptr", &table.term_ptr)?;
        let terms = gpu.upload("backflow terms", &terms)?;
        let entries = gpu.upload("backflow entries", &entries)?;
        let term = gpu.zeros("backflow term", 4 * n as u64)?;
        let groups = k.groups(n as u32, 64);
        if rebase {
            let bind = k.bind(gpu, "backflow_rebase", &[(0, &params), (4, &entries), (6, a_values)]);
            super::ops::run(gpu, k, &[&[Dispatch { entry: "backflow_rebase", bind, groups }]]);
        }
        let bind = k.bind(gpu, "outlet_backflow", &[(0, &params), (1, &points), (2, &term_ptr), (3, &terms), (4, &entries), (5, u), (6, a_values), (7, &term)]);
        Ok(Some(DeviceBackflow { dispatch: Dispatch { entry: "outlet_backflow", bind, groups }, term }))
    }
}
