//! The host's setup of the smoothed-aggregation hierarchy that preconditions the device's
//! Cahouet–Chabard pressure Laplacian (multigrid.rs): aggregates, the smoothed prolongator P,
//! R = Pᵀ and the structure of each coarse matrix Pᵀ A P. It is built once from one matrix and
//! kept: P depends on the coefficients only through D⁻¹A, which the particles change by at
//! most their density ratio, while the device recomputes every level's values from each
//! step's matrix as R (A P) (multigrid.wgsl's `galerkin_product`, twice). A gather map per
//! coarse nonzero did that before; on B D⁻¹ Bᵀ it held about 27 entries per fine nonzero
//! (144 MB of indices at 400 disks, beyond lavapipe's 128 MiB binding, and about 3.8 GB at
//! pipe-10k, beyond any binding).

use crate::cpu::Csr32;

/// Coarsening stops at this many rows: the coarsest level is inverted densely on the device
/// by one workgroup.
pub const COARSEST_ROWS: usize = 256;
/// Where coarsening stalls above this many rows there is no hierarchy: the dense inversion in
/// one workgroup (n³ operations over n barrier phases) would cost more than the cycles save.
const COARSEST_LIMIT: usize = 512;
/// Strength of connection: |a_ij| ≥ θ √(a_ii a_jj). The structured meshes' diagonal edges have
/// exactly zero P1 Laplacian entries; θ keeps them and other near-zero couplings out.
const STRENGTH: f64 = 0.08;
const NONE: u32 = u32::MAX;

/// One coarsening: P (fine rows × coarse columns), R = Pᵀ and the coarse matrix's structure.
#[derive(Clone, Debug)]
pub struct Transfer {
    pub prolong: Csr32,
    pub restrict: Csr32,
    pub coarse_row_ptr: Vec<u32>,
    pub coarse_col_idx: Vec<u32>,
    /// The structure of A P (fine rows × coarse columns), through which the device makes
    /// Pᵀ A P = R (A P) each step.
    pub left_row_ptr: Vec<u32>,
    pub left_col_idx: Vec<u32>,
}

impl Transfer {
    pub fn fine_rows(&self) -> usize {
        self.prolong.row_ptr.len() - 1
    }

    pub fn coarse_rows(&self) -> usize {
        self.coarse_row_ptr.len() - 1
    }

    /// The coarse values Pᵀ A P from the fine matrix (its structure and values), in f64 (the
    /// device makes them in f32 as R (A P), multigrid_twins::galerkin_product).
    pub fn coarse_values(&self, fine_row_ptr: &[u32], fine_col_idx: &[u32], fine: &[f64]) -> Vec<f64> {
        let (r, p) = (&self.restrict, &self.prolong);
        let mut out = vec![0.0f64; self.coarse_col_idx.len()];
        for c in 0..self.coarse_rows() {
            let (start, end) = (self.coarse_row_ptr[c] as usize, self.coarse_row_ptr[c + 1] as usize);
            let cols = &self.coarse_col_idx[start..end];
            for e in r.row_ptr[c] as usize..r.row_ptr[c + 1] as usize {
                let (i, p_ic) = (r.col_idx[e] as usize, r.values[e] as f64);
                for k in fine_row_ptr[i] as usize..fine_row_ptr[i + 1] as usize {
                    let j = fine_col_idx[k] as usize;
                    for f in p.row_ptr[j] as usize..p.row_ptr[j + 1] as usize {
                        let at = cols.binary_search(&p.col_idx[f]).expect("Pᵀ A P's structure holds every product");
                        out[start + at] += p_ic * p.values[f] as f64 * fine[k];
                    }
                }
            }
        }
        out
    }
}

/// The levels from the finest matrix's structure down to a coarsest of at most
/// COARSEST_ROWS rows (or fewer where coarsening stalls).
#[derive(Clone, Debug)]
pub struct Hierarchy {
    pub fine_row_ptr: Vec<u32>,
    pub fine_col_idx: Vec<u32>,
    pub transfers: Vec<Transfer>,
}

