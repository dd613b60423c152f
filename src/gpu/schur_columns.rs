//! ŝ and the Schur blocks of a group whose blocks the inner PCG applies through their band
//! factors, without the blocks' dense inverses: with Â = L Lᵀ on a block,
//! b_iᵀ Â⁻¹ b_j = (L⁻¹ b_i) · (L⁻¹ b_j), so each pressure row whose ŝ is read gets one column
//! w = L⁻¹ b (b: its B row on the block) per block its B row meets, by one forward sweep from
//! the row's first unknown in the block (w is zero above it). A block of m rows then costs its
//! columns' forward sweeps (about m / 8 of them, half as long as m on average) where its
//! inverse took m forward and back solves, and W holds a fraction of the m² inverse entries.
//! The sweeps use the f32 factors the PCG applies, so ŝ is the estimate for the Â actually used.
//! The column table is made on the device too (column_tables.wgsl, `DeviceColumns::make`):
//! the host only sorts the read rows. Kernels: column_tables.wgsl's `column_count`,
//! `column_fill`, cluster.wgsl's `column_scatter`, `column_solve`, schur.wgsl's
//! `column_norms`, `column_pairs`; CPU twins in gpu::schur_columns_twins, same names.

use super::kernels::{Dispatch, Kernels};
use super::ops::{run, scan};
use super::pcg::DeviceBlocks;
use super::schur_columns_twins::{column_count, column_fill, MAX_ROW_COLUMNS};
use super::twins::BlockTables;
use super::Gpu;
use crate::cpu::Csr32;
use anyhow::{bail, Result};

/// The columns of one group: one per (pressure row, block) where the row's B entries meet one
/// of the group's blocks, for the rows given, ordered by row and then block.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ColumnTables {
    /// Per column: its pressure row, its block, its first local row in the block (the row's
    /// first unknown there), its first entry of W.
    pub columns: Vec<[u32; 4]>,
    /// Per pressure row (n + 1 entries): its first column.
    pub row_columns: Vec<u32>,
    /// Entries of W: Σ over columns of (block rows − first row).
    pub entries: usize,
    /// The most entries of one column (column_solve's rows).
    pub longest: u32,
}

impl ColumnTables {
    /// Group g's columns (its blocks `t`) for `rows` (sorted, distinct) of B, by the twins of
    /// the device's kernels; `dofs`: each velocity unknown's group and row in it
    /// (cluster::dof_tables).
    pub fn of_group(b: &Csr32, rows: &[u32], g: u32, t: &BlockTables, dofs: (&[u32], &[u32])) -> Result<ColumnTables> {
        let counts = column_count(b, rows, g, dofs, t);
        if counts.overflow {
            bail!("{}", too_many_blocks(g as usize));
        }
        let row_columns = super::contact_twins::exclusive_scan(&counts.row_count);
        let row_at = super::contact_twins::exclusive_scan(&counts.row_entries);
        let mut columns = vec![[0; 4]; row_columns[b.n_rows()] as usize];
        column_fill(b, rows, g, dofs, t, (&row_columns, &row_at), &mut columns);
        Ok(ColumnTables { columns, row_columns, entries: row_at[b.n_rows()] as usize, longest: counts.longest })
    }

    /// The columns of pressure row r.
    pub fn of_row(&self, r: usize) -> &[[u32; 4]] {
        &self.columns[self.row_columns[r] as usize..self.row_columns[r + 1] as usize]
    }
}

fn too_many_blocks(g: usize) -> String {
    format!("a pressure row's B entries meet more than {MAX_ROW_COLUMNS} blocks of block group {g}: the band factors' columns cannot list them; set [solver] gpu_band_factors = false")
}

/// A swept group's columns W = L⁻¹ B_Pᵀ on the device: its column table, each pressure row's
/// first column, and W, in a buffer all swept groups share (each group's ŝ and Schur-block
/// shares are summed right after its columns are made).
pub struct DeviceColumns {
    pub columns: wgpu::Buffer,
    pub row_columns: wgpu::Buffer,
    pub w: wgpu::Buffer,
    pub count: u32,
    /// Its entries of W, and the most of one column (column_solve's rows).
    pub entries: usize,
    pub longest: u32,
}

