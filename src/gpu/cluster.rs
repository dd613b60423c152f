//! The inner PCG's block-Jacobi inverses and the Cahouet–Chabard tables' ŝ, computed on the
//! device from the step's A and B (cluster.wgsl, schur.wgsl), so the host only lists each
//! block's unknowns and band: the dense inverses (pipe-100: 19M entries) are neither computed
//! nor uploaded by the host. Needs SHADER_F64 (the factorization runs in f64); elsewhere the
//! host inverts the blocks as before.
//!
//! With the Schur blocks, the same estimate B Â⁻¹ Bᵀ is also assembled dense over each
//! cluster's particle vertices and inverted there, in place of 1/ŝ: the diagonal misses how
//! a cluster's pressures couple, and the outer count grew with h and 1/ε for it (`pipeflow
//! bench saddle`).

use super::cluster_twins::{DIRICHLET, NO_GROUP};
use super::kernels::{Dispatch, Kernels};
use super::ops::run;
use super::pcg::{DeviceBlocks, DeviceCsr};
use super::twins::BlockTables;
use super::Gpu;
use crate::cpu::SchurPatch;
use anyhow::Result;

/// Columns of the factorization per cluster_factor dispatch, and rows of the solves per
/// cluster_forward / cluster_back dispatch: few enough that no invocation loops past llvmpipe's
/// limit (a half band of 400: 8 × 7 × 400 and 32 × 400 iterations), many enough to keep the
/// dispatches near 38 per hundred unknowns of a group's largest block (580 for 1,536).
const FACTOR_STEPS: u32 = 8;
const SOLVE_STEPS: u32 = 32;
/// Pivots per schur_pair_invert dispatch (schur.wgsl's INVERT_STEPS): a 1,024-row block's
/// invocation loops 8 × 4 × 1,024 times per dispatch.
const INVERT_STEPS: u32 = 8;

/// Uniform of cluster.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Factor {
    blocks: u32,
    rows: u32,
    group: u32,
    steps: u32,
}

/// Uniform of schur.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Rows {
    n: u32,
    which: u32,
    pad: [u32; 2],
}

/// Per velocity unknown: its group of blocks (or NO_GROUP, DIRICHLET) and its row in the group.
pub fn dof_tables(groups: &[BlockTables], dirichlet: &[bool]) -> (Vec<u32>, Vec<u32>) {
    let mut group: Vec<u32> = dirichlet.iter().map(|&d| if d { DIRICHLET } else { NO_GROUP }).collect();
    let mut row = vec![0u32; dirichlet.len()];
    for (g, t) in groups.iter().enumerate() {
        for (q, &d) in t.block_dofs.iter().enumerate() {
            group[d as usize] = g as u32;
            row[d as usize] = q as u32;
        }
    }
    (group, row)
}

/// Largest Schur block (vertices of one cluster): its inversion is one workgroup's
/// Gauss–Jordan. Larger clusters keep the diagonal ŝ.
pub const MAX_SCHUR_BLOCK: usize = 1024;

/// The Schur blocks' pressure blocks for the velocity blocks `groups`: the patch's particle
/// vertices and its obstacle vertices, grouped by cluster, within `max_bytes` of inverses.
pub fn schur_block_tables(b: &crate::cpu::Csr32, groups: &[BlockTables], patch: &SchurPatch, max_bytes: u64) -> BlockTables {
    let (dof_group, dof_row) = dof_tables(groups, &patch.dirichlet);
    let vertices: Vec<u32> = patch.mass_inverse.iter().map(|p| p[0]).chain(patch.obstacle_vertices.iter().copied()).collect();
    super::cluster_twins::pressure_blocks(b, &vertices, groups, &dof_group, &dof_row, MAX_SCHUR_BLOCK, (max_bytes / 4) as usize)
}

/// The device setup of the block inverses and ŝ: recorded once per step's operators, run by
/// `run`, which also reports how many blocks were not positive definite.
pub struct DeviceSchur {
    dispatches: Vec<Dispatch>,
    failures: wgpu::Buffer,
}

/// Where the Cahouet–Chabard tables live on the device: the pressure mass inverse, and the
/// pressure Laplacian's values and, where its PCG's Jacobi reads it, its inverse diagonal (the
/// V-cycle computes its own diagonals).
pub struct SchurTargets<'a> {
    pub mass_inverse: &'a wgpu::Buffer,
    pub laplacian: Option<(&'a wgpu::Buffer, Option<&'a wgpu::Buffer>)>,
    /// The Schur blocks' pressure blocks, whose inverses are written here.
    pub pressure_blocks: Option<(&'a BlockTables, &'a DeviceBlocks)>,
}

