//! CPU twins of multigrid.wgsl, one function per entry point with the same name and the same
//! order of operations in f32, and the V-cycle composed from them as the device composes it
//! (multigrid.rs), so tests hold the device's cycle against the host's.

use super::aggregation::Hierarchy;
use super::twins::{residual, spmv, spmv_add};

/// y = x + dinv ⊙ (b − A x)
pub fn jacobi_sweep(row_ptr: &[u32], col_idx: &[u32], values: &[f32], x: &[f32], b: &[f32], dinv: &[f32]) -> Vec<f32> {
    let ax = spmv(row_ptr, col_idx, values, x);
    (0..x.len()).map(|i| x[i] + dinv[i] * (b[i] - ax[i])).collect()
}

/// 1 / Σ_j |a_ij| per row, 0 on an empty row.
pub fn l1_inverse(row_ptr: &[u32], values: &[f32]) -> Vec<f32> {
    row_ptr
        .windows(2)
        .map(|w| {
            let s = (w[0]..w[1]).fold(0.0f32, |s, k| s + values[k as usize].abs());
            if s > 0.0 {
                1.0 / s
            } else {
                0.0
            }
        })
        .collect()
}

/// The dense inverse (row-major) of the CSR matrix by in-place Gauss–Jordan without pivoting.
pub fn coarse_invert(row_ptr: &[u32], col_idx: &[u32], values: &[f32]) -> Vec<f32> {
    let n = row_ptr.len() - 1;
    let mut y = vec![0.0f32; n * n];
    for i in 0..n {
        for k in row_ptr[i]..row_ptr[i + 1] {
            y[i * n + col_idx[k as usize] as usize] = values[k as usize];
        }
    }
    gauss_jordan(&mut y, n);
    y
}

/// The n × n row-major y inverted in place, Gauss–Jordan without pivoting (y is SPD), rows
/// in the order the kernels' invocations share them out; whether every pivot was positive.
pub fn gauss_jordan(y: &mut [f32], n: usize) -> bool {
    let mut positive = true;
    for p in 0..n {
        let pivot = y[p * n + p];
        positive &= pivot > 0.0 && pivot.is_finite();
        for j in 0..n {
            let a = if j == p { 1.0 } else { y[p * n + j] };
            y[p * n + j] = a / pivot;
        }
        for i in (0..n).filter(|&i| i != p) {
            let f = y[i * n + p];
            for j in 0..n {
                let a = if j == p { 0.0 } else { y[i * n + j] };
                y[i * n + j] = a - f * y[p * n + j];
            }
        }
    }
    positive
}

/// galerkin_product: `left` times `right` (each row_ptr, col_idx, values) in the product's
/// structure `out` (row_ptr, col_idx): per row i of `left`, over its row and `right`'s row j,
/// each l_ij r_jJ added in f32 at J's place in the row. A P, then R (A P), is Pᵀ A P.
pub fn galerkin_product(left: (&[u32], &[u32], &[f32]), right: (&[u32], &[u32], &[f32]), out: (&[u32], &[u32])) -> Vec<f32> {
    let ((lp, lc, lv), (rp, rc, rv), (op, oc)) = (left, right, out);
    let mut y = vec![0.0f32; oc.len()];
    for i in 0..lp.len() - 1 {
        let (start, end) = (op[i] as usize, op[i + 1] as usize);
        let cols = &oc[start..end];
        for k in lp[i] as usize..lp[i + 1] as usize {
            let j = lc[k] as usize;
            for f in rp[j] as usize..rp[j + 1] as usize {
                if let Ok(at) = cols.binary_search(&rc[f]) {
                    y[start + at] += lv[k] * rv[f];
                }
            }
        }
    }
    y
}

/// y = ½ (D + Dᵀ) b for the n × n row-major D.
pub fn dense_matvec(dense: &[f32], b: &[f32]) -> Vec<f32> {
    let n = b.len();
    (0..n).map(|i| (0..n).fold(0.0f32, |s, j| s + 0.5 * (dense[i * n + j] + dense[j * n + i]) * b[j])).collect()
}

/// The per-step state of the cycle: every level's values and l1 diagonal, and the coarsest
/// inverse, from the finest values (multigrid.rs's setup dispatches).
pub struct HostCycle<'a> {
    pub hierarchy: &'a Hierarchy,
    pub values: Vec<Vec<f32>>,
    pub dinv: Vec<Vec<f32>>,
    pub coarsest_inverse: Vec<f32>,
    /// Jacobi sweeps before and after the coarse correction.
    pub sweeps: usize,
}

impl<'a> HostCycle<'a> {
    pub fn new(hierarchy: &'a Hierarchy, fine_values: &[f32], sweeps: usize) -> HostCycle<'a> {
        let mut values = vec![fine_values.to_vec()];
        for (l, t) in hierarchy.transfers.iter().enumerate() {
            let (p, r) = (&t.prolong, &t.restrict);
            let left = galerkin_product((hierarchy.row_ptr(l), hierarchy.col_idx(l), values.last().expect("finest")), (&p.row_ptr, &p.col_idx, &p.values), (&t.left_row_ptr, &t.left_col_idx));
            let coarse = galerkin_product((&r.row_ptr, &r.col_idx, &r.values), (&t.left_row_ptr, &t.left_col_idx, &left), (&t.coarse_row_ptr, &t.coarse_col_idx));
            values.push(coarse);
        }
        let dinv = (0..hierarchy.depth()).map(|l| l1_inverse(hierarchy.row_ptr(l), &values[l])).collect();
        let last = hierarchy.depth() - 1;
        let coarsest_inverse = coarse_invert(hierarchy.row_ptr(last), hierarchy.col_idx(last), &values[last]);
        HostCycle { hierarchy, values, dinv, coarsest_inverse, sweeps }
    }

    /// z = M⁻¹ r, one V-cycle from zero.
    pub fn apply(&self, r: &[f32]) -> Vec<f32> {
        self.level(0, r)
    }

    fn level(&self, l: usize, b: &[f32]) -> Vec<f32> {
        let h = self.hierarchy;
        if l + 1 == h.depth() {
            return dense_matvec(&self.coarsest_inverse, b);
        }
        let (rp, ci, v, d) = (h.row_ptr(l), h.col_idx(l), &self.values[l], &self.dinv[l]);
        let mut x = vec![0.0f32; b.len()];
        for _ in 0..self.sweeps {
            x = jacobi_sweep(rp, ci, v, &x, b, d);
        }
        let t = &h.transfers[l];
        let r = residual(rp, ci, v, &x, b);
        let coarse_b = spmv(&t.restrict.row_ptr, &t.restrict.col_idx, &t.restrict.values, &r);
        let coarse_y = self.level(l + 1, &coarse_b);
        spmv_add(&t.prolong.row_ptr, &t.prolong.col_idx, &t.prolong.values, &coarse_y, &mut x);
        for _ in 0..self.sweeps {
            x = jacobi_sweep(rp, ci, v, &x, b, d);
        }
        x
    }
}
