//! CPU twins of cluster.wgsl and schur.wgsl. `cluster_inverse`: the dense inverse of A on one
//! block of penalized unknowns, from A's f32 CSR values, by a banded Cholesky factorization in
//! f64 (the block's condition grows as 1/ε: f32 pivots would lose its soft modes) and one
//! forward and back substitution per column, stored in f32 between rows as the kernels do.
//! The block's unknowns are ordered along x, so its band is narrow: a lone disk at h = R/3 has
//! about 450 unknowns and a band of about 60.

use super::cluster_tables_twins::NONE;

/// Half bandwidth of A restricted to `dofs` (local order): the largest i − j over entries A_ij,
/// j ≤ i, with both unknowns in the block. `local` maps a global unknown to its local index.
pub fn block_band(row_ptr: &[u32], col_idx: &[u32], dofs: &[u32], local: impl Fn(u32) -> Option<u32>) -> u32 {
    let mut band = 0;
    for (i, &d) in dofs.iter().enumerate() {
        for k in row_ptr[d as usize] as usize..row_ptr[d as usize + 1] as usize {
            if let Some(j) = local(col_idx[k]) {
                band = band.max((i as u32).saturating_sub(j));
            }
        }
    }
    band
}

/// The block's entries of A in band storage: row i holds columns i − b ..= i, the diagonal first
/// (entry i·(b+1) + (i − j)).
pub fn cluster_gather(row_ptr: &[u32], col_idx: &[u32], values: &[f32], dofs: &[u32], band: usize, local: &impl Fn(u32) -> Option<u32>) -> Vec<f64> {
    let w = band + 1;
    let mut s = vec![0.0f64; dofs.len() * w];
    for (i, &d) in dofs.iter().enumerate() {
        for k in row_ptr[d as usize] as usize..row_ptr[d as usize + 1] as usize {
            if let Some(j) = local(col_idx[k]) {
                let j = j as usize;
                if j <= i && i - j <= band {
                    s[i * w + (i - j)] = values[k] as f64;
                }
            }
        }
    }
    s
}

/// Right-looking banded Cholesky in place (A = L Lᵀ, L in the same band storage), column by
/// column as the kernel's workgroup does it. False at the first pivot that is not positive.
pub fn cluster_factor(s: &mut [f64], m: usize, band: usize) -> bool {
    let w = band + 1;
    for j in 0..m {
        let pivot = s[j * w];
        if !(pivot > 0.0) {
            return false;
        }
        let d = pivot.sqrt();
        let last = (j + band).min(m - 1);
        for i in j + 1..=last {
            s[i * w + (i - j)] /= d;
        }
        s[j * w] = d;
        for i in j + 1..=last {
            for l in j + 1..=i {
                s[i * w + (i - l)] -= s[i * w + (i - j)] * s[l * w + (l - j)];
            }
        }
    }
    true
}

/// Row c of y = L⁻¹ e_c into `row` (zeros before c), as cluster_forward computes it: the f64
/// sums read the f32 values stored before.
pub fn cluster_forward(s: &[f64], m: usize, band: usize, c: usize, row: &mut [f32]) {
    let w = band + 1;
    row.iter_mut().take(c).for_each(|v| *v = 0.0);
    for i in c..m {
        let mut t = if i == c { 1.0 } else { 0.0 };
        for k in i.saturating_sub(band).max(c)..i {
            t -= s[i * w + (i - k)] * row[k] as f64;
        }
        row[i] = (t / s[i * w]) as f32;
    }
}

/// Then x = L⁻ᵀ y in place, from the last row up to row c: row c of A⁻¹ (its column c: A is
/// symmetric) from its diagonal on.
pub fn cluster_back(s: &[f64], m: usize, band: usize, c: usize, row: &mut [f32]) {
    let w = band + 1;
    for i in (c..m).rev() {
        let mut t = row[i] as f64;
        for k in i + 1..=(i + band).min(m - 1) {
            t -= s[k * w + (k - i)] * row[k] as f64;
        }
        row[i] = (t / s[i * w]) as f32;
    }
}

/// Each row's entries left of the diagonal from the rows above (`inverse`: m × m, row-major).
pub fn cluster_mirror(inverse: &mut [f32], m: usize) {
    for c in 0..m {
        for i in 0..c {
            inverse[c * m + i] = inverse[i * m + c];
        }
    }
}