/// Uniform of column_tables.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ColumnRows {
    n: u32,
    group: u32,
    np: u32,
    pad: u32,
}

impl DeviceColumns {
    /// The columns of each swept group (None for the others) for `rows` (read_rows) of B (its
    /// row pointers and columns on the device, `np` rows), made on the device from the
    /// groups' blocks and each unknown's group and row: one submission counts and scans every
    /// group's columns, one read-back gives their totals, a second submission writes them.
    /// W is sized for the group with the most entries. Returns the columns and W's entries
    /// summed over the groups.
    pub fn make(
        gpu: &Gpu,
        k: &Kernels,
        (b_row_ptr, b_col_idx, np): (&wgpu::Buffer, &wgpu::Buffer, usize),
        rows: &[u32],
        blocks: &[DeviceBlocks],
        swept: &[bool],
        (dof_group, dof_row): (&wgpu::Buffer, &wgpu::Buffer),
    ) -> Result<(Vec<Option<DeviceColumns>>, usize)> {
        if !swept.iter().any(|&s| s) {
            return Ok((blocks.iter().map(|_| None).collect(), 0));
        }
        let read_rows = gpu.upload("column read rows", rows)?;
        let (row_count, row_entries) = (gpu.zeros("column row count", 4 * np as u64)?, gpu.zeros("column row entries", 4 * np as u64)?);
        let totals = gpu.zeros("column totals", 16 * blocks.len() as u64)?;
        let per_row = k.groups(rows.len() as u32, 64);
        let mut scanned = Vec::new();
        let mut counting = Vec::new();
        for (g, d) in blocks.iter().enumerate().filter(|&(g, _)| swept[g]) {
            let prm = gpu.uniform("column rows", &ColumnRows { n: rows.len() as u32, group: g as u32, np: np as u32, pad: 0 });
            let (row_columns, row_at) = (gpu.zeros("row columns", 4 * (np as u64 + 1))?, gpu.zeros("row column entries", 4 * (np as u64 + 1))?);
            let own = [(0, &prm), (1, &read_rows), (2, b_row_ptr), (3, b_col_idx), (4, dof_group), (5, dof_row), (6, &d.row_block), (7, &d.block_start)];
            let bind = k.bind(gpu, "column_count", &[own.as_slice(), &[(8, &row_count), (9, &row_entries), (10, &totals)]].concat());
            counting.push(Dispatch { entry: "column_count", bind, groups: per_row });
            counting.extend(scan(gpu, k, np, &row_count, &row_columns)?);
            counting.extend(scan(gpu, k, np, &row_entries, &row_at)?);
            let bind = k.bind(gpu, "column_totals", &[(0, &prm), (10, &totals), (11, &row_columns), (12, &row_at)]);
            counting.push(Dispatch { entry: "column_totals", bind, groups: (1, 1) });
            scanned.push((g, prm, row_columns, row_at));
        }
        run(gpu, k, &[&counting]);
        let sums: Vec<u32> = gpu.read(&totals, 4 * blocks.len())?;
        if let Some(g) = (0..blocks.len()).find(|&g| sums[4 * g + 3] != 0) {
            bail!("{}", too_many_blocks(g));
        }
        let most = scanned.iter().map(|(g, ..)| sums[4 * g + 1]).max().unwrap_or(0);
        let w = gpu.zeros("schur columns", 4 * most as u64)?;
        let mut out: Vec<Option<DeviceColumns>> = blocks.iter().map(|_| None).collect();
        let mut filling = Vec::new();
        for (g, prm, row_columns, row_at) in scanned {
            let d = &blocks[g];
            let columns = gpu.zeros("column table", 16 * sums[4 * g] as u64)?;
            let own = [(0, &prm), (1, &read_rows), (2, b_row_ptr), (3, b_col_idx), (4, dof_group), (5, dof_row), (6, &d.row_block), (7, &d.block_start)];
            let bind = k.bind(gpu, "column_fill", &[own.as_slice(), &[(11, &row_columns), (12, &row_at), (13, &columns)]].concat());
            filling.push(Dispatch { entry: "column_fill", bind, groups: per_row });
            out[g] = Some(DeviceColumns { columns, row_columns, w: w.clone(), count: sums[4 * g], entries: sums[4 * g + 1] as usize, longest: sums[4 * g + 2] });
        }
        run(gpu, k, &[&filling]);
        let entries = out.iter().flatten().map(|c| c.entries).sum();
        Ok((out, entries))
    }

