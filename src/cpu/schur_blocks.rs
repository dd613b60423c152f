//! The Cahouet–Chabard Schur blocks where the host inverts the velocity blocks (adapters without
//! SHADER_F64): B Â⁻¹ Bᵀ (Â⁻¹ the block Jacobi of A) dense over each cluster's particle and
//! obstacle vertices, inverted in f64. The device builds the same blocks from its own
//! factorization elsewhere (gpu/cluster.rs); without them this path kept the diagonal ŝ, whose
//! outer count grows with h and 1/ε (`pipeflow bench saddle`).

use super::blocks::{Block, PenalizedBlock};
use super::export::spd_inverse;
use super::CpuFluid;
use crate::parallel::for_each_shared;
use std::collections::BTreeMap;

/// Host Schur blocks of one export, and how many were left to the diagonal ŝ because their
/// estimate was not positive definite.
pub struct HostSchurBlocks {
    pub blocks: Vec<Block>,
    pub not_definite: usize,
}

impl CpuFluid {
    /// The Schur blocks over `vertices` (pressure indices, in order): each vertex joins the
    /// velocity block holding most of its B row's free unknowns (ties: the first block), as
    /// the device's listing does; groups above the device's MAX_SCHUR_BLOCK vertices, and those
    /// whose estimate is not positive definite, are left out (the diagonal ŝ serves their rows).
    pub(super) fn host_schur_blocks(&self, blocks: &[PenalizedBlock], dirichlet: &[bool], vertices: &[u32]) -> HostSchurBlocks {
        let nv = dirichlet.len();
        let mut place: Vec<Option<(usize, usize)>> = vec![None; nv];
        for (b, block) in blocks.iter().enumerate() {
            block.dofs.iter().enumerate().for_each(|(l, &d)| place[d] = Some((b, l)));
        }
        let (rp, ci, vals) = (&self.pattern.row_ptr, &self.pattern.col_idx, &self.values);
        let b_row = |i: u32| (rp[nv + i as usize]..rp[nv + i as usize + 1]).map(|e| (ci[e], vals[e])).filter(|&(k, b)| k < nv && !dirichlet[k] && b != 0.0);
        let mut owned: BTreeMap<usize, Vec<u32>> = BTreeMap::new();
        let mut keys = Vec::new();
        for &i in vertices {
            keys.clear();
            keys.extend(b_row(i).filter_map(|(k, _)| place[k].map(|p| p.0)));
            if let Some(owner) = crate::gpu::cluster_twins::most_common(&mut keys) {
                owned.entry(owner).or_default().push(i);
            }
        }
        let groups: Vec<Vec<u32>> = owned.into_values().filter(|g| g.len() <= crate::gpu::cluster::MAX_SCHUR_BLOCK).collect();
        let diagonal = |k: usize| (rp[k]..rp[k + 1]).find(|&e| ci[e] == k).map_or(0.0, |e| vals[e]);
        let mut inverses: Vec<Option<Vec<f64>>> = vec![None; groups.len()];
        for_each_shared(&mut inverses, |g, slot| {
            let rows: Vec<Vec<(usize, f64)>> = groups[g].iter().map(|&i| b_row(i).collect()).collect();
            *slot = group_inverse(&rows, |k| place[k].map(|(b, l)| (b, l, &blocks[b])), &diagonal);
        });
        let not_definite = inverses.iter().filter(|i| i.is_none()).count();
        let blocks = groups.into_iter().zip(inverses).filter_map(|(dofs, inverse)| inverse.map(|inv| Block { dofs, band: 0, inverse: inv.iter().map(|&v| v as f32).collect() })).collect();
        HostSchurBlocks { blocks, not_definite }
    }
}

/// The inverse of one group's dense estimate S_ij = b_iᵀ Â⁻¹ b_j, from its B rows (free
/// unknown, value); `place(k)`: unknown k's block, its place there and the block (None: point
/// Jacobi, 1 / `diagonal(k)`). None where the estimate is not positive definite.
fn group_inverse<'a>(rows: &[Vec<(usize, f64)>], place: impl Fn(usize) -> Option<(usize, usize, &'a PenalizedBlock)>, diagonal: &impl Fn(usize) -> f64) -> Option<Vec<f64>> {
    // Â⁻¹ b_j is needed only where some row of the group has an entry: on `support`.
    let mut support: Vec<usize> = rows.iter().flatten().map(|e| e.0).collect();
    support.sort_unstable();
    support.dedup();
    let at = |k: usize| support.binary_search(&k).expect("in the support");
    let mut in_block: BTreeMap<usize, Vec<(usize, usize)>> = BTreeMap::new();
    for (s, &k) in support.iter().enumerate() {
        if let Some((b, l, _)) = place(k) {
            in_block.entry(b).or_default().push((s, l));
        }
    }
    // Each row's entries as (place in the support, value).
    let local: Vec<Vec<(usize, f64)>> = rows.iter().map(|r| r.iter().map(|&(k, b)| (at(k), b)).collect()).collect();
    let n = rows.len();
    let mut dense = vec![0.0; n * n];
    let mut y = vec![0.0; support.len()];
    for (cj, row_j) in rows.iter().enumerate() {
        y.iter_mut().for_each(|v| *v = 0.0);
        for (&(k, b), &(s, _)) in row_j.iter().zip(&local[cj]) {
            match place(k) {
                None => y[s] += b / diagonal(k),
                Some((blk, l, block)) => {
                    let (m, inv) = (block.dofs.len(), block.inverse.as_ref().expect("the host inverted its blocks"));
                    for &(s2, l2) in &in_block[&blk] {
                        y[s2] += inv[l2 * m + l] * b;
                    }
                }
            }
        }
        for (ci, row_i) in local.iter().enumerate() {
            dense[ci * n + cj] = row_i.iter().map(|&(s, b)| b * y[s]).sum();
        }
    }
    // Symmetric up to round-off: symmetrized before the Cholesky.
    for a in 0..n {
        for b in 0..a {
            let v = 0.5 * (dense[a * n + b] + dense[b * n + a]);
            (dense[a * n + b], dense[b * n + a]) = (v, v);
        }
    }
    spd_inverse(&dense, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two unknowns in one block (A = [[4, 1], [1, 3]]) and one outside (A_kk = 2); rows
    /// b_0 = (1, 1, 0), b_1 = (1, 0, 1): S = [[5/11, 2/11], [2/11, 3/11 + 1/2]].
    #[test]
    fn a_group_estimate_is_b_times_the_block_jacobi_inverse_times_bt() {
        let block = PenalizedBlock { dofs: vec![0, 1], band: 1, inverse: Some(vec![3.0 / 11.0, -1.0 / 11.0, -1.0 / 11.0, 4.0 / 11.0]) };
        let rows = vec![vec![(0, 1.0), (1, 1.0)], vec![(0, 1.0), (2, 1.0)]];
        let inverse = group_inverse(&rows, |k| (k < 2).then_some((0, k, &block)), &|_| 2.0).unwrap();
        let s = [5.0 / 11.0, 2.0 / 11.0, 2.0 / 11.0, 3.0 / 11.0 + 0.5];
        let expected = spd_inverse(&s, 2).unwrap();
        assert!(inverse.iter().zip(&expected).all(|(a, b)| (a - b).abs() < 1e-12), "{inverse:?} against {expected:?}");
        // Two equal rows: singular, left to the diagonal.
        assert!(group_inverse(&[rows[0].clone(), rows[0].clone()], |k| (k < 2).then_some((0, k, &block)), &|_| 2.0).is_none());
    }
}
