//! ŝ and the Schur blocks of a group whose blocks the inner PCG applies through their band
//! factors, without the blocks' dense inverses: with Â = L Lᵀ on a block,
//! b_iᵀ Â⁻¹ b_j = (L⁻¹ b_i) · (L⁻¹ b_j), so each pressure row whose ŝ is read gets one column
//! w = L⁻¹ b (b: its B row on the block) per block its B row meets, by one forward sweep from
//! the row's first unknown in the block (w is zero above it). A block of m rows then costs its
//! columns' forward sweeps (about m / 8 of them, half as long as m on average) where its
//! inverse took m forward and back solves, and W holds a fraction of the m² inverse entries.
//! The sweeps use the f32 factors the PCG applies, so ŝ is the estimate for the Â actually used.
//! Kernels: cluster.wgsl's `column_scatter`, `column_solve`, schur.wgsl's `column_norms`,
//! `column_pairs`; CPU twins in gpu::schur_columns_twins, same names.

use super::twins::BlockTables;
use crate::cpu::Csr32;

/// The columns of one group: one per (pressure row, block) where the row's B entries meet one
/// of the group's blocks, for the rows given, ordered by row and then block.
#[derive(Clone, Debug, Default)]
pub struct ColumnTables {
    /// Per column: its pressure row, its block, its first local row in the block (the row's
    /// first unknown there), its first entry of W.
    pub columns: Vec<[u32; 4]>,
    /// Per pressure row (n + 1 entries): its first column.
    pub row_columns: Vec<u32>,
    /// Entries of W: Σ over columns of (block rows − first row).
    pub entries: usize,
}

impl ColumnTables {
    /// The columns of every swept group (None for the others) for `rows` (sorted, distinct)
    /// of B, found for all groups in one pass over the rows, shared across the host's threads;
    /// `dof_group`, `dof_row`: each velocity unknown's group and row in it
    /// (cluster::dof_tables).
    pub fn for_groups(b: &Csr32, rows: &[u32], groups: &[BlockTables], swept: &[bool], dof_group: &[u32], dof_row: &[u32]) -> Vec<Option<ColumnTables>> {
        // Per run of rows: (row, group, block, first local row) in row order, then by group
        // and block.
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let per_run = rows.len().div_ceil(threads).max(1);
        let mut runs: Vec<Vec<[u32; 4]>> = vec![Vec::new(); rows.len().div_ceil(per_run)];
        crate::parallel::for_each_shared(&mut runs, |k, out| {
            for &r in &rows[k * per_run..((k + 1) * per_run).min(rows.len())] {
                let start = out.len();
                for e in b.row_ptr[r as usize] as usize..b.row_ptr[r as usize + 1] as usize {
                    let d = b.col_idx[e] as usize;
                    let g = dof_group[d] as usize;
                    if g < groups.len() && swept[g] {
                        let t = &groups[g];
                        let q = dof_row[d];
                        let blk = t.row_block[q as usize];
                        out.push([r, g as u32, blk, q - t.block_start[blk as usize]]);
                    }
                }
                out[start..].sort_unstable();
                let mut kept = start;
                for n in start..out.len() {
                    if n == start || out[n][1..3] != out[kept - 1][1..3] {
                        out[kept] = out[n];
                        kept += 1;
                    }
                }
                out.truncate(kept);
            }
        });
        let mut tables: Vec<Option<ColumnTables>> = swept.iter().map(|&s| s.then(|| ColumnTables { row_columns: vec![0; b.n_rows() + 1], ..Default::default() })).collect();
        for &[r, g, blk, first] in runs.iter().flatten() {
            let (t, c) = (&groups[g as usize], tables[g as usize].as_mut().expect("a swept group"));
            let m = t.block_start[blk as usize + 1] - t.block_start[blk as usize];
            c.columns.push([r, blk, first, c.entries as u32]);
            c.entries += (m - first) as usize;
            c.row_columns[r as usize + 1] += 1;
        }
        for c in tables.iter_mut().flatten() {
            for r in 0..b.n_rows() {
                c.row_columns[r + 1] += c.row_columns[r];
            }
        }
        tables
    }

    /// The columns of pressure row r.
    pub fn of_row(&self, r: usize) -> &[[u32; 4]] {
        &self.columns[self.row_columns[r] as usize..self.row_columns[r + 1] as usize]
    }
}

/// The pressure rows whose ŝ the setup reads: the patch's rows and the Schur blocks' rows,
/// sorted and distinct.
pub fn read_rows(patch: &crate::cpu::SchurPatch, pressure: Option<&BlockTables>) -> Vec<u32> {
    let mut rows: Vec<u32> = patch.mass_inverse.iter().map(|p| p[1]).chain(pressure.iter().flat_map(|p| p.block_dofs.iter().copied())).collect();
    rows.sort_unstable();
    rows.dedup();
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
        let c = ColumnTables::for_groups(&b, &[0, 1], std::slice::from_ref(&t), &[true], &dof_group, &dof_row).remove(0).unwrap();
        assert_eq!(c.columns, [[0, 0, 1, 0], [1, 0, 0, 2]]);
        assert_eq!((c.row_columns.as_slice(), c.entries), (&[0, 1, 2, 2][..], 5));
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
}