impl Hierarchy {
    /// The hierarchy of the SPD matrix (row_ptr, col_idx, values); None where coarsening
    /// stalls above COARSEST_LIMIT rows.
    pub fn new(row_ptr: &[u32], col_idx: &[u32], values: &[f32]) -> Option<Hierarchy> {
        let mut transfers: Vec<Transfer> = Vec::new();
        let (mut rp, mut ci) = (row_ptr.to_vec(), col_idx.to_vec());
        let mut vals: Vec<f64> = values.iter().map(|&v| v as f64).collect();
        while rp.len() - 1 > COARSEST_ROWS {
            let n = rp.len() - 1;
            let t = coarsen(&rp, &ci, &vals);
            if t.coarse_rows() == 0 || t.coarse_rows() as f64 > 0.85 * n as f64 {
                break;
            }
            vals = t.coarse_values(&rp, &ci, &vals);
            (rp, ci) = (t.coarse_row_ptr.clone(), t.coarse_col_idx.clone());
            transfers.push(t);
        }
        (rp.len() - 1 <= COARSEST_LIMIT).then(|| Hierarchy { fine_row_ptr: row_ptr.to_vec(), fine_col_idx: col_idx.to_vec(), transfers })
    }

    /// Rows of level `l` (0 the finest).
    pub fn rows(&self, l: usize) -> usize {
        match l {
            0 => self.fine_row_ptr.len() - 1,
            _ => self.transfers[l - 1].coarse_rows(),
        }
    }

    /// Level `l`'s structure.
    pub fn row_ptr(&self, l: usize) -> &[u32] {
        match l {
            0 => &self.fine_row_ptr,
            _ => &self.transfers[l - 1].coarse_row_ptr,
        }
    }

    pub fn col_idx(&self, l: usize) -> &[u32] {
        match l {
            0 => &self.fine_col_idx,
            _ => &self.transfers[l - 1].coarse_col_idx,
        }
    }

    /// Levels including the finest and the coarsest.
    pub fn depth(&self) -> usize {
        self.transfers.len() + 1
    }

    /// Whether `structure` (row_ptr, col_idx) is the finest level's.
    pub fn fits(&self, row_ptr: &[u32], col_idx: &[u32]) -> bool {
        self.fine_row_ptr == row_ptr && self.fine_col_idx == col_idx
    }

    /// Every level's nonzeros over the finest's (the operator complexity).
    pub fn operator_complexity(&self) -> f64 {
        let coarse: usize = self.transfers.iter().map(|t| t.coarse_col_idx.len()).sum();
        1.0 + coarse as f64 / self.fine_col_idx.len().max(1) as f64
    }
}

/// Strong neighbours of each row (never itself); a row with none is isolated (a Dirichlet row
/// or one coupled to nothing strongly) and stays out of every aggregate: the smoother alone
/// treats it.
fn strong_neighbours(rp: &[u32], ci: &[u32], v: &[f64]) -> Vec<Vec<u32>> {
    let n = rp.len() - 1;
    let diag: Vec<f64> = (0..n).map(|i| (rp[i]..rp[i + 1]).find(|&k| ci[k as usize] as usize == i).map_or(0.0, |k| v[k as usize].abs())).collect();
    (0..n)
        .map(|i| {
            (rp[i]..rp[i + 1])
                .filter(|&k| {
                    let j = ci[k as usize] as usize;
                    j != i && v[k as usize].abs() > 0.0 && v[k as usize].abs() >= STRENGTH * (diag[i] * diag[j]).sqrt()
                })
                .map(|k| ci[k as usize])
                .collect()
        })
        .collect()
}

/// Aggregates in three passes (Vaněk, Mandel and Brezina): whole strong neighbourhoods of
/// untouched rows, then the rows left join a neighbouring aggregate, then what remains forms
/// aggregates of its own. Deterministic: rows in index order.
fn aggregate(strong: &[Vec<u32>]) -> (Vec<u32>, usize) {
    let n = strong.len();
    let mut agg = vec![NONE; n];
    let mut count = 0u32;
    for i in 0..n {
        if strong[i].is_empty() || agg[i] != NONE || strong[i].iter().any(|&j| agg[j as usize] != NONE) {
            continue;
        }
        agg[i] = count;
        strong[i].iter().for_each(|&j| agg[j as usize] = count);
        count += 1;
    }
    let first = agg.clone();
    for i in 0..n {
        if agg[i] == NONE {
            if let Some(&j) = strong[i].iter().find(|&&j| first[j as usize] != NONE) {
                agg[i] = first[j as usize];
            }
        }
    }
    for i in 0..n {
        if agg[i] == NONE && !strong[i].is_empty() {
            agg[i] = count;
            for &j in &strong[i] {
                if agg[j as usize] == NONE {
                    agg[j as usize] = count;
                }
            }
            count += 1;
        }
    }
    (agg, count as usize)
}