/// A block whose factorization failed: 1 / diag(A) on its diagonal (`diagonal`: A's, in f32).
pub fn cluster_fallback(diagonal: &[f32]) -> Vec<f32> {
    let m = diagonal.len();
    let mut out = vec![0.0f32; m * m];
    (0..m).for_each(|i| out[i * m + i] = 1.0 / diagonal[i]);
    out
}

/// A's diagonal on the block, in f32 (a failed factorization overwrote its own copy).
fn block_diagonal(row_ptr: &[u32], col_idx: &[u32], values: &[f32], dofs: &[u32], band: usize, local: &impl Fn(u32) -> Option<u32>) -> Vec<f32> {
    let s = cluster_gather(row_ptr, col_idx, values, dofs, band, local);
    (0..dofs.len()).map(|i| s[i * (band + 1)] as f32).collect()
}

/// The f32 copies of the factor `s` that band_solve.wgsl reads, as cluster_band writes them:
/// entry j·w + d holds L[j][j − d] (by rows) and L[j + d][j] (by columns), zero outside the
/// block, but 1 / L[j][j] at d = 0. A block whose factorization failed (`failed`: A's
/// diagonal, in f32) gets L = diag(√A_ii), so its solve is point Jacobi.
pub fn cluster_band(s: &[f64], m: usize, band: usize, failed: Option<&[f32]>) -> (Vec<f32>, Vec<f32>) {
    let w = band + 1;
    let (mut by_row, mut by_column) = (vec![0.0f32; m * w], vec![0.0f32; m * w]);
    for i in 0..m {
        for d in 0..w {
            let (row, column) = match (failed, d) {
                (Some(diagonal), 0) => {
                    let v = (1.0 / (diagonal[i] as f64).sqrt()) as f32;
                    (v, v)
                }
                (Some(_), _) => (0.0, 0.0),
                (None, 0) => {
                    let v = (1.0 / s[i * w]) as f32;
                    (v, v)
                }
                (None, _) => (s[i * w + d] as f32, if i + d < m { s[(i + d) * w + d] as f32 } else { 0.0 }),
            };
            (by_row[i * w + d], by_column[i * w + d]) = (row, column);
        }
    }
    (by_row, by_column)
}

/// The band factors of A on `dofs` by rows and by columns (cluster_band) and whether the
/// factorization succeeded, by the twins above in the kernels' order.
pub fn cluster_factors(row_ptr: &[u32], col_idx: &[u32], values: &[f32], dofs: &[u32], band: u32, local: impl Fn(u32) -> Option<u32>) -> (Vec<f32>, Vec<f32>, bool) {
    let (m, band) = (dofs.len(), band as usize);
    let mut s = cluster_gather(row_ptr, col_idx, values, dofs, band, &local);
    if cluster_factor(&mut s, m, band) {
        let (by_row, by_column) = cluster_band(&s, m, band, None);
        return (by_row, by_column, true);
    }
    let (by_row, by_column) = cluster_band(&s, m, band, Some(&block_diagonal(row_ptr, col_idx, values, dofs, band, &local)));
    (by_row, by_column, false)
}

/// The row-major dense inverse of A on `dofs`, in f32, and whether the factorization
/// succeeded, by the twins above in the kernels' order (their loops stand for the row counter
/// that cluster_advance and cluster_reset move). A block that is not positive definite gets
/// 1 / diag(A) on its diagonal instead (point Jacobi on its rows).
pub fn cluster_inverse(row_ptr: &[u32], col_idx: &[u32], values: &[f32], dofs: &[u32], band: u32, local: impl Fn(u32) -> Option<u32>) -> (Vec<f32>, bool) {
    let (m, band) = (dofs.len(), band as usize);
    let mut s = cluster_gather(row_ptr, col_idx, values, dofs, band, &local);
    if !cluster_factor(&mut s, m, band) {
        return (cluster_fallback(&block_diagonal(row_ptr, col_idx, values, dofs, band, &local)), false);
    }
    let mut out = vec![0.0f32; m * m];
    for (c, row) in out.chunks_mut(m).enumerate() {
        cluster_forward(&s, m, band, c, row);
        cluster_back(&s, m, band, c, row);
    }
    cluster_mirror(&mut out, m);
    (out, true)
}

/// Marks of schur.wgsl's per-unknown group table: outside every block, or a Dirichlet row.
pub const NO_GROUP: u32 = u32::MAX;
pub const DIRICHLET: u32 = u32::MAX - 1;