impl DeviceSchur {
    #[allow(clippy::too_many_arguments)]
    pub fn new(gpu: &Gpu, k: &Kernels, a: &DeviceCsr, a_inv_diag: &wgpu::Buffer, b: &DeviceCsr, groups: &[BlockTables], blocks: &[DeviceBlocks], patch: &SchurPatch, targets: SchurTargets) -> Result<DeviceSchur> {
        let (dof_group, dof_row) = dof_tables(groups, &patch.dirichlet);
        let (dof_group, dof_row) = (gpu.upload("dof group", &dof_group)?, gpu.upload("dof row", &dof_row)?);
        let failures = gpu.zeros("factorization failures", 4)?;
        let counter = gpu.zeros("cluster counter", 4)?;
        let mut dispatches = Vec::new();
        for (g, (t, d)) in groups.iter().zip(blocks).enumerate() {
            let n_blocks = t.block_band.len();
            if n_blocks == 0 {
                continue;
            }
            let sizes: Vec<usize> = (0..n_blocks).map(|b| (t.block_start[b + 1] - t.block_start[b]) as usize).collect();
            let mut offsets = Vec::with_capacity(n_blocks);
            let mut entries = 0usize;
            for (b, &m) in sizes.iter().enumerate() {
                offsets.push(entries as u32);
                entries += m * (t.block_band[b] as usize + 1);
            }
            let largest = *sizes.iter().max().expect("a block") as u32;
            let (band, offsets, failed) = (gpu.upload("block band", &t.block_band)?, gpu.upload("band offset", &offsets)?, gpu.zeros("block failed", 4 * n_blocks as u64)?);
            let work = gpu.zeros("cluster band f64", 8 * entries as u64)?;
            let bind = |entry: &str, steps: u32| {
                let prm = gpu.uniform("cluster", &Factor { blocks: n_blocks as u32, rows: t.rows() as u32, group: g as u32, steps });
                let all = [(0, &prm), (1, &a.row_ptr), (2, &a.col_idx), (3, &a.values), (4, &d.block_start), (5, &d.block_entries), (6, &d.block_dofs), (7, &band), (8, &offsets), (9, &failed), (10, &dof_group), (11, &dof_row), (12, &d.row_block), (13, &work), (14, &d.inverses), (15, &counter), (16, &failures)];
                // Each entry point's layout holds only the bindings it uses.
                let used: &[u32] = match entry {
                    "cluster_reset" => &[15],
                    "cluster_advance" => &[0, 15],
                    "cluster_gather" => &[0, 1, 2, 3, 4, 6, 7, 8, 9, 10, 11, 13, 15],
                    "cluster_factor" => &[0, 4, 7, 8, 9, 13, 15],
                    "cluster_forward" | "cluster_back" => &[0, 4, 5, 7, 8, 12, 13, 14, 15],
                    _ => &[0, 1, 2, 3, 4, 5, 6, 9, 12, 14, 16],
                };
                let chosen: Vec<(u32, &wgpu::Buffer)> = all.iter().filter(|(b, _)| used.contains(b)).map(|&(b, buf)| (b, buf)).collect();
                k.bind(gpu, entry, &chosen)
            };
            let per_block = k.groups(n_blocks as u32, 1);
            let per_row = k.groups(t.rows() as u32, 64);
            let one = (1, 1);
            let (reset, advance_factor, advance_solve) = (bind("cluster_reset", 0), bind("cluster_advance", FACTOR_STEPS), bind("cluster_advance", SOLVE_STEPS));
            let step = |entry: &'static str, bind: &wgpu::BindGroup, groups| Dispatch { entry, bind: bind.clone(), groups };
            dispatches.push(step("cluster_reset", &reset, one));
            dispatches.push(Dispatch { entry: "cluster_gather", bind: bind("cluster_gather", 0), groups: per_block });
            let factor = bind("cluster_factor", FACTOR_STEPS);
            for _ in 0..largest.div_ceil(FACTOR_STEPS) {
                dispatches.push(step("cluster_factor", &factor, per_block));
                dispatches.push(step("cluster_advance", &advance_factor, one));
            }
            for entry in ["cluster_forward", "cluster_back"] {
                dispatches.push(step("cluster_reset", &reset, one));
                let solve = bind(entry, SOLVE_STEPS);
                for _ in 0..largest.div_ceil(SOLVE_STEPS) {
                    dispatches.push(step(entry, &solve, per_row));
                    dispatches.push(step("cluster_advance", &advance_solve, one));
                }
            }
            dispatches.push(Dispatch { entry: "cluster_fallback", bind: bind("cluster_fallback", 0), groups: per_row });
        }
        let np = b.n;
        let s_hat = gpu.zeros("schur diagonal", 4 * np as u64)?;
        let rows = |which: u32| gpu.uniform("schur rows", &Rows { n: np as u32, which, pad: [0; 2] });
        let u = rows(0);
        let bind = k.bind(gpu, "schur_jacobi", &[(0, &u), (1, &b.row_ptr), (2, &b.col_idx), (3, &b.values), (4, a_inv_diag), (5, &dof_group), (11, &s_hat)]);
        dispatches.push(Dispatch { entry: "schur_jacobi", bind, groups: k.groups(np as u32, 64) });
        for (g, d) in blocks.iter().enumerate() {
            let u = rows(g as u32);
            let bind = k.bind(gpu, "schur_blocks", &[(0, &u), (1, &b.row_ptr), (2, &b.col_idx), (3, &b.values), (5, &dof_group), (6, &dof_row), (7, &d.row_block), (8, &d.block_start), (9, &d.block_entries), (10, &d.inverses), (11, &s_hat)]);
            dispatches.push(Dispatch { entry: "schur_blocks", bind, groups: k.groups(np as u32, 64) });
        }
        if let Some((pt, pd)) = targets.pressure_blocks.filter(|(pt, _)| pt.rows() > 0) {
            let (entries, count) = (pt.entries() as u32, pt.block_band.len() as u32);
            let pair_rows = |which: u32| gpu.uniform("schur pair rows", &Rows { n: entries, which, pad: [count, 0] });
            let pressure = [(14, &pd.block_start), (15, &pd.block_entries), (16, &pd.block_dofs), (17, &pd.inverses)];
            let p_failed = gpu.zeros("schur block failed", 4 * count as u64)?;
            let u = pair_rows(0);
            let mut binds = vec![(0, &u), (1, &b.row_ptr), (2, &b.col_idx), (3, &b.values), (4, a_inv_diag), (5, &dof_group), (18, &p_failed)];
            binds.extend(pressure);
            dispatches.push(Dispatch { entry: "schur_pair_jacobi", bind: k.bind(gpu, "schur_pair_jacobi", &binds), groups: k.groups(entries, 64) });
            for (g, d) in blocks.iter().enumerate() {
                let u = pair_rows(g as u32);
                let mut binds = vec![(0, &u), (1, &b.row_ptr), (2, &b.col_idx), (3, &b.values), (5, &dof_group), (6, &dof_row), (7, &d.row_block), (8, &d.block_start), (9, &d.block_entries), (10, &d.inverses)];
                binds.extend(pressure);
                dispatches.push(Dispatch { entry: "schur_pair_blocks", bind: k.bind(gpu, "schur_pair_blocks", &binds), groups: k.groups(entries, 64) });
            }
            let largest = (0..count as usize).map(|b| pt.block_start[b + 1] - pt.block_start[b]).max().unwrap_or(0);
            for first_pivot in (0..largest).step_by(INVERT_STEPS as usize) {
                let u = pair_rows(first_pivot);
                let bind = k.bind(gpu, "schur_pair_invert", &[(0, &u), (14, &pd.block_start), (15, &pd.block_entries), (17, &pd.inverses), (18, &p_failed)]);
                dispatches.push(Dispatch { entry: "schur_pair_invert", bind, groups: k.groups(count, 1) });
            }
            let u = pair_rows(0);
            let bind = k.bind(gpu, "schur_pair_symmetrize", &[(0, &u), (11, &s_hat), (14, &pd.block_start), (15, &pd.block_entries), (16, &pd.block_dofs), (17, &pd.inverses), (18, &p_failed), (19, &failures)]);
            dispatches.push(Dispatch { entry: "schur_pair_symmetrize", bind, groups: k.groups(entries, 64) });
        }
        let mut patch_into = |pairs: &[[u32; 2]], invert: bool, table: &wgpu::Buffer| -> Result<()> {
            if pairs.is_empty() {
                return Ok(());
            }
            let u = gpu.uniform("schur patch", &Rows { n: pairs.len() as u32, which: invert as u32, pad: [0; 2] });
            let p = gpu.upload("schur patch pairs", pairs)?;
            let bind = k.bind(gpu, "schur_patch", &[(0, &u), (11, &s_hat), (12, &p), (13, table)]);
            dispatches.push(Dispatch { entry: "schur_patch", bind, groups: k.groups(pairs.len() as u32, 64) });
            Ok(())
        };
        patch_into(&patch.mass_inverse, true, targets.mass_inverse)?;
        if let Some((values, inv_diag)) = targets.laplacian {
            patch_into(&patch.laplacian_diagonal, false, values)?;
            if let Some(inv_diag) = inv_diag {
                let rows: Vec<[u32; 2]> = patch.laplacian_diagonal.iter().map(|&[_, i]| [i, i]).collect();
                patch_into(&rows, true, inv_diag)?;
            }
        }
        Ok(DeviceSchur { dispatches, failures })
    }

    /// Runs the setup; returns the number of blocks that fell back to their diagonal (velocity
    /// blocks to point Jacobi, Schur blocks to 1/ŝ).
    pub fn run(&self, gpu: &Gpu, k: &Kernels) -> Result<u32> {
        run(gpu, k, &[&self.dispatches]);
        Ok(gpu.read::<u32>(&self.failures, 1)?[0])
    }
}