/// One coarsening of (rp, ci, v): aggregates, P = (I − ω D⁻¹ A) P_tent with
/// ω = 4 / (3 ρ(D⁻¹A)) (ρ bounded by Gershgorin), and the Galerkin map of Pᵀ A P.
fn coarsen(rp: &[u32], ci: &[u32], v: &[f64]) -> Transfer {
    let n = rp.len() - 1;
    let strong = strong_neighbours(rp, ci, v);
    let (agg, nc) = aggregate(&strong);
    let diag: Vec<f64> = (0..n).map(|i| (rp[i]..rp[i + 1]).find(|&k| ci[k as usize] as usize == i).map_or(0.0, |k| v[k as usize])).collect();
    let rho = (0..n).filter(|&i| diag[i] > 0.0).map(|i| (rp[i]..rp[i + 1]).map(|k| v[k as usize].abs()).sum::<f64>() / diag[i]).fold(0.0f64, f64::max).max(1.0);
    let omega = 4.0 / (3.0 * rho);
    // P's rows: P_tent's entry minus ω/a_ii Σ_j a_ij P_tent[j, ·], columns sorted.
    let mut p_rows: Vec<Vec<(u32, f64)>> = Vec::with_capacity(n);
    for i in 0..n {
        let mut row: Vec<(u32, f64)> = Vec::new();
        let mut add = |c: u32, w: f64| match row.iter_mut().find(|e| e.0 == c) {
            Some(e) => e.1 += w,
            None => row.push((c, w)),
        };
        if agg[i] != NONE {
            add(agg[i], 1.0);
        }
        if diag[i] > 0.0 {
            for k in rp[i]..rp[i + 1] {
                let j = ci[k as usize] as usize;
                if agg[j] != NONE && v[k as usize] != 0.0 {
                    add(agg[j], -omega * v[k as usize] / diag[i]);
                }
            }
        }
        row.retain(|e| e.1 != 0.0);
        row.sort_by_key(|e| e.0);
        p_rows.push(row);
    }
    let prolong = csr(n, p_rows.iter().map(|r| r.iter().map(|&(c, w)| (c, w as f32))));
    let mut r_rows: Vec<Vec<(u32, f32)>> = vec![Vec::new(); nc];
    for (i, row) in p_rows.iter().enumerate() {
        row.iter().for_each(|&(c, w)| r_rows[c as usize].push((i as u32, w as f32)));
    }
    let restrict = csr(nc, r_rows.iter().map(|r| r.iter().copied()));
    // Row i of A P holds every J of P[j, ·] over A's nonzeros (i, j); coarse row I of
    // Pᵀ A P every J of (A P)[i, ·] over the fine rows i with P[i, I].
    let (left_row_ptr, left_col_idx) = product_structure((rp, ci), (&prolong.row_ptr, &prolong.col_idx));
    let (coarse_row_ptr, coarse_col_idx) = product_structure((&restrict.row_ptr, &restrict.col_idx), (&left_row_ptr, &left_col_idx));
    Transfer { prolong, restrict, coarse_row_ptr, coarse_col_idx, left_row_ptr, left_col_idx }
}

/// The structure of `left` times `right` (each row_ptr, col_idx): per row, the sorted columns
/// of `right`'s rows over `left`'s columns.
fn product_structure(left: (&[u32], &[u32]), right: (&[u32], &[u32])) -> (Vec<u32>, Vec<u32>) {
    let ((lp, lc), (rp, rc)) = (left, right);
    let (mut row_ptr, mut col_idx, mut cols) = (vec![0u32], Vec::new(), Vec::new());
    for i in 0..lp.len() - 1 {
        cols.clear();
        for &j in &lc[lp[i] as usize..lp[i + 1] as usize] {
            cols.extend_from_slice(&rc[rp[j as usize] as usize..rp[j as usize + 1] as usize]);
        }
        cols.sort_unstable();
        cols.dedup();
        col_idx.extend_from_slice(&cols);
        row_ptr.push(col_idx.len() as u32);
    }
    (row_ptr, col_idx)
}