    /// The table as the twins make it (ColumnTables), read back (`np` pressure rows).
    pub fn read(&self, gpu: &Gpu, np: usize) -> Result<ColumnTables> {
        let columns: Vec<[u32; 4]> = gpu.read::<u32>(&self.columns, 4 * self.count as usize)?.chunks(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
        Ok(ColumnTables { columns, row_columns: gpu.read(&self.row_columns, np + 1)?, entries: self.entries, longest: self.longest })
    }
}

/// The pressure rows whose ŝ the setup reads: the patch's rows and the Schur blocks' rows,
/// sorted and distinct (by a bit per pressure row up to the largest: no sort).
pub fn read_rows(patch: &crate::cpu::SchurPatch, pressure: Option<&BlockTables>) -> Vec<u32> {
    let all = || patch.mass_inverse.iter().map(|p| p[1]).chain(pressure.iter().flat_map(|p| p.block_dofs.iter().copied()));
    let Some(last) = all().max() else { return Vec::new() };
    let mut bits = vec![0u64; last as usize / 64 + 1];
    all().for_each(|r| bits[r as usize / 64] |= 1 << (r % 64));
    let mut rows = Vec::new();
    for (w, &word) in bits.iter().enumerate() {
        let mut rest = word;
        while rest != 0 {
            rows.push(64 * w as u32 + rest.trailing_zeros());
            rest &= rest - 1;
        }
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::cluster_twins::{cluster_factors, NO_GROUP};
    use crate::gpu::schur_columns_twins::{column_norms, column_pairs, column_scatter, column_solve};
    use crate::gpu::twins::band_offsets;

    /// One block of unknowns 0, 1, 2 (A tridiagonal) and unknown 3 outside; B rows 0 and 1
    /// meet the block, row 2 does not, row 1 from the block's first row, row 0 from its second.
    #[test]
    fn the_columns_give_b_a_inverse_bt_on_the_block() {
        let a = Csr32 { row_ptr: vec![0, 2, 5, 7, 8], col_idx: vec![0, 1, 0, 1, 2, 1, 2, 3], values: vec![4.0, 1.0, 1.0, 3.0, 1.0, 1.0, 2.0, 1.0] };
        let b = Csr32 { row_ptr: vec![0, 2, 4, 5], col_idx: vec![1, 2, 0, 3, 3], values: vec![1.0, -2.0, 0.5, 1.0, 1.0] };
        let blocks = [crate::cpu::Block { dofs: vec![0, 1, 2], band: 1, inverse: vec![] }];
        let t = BlockTables::new(&blocks);
        let (dof_group, dof_row) = (vec![0, 0, 0, NO_GROUP], vec![0, 1, 2, 0]);
        let c = ColumnTables::of_group(&b, &[0, 1], 0, &t, (&dof_group, &dof_row)).unwrap();
        assert_eq!(c.columns, [[0, 0, 1, 0], [1, 0, 0, 2]]);
        assert_eq!((c.row_columns.as_slice(), c.entries, c.longest), (&[0, 1, 2, 2][..], 5, 3));
        let (by_row, _, ok) = cluster_factors(&a.row_ptr, &a.col_idx, &a.values, &[0, 1, 2], 1, |d| (d < 3).then_some(d));
        assert!(ok);
        let mut w = vec![f32::NAN; c.entries];
        column_scatter(&b, 0, &dof_group, &dof_row, &t, &c, &mut w);
        column_solve(&t, &band_offsets(&t).0, &by_row, &c, &mut w);
        let mut s_hat = vec![0.0f32; 3];
        column_norms(&t, &c, &w, &mut s_hat);
        // A⁻¹ = adj(A) / det(A), det = 18; b_0 = (0, 1, −2), b_1 = (0.5, 0, 0).
        let inv = [[5.0, -2.0, 1.0], [-2.0, 8.0, -4.0], [1.0, -4.0, 11.0]].map(|r: [f64; 3]| r.map(|v| v / 18.0));
        let quad = |x: [f64; 3], y: [f64; 3]| (0..3).map(|i| (0..3).map(|j| x[i] * inv[i][j] * y[j]).sum::<f64>()).sum::<f64>();
        let (b0, b1) = ([0.0, 1.0, -2.0], [0.5, 0.0, 0.0]);
        for (got, want) in s_hat.iter().zip([quad(b0, b0), quad(b1, b1), 0.0]) {
            assert!((*got as f64 - want).abs() < 1e-6, "ŝ {s_hat:?}: want {want}");
        }
        // One Schur block over rows 0 and 1: its upper entries (0,0), (0,1), (1,1).
        let p = BlockTables::new(&[crate::cpu::Block { dofs: vec![0, 1], band: 1, inverse: vec![] }]);
        let mut dense = vec![0.0f32; 4];
        column_pairs(&t, &c, &w, &p, &mut dense);
        for (e, want) in [(0, quad(b0, b0)), (1, quad(b0, b1)), (3, quad(b1, b1))] {
            assert!((dense[e] as f64 - want).abs() < 1e-6, "pair entry {e}: {} against {want}", dense[e]);
        }
    }

    /// The rows read: the patch's and the Schur blocks', sorted, each once; none without any.
    #[test]
    fn the_read_rows_are_sorted_and_distinct() {
        let patch = crate::cpu::SchurPatch { mass_inverse: vec![[130, 130], [3, 3], [64, 64], [63, 63]], ..Default::default() };
        let blocks = [crate::cpu::Block { dofs: vec![200, 3, 0], band: 0, inverse: vec![] }, crate::cpu::Block { dofs: vec![64, 127, 128], band: 0, inverse: vec![] }];
        let t = BlockTables::new(&blocks);
        assert_eq!(read_rows(&patch, Some(&t)), [0, 3, 63, 64, 127, 128, 130, 200]);
        assert_eq!(read_rows(&patch, None), [3, 63, 64, 130]);
        assert!(read_rows(&crate::cpu::SchurPatch::default(), None).is_empty());
    }

    /// A pressure row whose B entries meet more blocks than a column table row holds is an
    /// error naming the key that avoids the columns; one block fewer lists them all, in block
    /// order, each from the row's first unknown there.
    #[test]
    fn a_row_meeting_too_many_blocks_is_a_clear_error() {
        use crate::gpu::schur_columns_twins::MAX_ROW_COLUMNS;
        for blocks in [MAX_ROW_COLUMNS, MAX_ROW_COLUMNS + 1] {
            // Block k holds unknowns 2k, 2k + 1; the row meets each block's second unknown,
            // in reverse order.
            let list: Vec<crate::cpu::Block> = (0..blocks as u32).map(|k| crate::cpu::Block { dofs: vec![2 * k, 2 * k + 1], band: 1, inverse: vec![] }).collect();
            let t = BlockTables::new(&list);
            let dof_row: Vec<u32> = (0..2 * blocks as u32).collect();
            let dof_group = vec![0; 2 * blocks];
            let cols: Vec<u32> = (0..blocks as u32).rev().map(|k| 2 * k + 1).collect();
            let b = Csr32 { row_ptr: vec![0, blocks as u32], values: vec![1.0; blocks], col_idx: cols };
            let got = ColumnTables::of_group(&b, &[0], 0, &t, (&dof_group, &dof_row));
            match blocks > MAX_ROW_COLUMNS {
                true => assert!(got.unwrap_err().to_string().contains("gpu_band_factors = false")),
                false => {
                    let c = got.unwrap();
                    let want: Vec<[u32; 4]> = (0..blocks as u32).map(|k| [0, k, 1, k]).collect();
                    assert_eq!((c.columns, c.entries, c.longest), (want, blocks, 1));
                }
            }
        }
    }
}