/// ŝ_i = b_iᵀ Â⁻¹ b_i, first pass: the point-Jacobi part, Σ b² / A_kk over the row's unknowns
/// outside every block (Dirichlet unknowns skipped).
pub fn schur_jacobi(b: &crate::cpu::Csr32, inv_diag: &[f32], dof_group: &[u32]) -> Vec<f32> {
    (0..b.n_rows())
        .map(|r| {
            let mut s = 0.0f32;
            for e in b.row_ptr[r] as usize..b.row_ptr[r + 1] as usize {
                let k = b.col_idx[e] as usize;
                if dof_group[k] == NO_GROUP {
                    s += b.values[e] * b.values[e] * inv_diag[k];
                }
            }
            s
        })
        .collect()
}

/// Σ b_ik inv[l][l'] b_jk' over the pairs of row i's and row j's unknowns in one block of
/// `group`, in row i's then row j's order.
fn block_pair_sum(b: &crate::cpu::Csr32, i: usize, j: usize, group: u32, dof_group: &[u32], dof_row: &[u32], t: &super::twins::BlockTables) -> f32 {
    let mut s = 0.0f32;
    for e1 in b.row_ptr[i] as usize..b.row_ptr[i + 1] as usize {
        let k = b.col_idx[e1] as usize;
        if dof_group[k] != group {
            continue;
        }
        let q = dof_row[k] as usize;
        let blk = t.row_block[q] as usize;
        let (first, m) = (t.block_start[blk] as usize, (t.block_start[blk + 1] - t.block_start[blk]) as usize);
        let row = t.block_entries[blk] as usize + (q - first) * m;
        for e2 in b.row_ptr[j] as usize..b.row_ptr[j + 1] as usize {
            let k2 = b.col_idx[e2] as usize;
            if dof_group[k2] != group {
                continue;
            }
            let q2 = dof_row[k2] as usize;
            if q2 >= first && q2 < first + m {
                s += b.values[e1] * t.inverses[row + q2 - first] * b.values[e2];
            }
        }
    }
    s
}

/// Then one pass per group of blocks: ŝ_i += the pairs of row i's unknowns in one block of
/// `group`.
pub fn schur_blocks(b: &crate::cpu::Csr32, group: u32, dof_group: &[u32], dof_row: &[u32], t: &super::twins::BlockTables, s_hat: &mut [f32]) {
    for (r, s) in s_hat.iter_mut().enumerate().take(b.n_rows()) {
        *s += block_pair_sum(b, r, r, group, dof_group, dof_row, t);
    }
}

/// out[target] = ŝ[source] or 1 / ŝ[source] for each (target, source) pair.
pub fn schur_patch(s_hat: &[f32], pairs: &[[u32; 2]], invert: bool, out: &mut [f32]) {
    for &[target, source] in pairs {
        let s = s_hat[source as usize];
        out[target as usize] = if invert { 1.0 / s } else { s };
    }
}

/// The Schur blocks' pressure blocks: each particle vertex joins the velocity block (numbered
/// over all groups in order) holding most of its B row's unknowns (ties: the first); blocks of
/// more than `max_rows` vertices keep the diagonal ŝ, and so do those past `max_entries` in all.
/// As BlockTables over pressure rows (inverses empty: the device writes them).
pub fn pressure_blocks(
    b: &crate::cpu::Csr32,
    particle_vertices: &[u32],
    groups: &[super::twins::BlockTables],
    dof_group: &[u32],
    dof_row: &[u32],
    max_rows: usize,
    max_entries: usize,
) -> super::twins::BlockTables {
    let owners = vertex_blocks(b, particle_vertices, groups, dof_group, dof_row);
    pressure_blocks_of(particle_vertices, &owners, max_rows, max_entries)
}

/// Each vertex's velocity block for its Schur block (pressure_blocks), NONE where its B row
/// meets no block: blocks numbered over all groups in order.
pub fn vertex_blocks(b: &crate::cpu::Csr32, vertices: &[u32], groups: &[super::twins::BlockTables], dof_group: &[u32], dof_row: &[u32]) -> Vec<u32> {
    let first_block: Vec<u32> = groups
        .iter()
        .scan(0u32, |n, t| {
            let first = *n;
            *n += t.block_band.len() as u32;
            Some(first)
        })
        .collect();
    let mut keys = Vec::new();
    vertices
        .iter()
        .map(|&i| {
            keys.clear();
            keys.extend(
                (b.row_ptr[i as usize] as usize..b.row_ptr[i as usize + 1] as usize)
                    .map(|e| b.col_idx[e] as usize)
                    .filter(|&k| (dof_group[k] as usize) < groups.len())
                    .map(|k| first_block[dof_group[k] as usize] + groups[dof_group[k] as usize].row_block[dof_row[k] as usize]),
            );
            most_common(&mut keys).unwrap_or(NONE)
        })
        .collect()
}