fn csr<R: Iterator<Item = (u32, f32)>>(n: usize, rows: impl Iterator<Item = R>) -> Csr32 {
    let mut m = Csr32 { row_ptr: Vec::with_capacity(n + 1), ..Default::default() };
    m.row_ptr.push(0);
    for row in rows {
        for (c, w) in row {
            m.col_idx.push(c);
            m.values.push(w);
        }
        m.row_ptr.push(m.col_idx.len() as u32);
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 5-point Laplacian on an nx × ny grid of vertices with Dirichlet rows (identity, no
    /// couplings) on the column x = nx − 1, as the pressure Laplacian's outlet.
    fn grid_laplacian(nx: usize, ny: usize) -> (Vec<u32>, Vec<u32>, Vec<f32>) {
        let id = |x: usize, y: usize| (y * nx + x) as u32;
        let mut m = Csr32 { row_ptr: vec![0], ..Default::default() };
        for y in 0..ny {
            for x in 0..nx {
                let mut row: Vec<(u32, f32)> = Vec::new();
                if x == nx - 1 {
                    row.push((id(x, y), 1.0));
                } else {
                    let nbrs = [(x > 0).then(|| id(x.wrapping_sub(1), y)), (x + 2 < nx).then(|| id(x + 1, y)), (y > 0).then(|| id(x, y.wrapping_sub(1))), (y + 1 < ny).then(|| id(x, y + 1))];
                    let k = [x > 0, true, y > 0, y + 1 < ny].iter().filter(|&&b| b).count() as f32;
                    row.push((id(x, y), k.max(1.0)));
                    row.extend(nbrs.iter().flatten().map(|&j| (j, -1.0)));
                    row.sort_by_key(|e| e.0);
                }
                m.col_idx.extend(row.iter().map(|e| e.0));
                m.values.extend(row.iter().map(|e| e.1));
                m.row_ptr.push(m.col_idx.len() as u32);
            }
        }
        (m.row_ptr, m.col_idx, m.values)
    }

    fn dense(rp: &[u32], ci: &[u32], v: &[f64], cols: usize) -> Vec<Vec<f64>> {
        let mut d = vec![vec![0.0; cols]; rp.len() - 1];
        for i in 0..rp.len() - 1 {
            for k in rp[i]..rp[i + 1] {
                d[i][ci[k as usize] as usize] += v[k as usize];
            }
        }
        d
    }

    /// Every row not isolated lies in one aggregate, the Dirichlet column in none, and the
    /// coarse matrix is Pᵀ A P computed densely.
    #[test]
    fn the_coarse_values_are_the_galerkin_product() {
        let (rp, ci, v) = grid_laplacian(13, 7);
        let v64: Vec<f64> = v.iter().map(|&x| x as f64).collect();
        let t = coarsen(&rp, &ci, &v64);
        let (n, nc) = (t.fine_rows(), t.coarse_rows());
        assert!(nc > 0 && nc < n / 3, "{nc} aggregates of {n} rows");
        let p = dense(&t.prolong.row_ptr, &t.prolong.col_idx, &t.prolong.values.iter().map(|&x| x as f64).collect::<Vec<_>>(), nc);
        for y in 0..7 {
            assert!(p[y * 13 + 12].iter().all(|&w| w == 0.0), "a Dirichlet row is in no aggregate");
        }
        let a = dense(&rp, &ci, &v64, n);
        let coarse = dense(&t.coarse_row_ptr, &t.coarse_col_idx, &t.coarse_values(&rp, &ci, &v64), nc);
        let mut worst = 0.0f64;
        for (ci_, row) in coarse.iter().enumerate() {
            for (cj, &got) in row.iter().enumerate() {
                let want: f64 = (0..n).map(|i| p[i][ci_] * (0..n).map(|j| a[i][j] * p[j][cj]).sum::<f64>()).sum();
                worst = worst.max((got - want).abs());
            }
        }
        assert!(worst < 1e-5, "Pᵀ A P off by {worst:.3e}");
        let r = dense(&t.restrict.row_ptr, &t.restrict.col_idx, &t.restrict.values.iter().map(|&x| x as f64).collect::<Vec<_>>(), n);
        assert!((0..n).all(|i| (0..nc).all(|c| r[c][i] == p[i][c])), "R = Pᵀ");
    }

    /// A 200 × 40 grid coarsens to at most COARSEST_ROWS rows at a modest operator complexity.
    #[test]
    fn a_long_grid_coarsens_to_a_small_level() {
        let (rp, ci, v) = grid_laplacian(200, 40);
        let h = Hierarchy::new(&rp, &ci, &v).expect("coarsens");
        assert!(h.rows(h.depth() - 1) <= COARSEST_ROWS, "coarsest {} rows", h.rows(h.depth() - 1));
        assert!((3..=8).contains(&h.depth()), "{} levels", h.depth());
        assert!(h.operator_complexity() < 2.0, "operator complexity {:.2}", h.operator_complexity());
    }
}
