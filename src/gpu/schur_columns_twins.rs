//! CPU twins of the column kernels (column_tables.wgsl's `column_count`, `column_fill`,
//! cluster.wgsl's `column_scatter`, `column_solve`, schur.wgsl's `column_norms`,
//! `column_pairs`; gpu::schur_columns says what they compute), in the kernels' order of
//! operations.

use super::schur_columns::ColumnTables;
use super::twins::BlockTables;

/// Distinct blocks one pressure row's columns may meet (column_tables.wgsl).
pub const MAX_ROW_COLUMNS: usize = 32;

fn rows_of(t: &BlockTables, blk: u32) -> u32 {
    t.block_start[blk as usize + 1] - t.block_start[blk as usize]
}

/// Row r's distinct blocks of group g in increasing order, each as (block, its least local
/// row that r's B row meets); None where there are more than MAX_ROW_COLUMNS.
fn row_blocks(b: &crate::cpu::Csr32, r: u32, g: u32, (dof_group, dof_row): (&[u32], &[u32]), t: &BlockTables) -> Option<Vec<[u32; 2]>> {
    let mut out: Vec<[u32; 2]> = Vec::new();
    for e in b.row_ptr[r as usize] as usize..b.row_ptr[r as usize + 1] as usize {
        let d = b.col_idx[e] as usize;
        if dof_group[d] != g {
            continue;
        }
        let q = dof_row[d];
        let blk = t.row_block[q as usize];
        let first = q - t.block_start[blk as usize];
        match out.binary_search_by_key(&blk, |c| c[0]) {
            Ok(i) => out[i][1] = out[i][1].min(first),
            Err(_) if out.len() == MAX_ROW_COLUMNS => return None,
            Err(i) => out.insert(i, [blk, first]),
        }
    }
    Some(out)
}

/// column_count's results for one group: per pressure row its columns and their W entries
/// (zero at the rows not read), the longest column, and whether a row met more than
/// MAX_ROW_COLUMNS blocks.
pub struct ColumnCounts {
    pub row_count: Vec<u32>,
    pub row_entries: Vec<u32>,
    pub longest: u32,
    pub overflow: bool,
}

/// Each read row's columns in group g and their entries of W.
pub fn column_count(b: &crate::cpu::Csr32, rows: &[u32], g: u32, dofs: (&[u32], &[u32]), t: &BlockTables) -> ColumnCounts {
    let n = b.n_rows();
    let mut out = ColumnCounts { row_count: vec![0; n], row_entries: vec![0; n], longest: 0, overflow: false };
    for &r in rows {
        let Some(blocks) = row_blocks(b, r, g, dofs, t) else {
            out.overflow = true;
            continue;
        };
        out.row_count[r as usize] = blocks.len() as u32;
        for [blk, first] in blocks {
            let len = rows_of(t, blk) - first;
            out.row_entries[r as usize] += len;
            out.longest = out.longest.max(len);
        }
    }
    out
}

/// Each read row's columns in group g, from its first column `row_columns[r]` and first entry
/// of W `row_at[r]` (the exclusive scans of column_count's counts).
pub fn column_fill(b: &crate::cpu::Csr32, rows: &[u32], g: u32, dofs: (&[u32], &[u32]), t: &BlockTables, (row_columns, row_at): (&[u32], &[u32]), columns: &mut [[u32; 4]]) {
    for &r in rows {
        let Some(blocks) = row_blocks(b, r, g, dofs, t) else { continue };
        let (mut c, mut at) = (row_columns[r as usize] as usize, row_at[r as usize]);
        for [blk, first] in blocks {
            columns[c] = [r, blk, first, at];
            c += 1;
            at += rows_of(t, blk) - first;
        }
    }
}

/// Each column of W: zeros, then its B row's values at its block's rows (from its first row).
pub fn column_scatter(b: &crate::cpu::Csr32, g: u32, dof_group: &[u32], dof_row: &[u32], t: &BlockTables, c: &ColumnTables, w: &mut [f32]) {
    for &[r, blk, first, at] in &c.columns {
        let (at, len) = (at as usize, (rows_of(t, blk) - first) as usize);
        w[at..at + len].fill(0.0);
        for e in b.row_ptr[r as usize] as usize..b.row_ptr[r as usize + 1] as usize {
            let d = b.col_idx[e] as usize;
            if dof_group[d] == g && t.row_block[dof_row[d] as usize] == blk {
                let local = dof_row[d] - t.block_start[blk as usize];
                w[at + (local - first) as usize] = b.values[e];
            }
        }
    }
}

/// Each column w ← L⁻¹ w by rows from its first, with the band factor by rows (entry j·w + d:
/// L[j][j − d], 1 / L[j][j] at d = 0; cluster_band).
pub fn column_solve(t: &BlockTables, band_offset: &[u32], by_row: &[f32], c: &ColumnTables, w: &mut [f32]) {
    for &[_, blk, first, at] in &c.columns {
        let (band, base) = (t.block_band[blk as usize] as usize, band_offset[blk as usize] as usize);
        let width = band + 1;
        for s in 0..(rows_of(t, blk) - first) as usize {
            let k = first as usize + s;
            let mut v = w[at as usize + s];
            for d in 1..=band.min(s) {
                v -= by_row[base + k * width + d] * w[at as usize + s - d];
            }
            w[at as usize + s] = v * by_row[base + k * width];
        }
    }
}

/// ŝ_r += Σ over row r's columns of |w|².
pub fn column_norms(t: &BlockTables, c: &ColumnTables, w: &[f32], s_hat: &mut [f32]) {
    for (r, s_r) in s_hat.iter_mut().enumerate().take(c.row_columns.len() - 1) {
        let mut s = 0.0f32;
        for &[_, blk, first, at] in c.of_row(r) {
            for &v in &w[at as usize..at as usize + (rows_of(t, blk) - first) as usize] {
                s += v * v;
            }
        }
        *s_r += s;
    }
}

/// Each Schur-block entry (i, j) on or above its diagonal += Σ over the blocks both rows'
/// columns share of w_i · w_j (from the later first row on).
pub fn column_pairs(t: &BlockTables, c: &ColumnTables, w: &[f32], p: &BlockTables, dense: &mut [f32]) {
    for (e, (i, j)) in super::cluster_twins::upper_pairs(p) {
        let mut s = 0.0f32;
        for &[_, blk, first_i, at_i] in c.of_row(i) {
            for &[_, blk_j, first_j, at_j] in c.of_row(j) {
                if blk_j != blk {
                    continue;
                }
                for k in first_i.max(first_j)..rows_of(t, blk) {
                    s += w[(at_i + k - first_i) as usize] * w[(at_j + k - first_j) as usize];
                }
            }
        }
        dense[e] += s;
    }
}
