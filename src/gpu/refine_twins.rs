//! CPU twins of refine.wgsl, one function per entry point with the same name and the kernels'
//! order of operations. They are also the host fallback of the refinement where the device has
//! no SHADER_F64 (refine.rs).

/// x = [u; p] from the f32 state.
pub fn refine_widen(u: &[f32], p: &[f32]) -> Vec<f64> {
    u.iter().chain(p).map(|v| *v as f64).collect()
}

/// ((rhs − K x) / s) split at `rhs_v.len()`, the sum in f64 in column order.
pub fn refine_residual(row_ptr: &[u32], col_idx: &[u32], values: &[f64], x: &[f64], rhs_v: &[f32], rhs_p: &[f32], scale: f32) -> (Vec<f32>, Vec<f32>) {
    let nv = rhs_v.len();
    let out: Vec<f32> = (0..row_ptr.len() - 1)
        .map(|i| {
            let mut r = if i < nv { rhs_v[i] } else { rhs_p[i - nv] } as f64;
            for k in row_ptr[i] as usize..row_ptr[i + 1] as usize {
                r -= values[k] * x[col_idx[k] as usize];
            }
            (r / scale as f64) as f32
        })
        .collect();
    (out[..nv].to_vec(), out[nv..].to_vec())
}

/// x += s · [δu; δp]
pub fn refine_update(x: &mut [f64], du: &[f32], dp: &[f32], scale: f32) {
    x.iter_mut().zip(du.iter().chain(dp)).for_each(|(x, d)| *x += scale as f64 * *d as f64);
}

/// The f32 state (u, p) from x.
pub fn refine_narrow(x: &[f64], nv: usize) -> (Vec<f32>, Vec<f32>) {
    (x[..nv].iter().map(|v| *v as f32).collect(), x[nv..].iter().map(|v| *v as f32).collect())
}

/// system[index[e]] = base[e] + term[e]: an f32 term (the outlet's backflow) in the f64 system.
pub fn refine_patch(values: &mut [f64], index: &[u32], base: &[f64], term: &[f32]) {
    for ((&i, &b), &t) in index.iter().zip(base).zip(term) {
        values[i as usize] = b + t as f64;
    }
}