/// pressure_blocks from each vertex's block (`owners`, in `vertices`' order; NONE: none): the
/// blocks in order of their velocity block, each with its vertices in the given order (a
/// counting sort by block), those beyond `max_rows` rows or past `max_entries` dense entries
/// left out.
pub fn pressure_blocks_of(vertices: &[u32], owners: &[u32], max_rows: usize, max_entries: usize) -> super::twins::BlockTables {
    let owned = || owners.iter().zip(vertices).filter(|(&o, _)| o != NONE);
    let n_owners = owned().map(|(&o, _)| o as usize + 1).max().unwrap_or(0);
    let mut start = vec![0u32; n_owners + 1];
    owned().for_each(|(&o, _)| start[o as usize + 1] += 1);
    for o in 0..n_owners {
        start[o + 1] += start[o];
    }
    let mut next = start.clone();
    let mut by_owner = vec![0u32; start[n_owners] as usize];
    for (&o, &i) in owned() {
        by_owner[next[o as usize] as usize] = i;
        next[o as usize] += 1;
    }
    let mut t = super::twins::BlockTables { block_start: vec![0], block_entries: vec![0], ..Default::default() };
    for rows in start.windows(2).map(|w| &by_owner[w[0] as usize..w[1] as usize]).filter(|r| !r.is_empty() && r.len() <= max_rows) {
        let entries = t.entries() + rows.len() * rows.len();
        if entries > max_entries {
            continue;
        }
        let block = t.block_band.len() as u32;
        t.row_block.extend(std::iter::repeat_n(block, rows.len()));
        t.row_local.extend(0..rows.len() as u32);
        t.block_dofs.extend_from_slice(rows);
        t.block_band.push(0);
        t.block_start.push(t.block_dofs.len() as u32);
        t.block_entries.push(entries as u32);
    }
    t
}

/// The key met most often (ties: the smallest), None for none: the velocity block a Schur
/// block's vertex joins, from the blocks of its B row's unknowns.
/// (`keys` is sorted in place.)
pub fn most_common<K: Ord + Copy>(keys: &mut [K]) -> Option<K> {
    keys.sort_unstable();
    // Runs in ascending order: only a strictly longer run replaces the best.
    keys.chunk_by(|a, b| a == b)
        .fold(None, |best: Option<&[K]>, run| match best {
            Some(b) if b.len() >= run.len() => Some(b),
            _ => Some(run),
        })
        .map(|run| run[0])
}

/// The pressure rows (i, j) of each dense entry of the pressure blocks `p` on or above its
/// block's diagonal, with the entry's index.
pub fn upper_pairs(p: &super::twins::BlockTables) -> Vec<(usize, (usize, usize))> {
    (0..p.block_band.len())
        .flat_map(|blk| {
            let (at, rows) = (p.block_entries[blk] as usize, &p.block_dofs[p.block_start[blk] as usize..p.block_start[blk + 1] as usize]);
            let n = rows.len();
            (0..n).flat_map(move |a| (a..n).map(move |b| (at + a * n + b, (rows[a] as usize, rows[b] as usize))))
        })
        .collect()
}

/// The Schur blocks' point-Jacobi part: Σ_k b_ik b_jk / A_kk over the unknowns outside every
/// block, each entry on or above the diagonal in row i's order (zeros below).
pub fn schur_pair_jacobi(b: &crate::cpu::Csr32, inv_diag: &[f32], dof_group: &[u32], p: &super::twins::BlockTables) -> Vec<f32> {
    let mut dense = vec![0.0f32; p.entries()];
    for (e, (i, j)) in upper_pairs(p) {
        dense[e] = {
            let mut s = 0.0f32;
            for e1 in b.row_ptr[i] as usize..b.row_ptr[i + 1] as usize {
                let k = b.col_idx[e1];
                if dof_group[k as usize] != NO_GROUP {
                    continue;
                }
                for e2 in (b.row_ptr[j] as usize..b.row_ptr[j + 1] as usize).filter(|&e2| b.col_idx[e2] == k) {
                    s += b.values[e1] * inv_diag[k as usize] * b.values[e2];
                }
            }
            s
        };
    }
    dense
}

