//! The host's setup of the smoothed-aggregation hierarchy that preconditions the device's
//! Cahouet–Chabard pressure Laplacian (multigrid.rs): aggregates, the smoothed prolongator P
//! and, per coarse nonzero, which fine nonzeros with which weights make it (Pᵀ A P as a fixed
//! gather map). It is built once from one matrix and kept: P depends on the coefficients only
//! through D⁻¹A, which the particles change by at most their density ratio, while the device
//! recomputes every level's values from each step's matrix through the maps.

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

/// One coarsening: P (fine rows × coarse columns), R = Pᵀ, the coarse matrix's structure and
/// the gather map of its values.
#[derive(Clone, Debug)]
pub struct Transfer {
    pub prolong: Csr32,
    pub restrict: Csr32,
    pub coarse_row_ptr: Vec<u32>,
    pub coarse_col_idx: Vec<u32>,
    /// Coarse nonzero c sums weight[m] · fine_values[fine[m]] for m in map_ptr[c]..map_ptr[c+1].
    pub map_ptr: Vec<u32>,
    pub map_fine: Vec<u32>,
    pub map_weight: Vec<f32>,
}

impl Transfer {
    pub fn fine_rows(&self) -> usize {
        self.prolong.row_ptr.len() - 1
    }

    pub fn coarse_rows(&self) -> usize {
        self.coarse_row_ptr.len() - 1
    }

    /// The coarse values from the fine ones, in f64 (the device sums in f32 in the same order).
    pub fn coarse_values(&self, fine: &[f64]) -> Vec<f64> {
        self.map_ptr.windows(2).map(|w| (w[0]..w[1]).map(|m| self.map_weight[m as usize] as f64 * fine[self.map_fine[m as usize] as usize]).sum()).collect()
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
            vals = t.coarse_values(&vals);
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
    let rho = (0..n)
        .filter(|&i| diag[i] > 0.0)
        .map(|i| (rp[i]..rp[i + 1]).map(|k| v[k as usize].abs()).sum::<f64>() / diag[i])
        .fold(0.0f64, f64::max)
        .max(1.0);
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
    // Coarse row I of Pᵀ A P: Σ over fine rows i with P[i, I], their nonzeros k = (i, j) and
    // P[j, J]: contribution P[i, I] P[j, J] a_k to (I, J).
    let (mut coarse_row_ptr, mut coarse_col_idx) = (vec![0u32], Vec::new());
    let (mut map_ptr, mut map_fine, mut map_weight) = (vec![0u32], Vec::new(), Vec::new());
    let mut terms: Vec<(u32, u32, f64)> = Vec::new();
    for r_row in &r_rows {
        terms.clear();
        for &(i, p_ii) in r_row {
            for k in rp[i as usize]..rp[i as usize + 1] {
                let j = ci[k as usize] as usize;
                // Both factors as the cycle applies them (f32): their product is exact in f64,
                // so (I, J) and (J, I) get the same weight.
                terms.extend(p_rows[j].iter().map(|&(cj, p_jj)| (cj, k, p_ii as f64 * (p_jj as f32) as f64)));
            }
        }
        terms.sort_by_key(|t| (t.0, t.1));
        for (m, t) in terms.iter().enumerate() {
            if m == 0 || terms[m - 1].0 != t.0 {
                coarse_col_idx.push(t.0);
                if m > 0 {
                    map_ptr.push(map_fine.len() as u32);
                }
            }
            map_fine.push(t.1);
            map_weight.push(t.2 as f32);
        }
        if !terms.is_empty() {
            map_ptr.push(map_fine.len() as u32);
        }
        coarse_row_ptr.push(coarse_col_idx.len() as u32);
    }
    Transfer { prolong, restrict, coarse_row_ptr, coarse_col_idx, map_ptr, map_fine, map_weight }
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
    /// gather map's coarse matrix is Pᵀ A P computed densely.
    #[test]
    fn the_gather_map_gives_the_galerkin_product() {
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
        let coarse = dense(&t.coarse_row_ptr, &t.coarse_col_idx, &t.coarse_values(&v64), nc);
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