/// Then one pass per group of velocity blocks: each entry on or above the diagonal += the
/// pairs of row i's and row j's unknowns in one block of `group`.
pub fn schur_pair_blocks(b: &crate::cpu::Csr32, group: u32, dof_group: &[u32], dof_row: &[u32], t: &super::twins::BlockTables, p: &super::twins::BlockTables, dense: &mut [f32]) {
    for (e, (i, j)) in upper_pairs(p) {
        dense[e] += block_pair_sum(b, i, j, group, dof_group, dof_row, t);
    }
}

/// Then the entries below each block's diagonal from their transposes (cluster_mirror per
/// pressure block).
pub fn schur_pair_mirror(p: &super::twins::BlockTables, dense: &mut [f32]) {
    for blk in 0..p.block_band.len() {
        let n = (p.block_start[blk + 1] - p.block_start[blk]) as usize;
        cluster_mirror(&mut dense[p.block_entries[blk] as usize..][..n * n], n);
    }
}

/// Each pressure block inverted in place (Gauss–Jordan without pivoting, as
/// multigrid_twins::coarse_invert); per block, whether a pivot was not positive.
pub fn schur_pair_invert(p: &super::twins::BlockTables, dense: &mut [f32]) -> Vec<bool> {
    (0..p.block_band.len())
        .map(|blk| {
            let n = (p.block_start[blk + 1] - p.block_start[blk]) as usize;
            !super::multigrid_twins::gauss_jordan(&mut dense[p.block_entries[blk] as usize..][..n * n], n)
        })
        .collect()
}

/// Then each inverse symmetrized; a block that `failed` gets the diagonal 1/ŝ. Returns how
/// many did.
pub fn schur_pair_symmetrize(p: &super::twins::BlockTables, dense: &mut [f32], failed: &[bool], s_hat: &[f32]) -> u32 {
    for blk in 0..p.block_band.len() {
        let rows = &p.block_dofs[p.block_start[blk] as usize..p.block_start[blk + 1] as usize];
        let n = rows.len();
        let y = &mut dense[p.block_entries[blk] as usize..][..n * n];
        for i in 0..n {
            for j in 0..n {
                if failed[blk] {
                    y[i * n + j] = if i == j { 1.0 / s_hat[rows[i] as usize] } else { 0.0 };
                } else if i < j {
                    let v = 0.5 * (y[i * n + j] + y[j * n + i]);
                    (y[i * n + j], y[j * n + i]) = (v, v);
                }
            }
        }
    }
    failed.iter().filter(|&&f| f).count() as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A chain whose links to the next and second-next unknown are 1e4 times stiffer in the
    /// middle third, plus 0.1 I: positive definite with half band 2, in CSR.
    fn stiff_chain(m: usize) -> (Vec<u32>, Vec<u32>, Vec<f32>) {
        let mut dense = vec![0.0f64; m * m];
        for i in 0..m {
            dense[i * m + i] += 0.1;
            let k = if (m / 3..2 * m / 3).contains(&i) { 1e4 } else { 1.0 };
            for (j, w) in [(i + 1, k), (i + 2, 0.5 * k)].into_iter().filter(|e| e.0 < m) {
                dense[i * m + i] += w;
                dense[j * m + j] += w;
                dense[i * m + j] -= w;
                dense[j * m + i] -= w;
            }
        }
        let (mut rp, mut ci, mut v) = (vec![0u32], Vec::new(), Vec::new());
        for i in 0..m {
            for j in (0..m).filter(|&j| dense[i * m + j] != 0.0) {
                ci.push(j as u32);
                v.push(dense[i * m + j] as f32);
            }
            rp.push(ci.len() as u32);
        }
        (rp, ci, v)
    }

    #[test]
    fn the_band_inverse_equals_the_dense_f64_inverse() {
        let m = 40;
        let (rp, ci, v) = stiff_chain(m);
        let dofs: Vec<u32> = (0..m as u32).collect();
        let band = block_band(&rp, &ci, &dofs, Some);
        assert_eq!(band, 2);
        let (inv, ok) = cluster_inverse(&rp, &ci, &v, &dofs, band, Some);
        assert!(ok);
        // Against the f64 inverse by Gauss–Jordan on the dense matrix.
        let mut g: Vec<f64> = vec![0.0; m * 2 * m];
        for i in 0..m {
            for e in rp[i] as usize..rp[i + 1] as usize {
                g[i * 2 * m + ci[e] as usize] = v[e] as f64;
            }
            g[i * 2 * m + m + i] = 1.0;
        }
        for c in 0..m {
            let p = g[c * 2 * m + c];
            (0..2 * m).for_each(|j| g[c * 2 * m + j] /= p);
            for r in (0..m).filter(|&r| r != c) {
                let f = g[r * 2 * m + c];
                (0..2 * m).for_each(|j| g[r * 2 * m + j] -= f * g[c * 2 * m + j]);
            }
        }
        let exact = |i: usize, j: usize| g[i * 2 * m + m + j];
        let scale = (0..m).map(|i| exact(i, i).abs()).fold(0.0, f64::max);
        let worst = (0..m * m).map(|e| (inv[e] as f64 - exact(e / m, e % m)).abs()).fold(0.0, f64::max) / scale;
        // The soft entries are 1e4 times the stiff ones; f32 storage between rows costs digits.
        assert!(worst < 1e-5, "max |inverse − exact| / max |exact| = {worst:e}");
        assert!((0..m).all(|i| (0..m).all(|j| inv[i * m + j] == inv[j * m + i] || (inv[i * m + j] - inv[j * m + i]).abs() < 1e-6 * inv[i * m + i].abs())));
    }

    #[test]
    fn a_block_that_is_not_positive_definite_falls_back_to_its_diagonal() {
        let (rp, ci) = (vec![0u32, 2, 4], vec![0u32, 1, 0, 1]);
        let v = [1.0f32, 2.0, 2.0, 1.0];
        let (inv, ok) = cluster_inverse(&rp, &ci, &v, &[0, 1], 1, Some);
        assert!(!ok);
        assert_eq!(inv, vec![1.0, 0.0, 0.0, 1.0]);
    }

    /// The Schur blocks by owner: in the owners' order, each block's vertices in the given
    /// order; vertices of no block, blocks above the row limit and blocks past the entry
    /// budget left out (a later, smaller block still fits).
    #[test]
    fn pressure_blocks_follow_their_owners_in_order() {
        let vertices = [10, 11, 12, 13, 14, 15, 16, 17, 18];
        let owners = [2, NONE, 0, 2, 5, 0, 2, 3, 3];
        let t = pressure_blocks_of(&vertices, &owners, 3, usize::MAX);
        assert_eq!((&t.block_dofs[..], &t.block_start[..]), (&[12, 15, 10, 13, 16, 17, 18, 14][..], &[0, 2, 5, 7, 8][..]));
        assert_eq!((&t.row_block[..], &t.row_local[..]), (&[0, 0, 1, 1, 1, 2, 2, 3][..], &[0, 1, 0, 1, 2, 0, 1, 0][..]));
        assert_eq!((&t.block_entries[..], &t.block_band[..]), (&[0, 4, 13, 17, 18][..], &[0, 0, 0, 0][..]));
        let limited = pressure_blocks_of(&vertices, &owners, 2, 5);
        assert_eq!((&limited.block_dofs[..], &limited.block_start[..]), (&[12, 15, 14][..], &[0, 2, 3][..]), "owner 2 has 3 rows, owner 3 would pass 5 entries");
        assert_eq!(pressure_blocks_of(&[], &[], 3, usize::MAX).block_start, [0]);
    }

    /// A vertex joins the block most of its unknowns are in; a tie goes to the smallest.
    #[test]
    fn most_common_takes_the_most_frequent_then_the_smallest() {
        assert_eq!(most_common::<u32>(&mut []), None);
        assert_eq!(most_common(&mut [7]), Some(7));
        assert_eq!(most_common(&mut [(2, 5), (1, 9), (2, 5), (1, 9), (0, 3)]), Some((1, 9)));
        assert_eq!(most_common(&mut [4, 3, 4, 3, 3, 9, 9, 9]), Some(3));
        assert_eq!(most_common(&mut [5, 1, 5, 2, 5, 1, 1]), Some(1));
        assert_eq!(most_common(&mut [8, 6, 8, 6, 8]), Some(8));
    }
}
