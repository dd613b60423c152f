// The smoothed-aggregation V-cycle that preconditions the Cahouet–Chabard pressure Laplacian
// (gpu::multigrid): per step, each level's values from the finer one's (Pᵀ A P), its l1-Jacobi
// diagonal and the coarsest level's dense inverse; per application, Jacobi sweeps and the
// coarsest product. spmv.wgsl's products do the rest: restriction and prolongation.
// In f32, one invocation per row or nonzero, fixed summation orders, no atomics.
// CPU twins: gpu::multigrid_twins, same names.

struct Dims {
    n: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> dims: Dims;
@group(0) @binding(1) var<storage, read> row_ptr: array<u32>;
@group(0) @binding(2) var<storage, read> col_idx: array<u32>;
@group(0) @binding(3) var<storage, read> values: array<f32>;
@group(0) @binding(4) var<storage, read> x: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;
@group(0) @binding(6) var<storage, read> b: array<f32>;
@group(0) @binding(7) var<storage, read> dinv: array<f32>;
@group(0) @binding(9) var<storage, read> dense: array<f32>;
// galerkin_product: the right factor (P, or A P) and the structure of the product it writes
// (A P, or the coarse level; its values go to y). The left factor is row_ptr, col_idx, values.
@group(0) @binding(13) var<storage, read> p_row_ptr: array<u32>;
@group(0) @binding(14) var<storage, read> p_col_idx: array<u32>;
@group(0) @binding(15) var<storage, read> p_values: array<f32>;
@group(0) @binding(16) var<storage, read> out_row_ptr: array<u32>;
@group(0) @binding(17) var<storage, read> out_col_idx: array<u32>;

fn index(g: vec3<u32>, w: vec3<u32>) -> u32 {
    return g.x + g.y * w.x * 256u;
}

// y = x + dinv ⊙ (b − A x)
@compute @workgroup_size(256)
fn jacobi_sweep(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= dims.n) {
        return;
    }
    var s = 0.0;
    for (var k = row_ptr[i]; k < row_ptr[i + 1u]; k = k + 1u) {
        s = s + values[k] * x[col_idx[k]];
    }
    y[i] = x[i] + dinv[i] * (b[i] - s);
}

// The place of column `wanted` in the written row (out_col_idx[start .. start + len], sorted),
// len where it is not.
fn out_place(start: u32, len: u32, wanted: u32) -> u32 {
    var lo = 0u;
    var hi = len;
    while (lo < hi) {
        let mid = (lo + hi) / 2u;
        if (out_col_idx[start + mid] < wanted) {
            lo = mid + 1u;
        } else {
            hi = mid;
        }
    }
    return select(len, lo, lo < len && out_col_idx[start + lo] == wanted);
}

// Pᵀ A P as R (A P): this product run twice, A · P, then R · (A P), two nested loops per pass
// (one pass of three loops over divergent rows lost products on lavapipe: 47 of 10,442
// coarse entries wrong, right with the same loops run uniformly). One invocation per row i of
// the left factor (dims.n rows), which alone writes row i of the product: over the left
// factor's row and the right factor's row j, each l_ij r_jJ added at J's place.
@compute @workgroup_size(256)
fn galerkin_product(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= dims.n) {
        return;
    }
    let start = out_row_ptr[i];
    let len = out_row_ptr[i + 1u] - start;
    for (var e = 0u; e < len; e = e + 1u) {
        y[start + e] = 0.0;
    }
    for (var k = row_ptr[i]; k < row_ptr[i + 1u]; k = k + 1u) {
        let j = col_idx[k];
        let a = values[k];
        for (var f = p_row_ptr[j]; f < p_row_ptr[j + 1u]; f = f + 1u) {
            let at = out_place(start, len, p_col_idx[f]);
            if (at < len) {
                y[start + at] = y[start + at] + a * p_values[f];
            }
        }
    }
}

// y[i] = 1 / Σ_j |a_ij|, 0 on an empty row: the l1-Jacobi smoother converges on any SPD
// matrix without an eigenvalue estimate.
@compute @workgroup_size(256)
fn l1_inverse(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= dims.n) {
        return;
    }
    var s = 0.0;
    for (var k = row_ptr[i]; k < row_ptr[i + 1u]; k = k + 1u) {
        s = s + abs(values[k]);
    }
    y[i] = select(0.0, 1.0 / s, s > 0.0);
}

// One workgroup: the coarsest matrix (CSR, dims.n rows) into y as a dense row-major n × n
// block, then inverted in place by Gauss–Jordan without pivoting (it is SPD). Each invocation
// owns rows t, t + 256, ...; the barriers separate the pivot row's scaling from the
// elimination.
@compute @workgroup_size(256)
fn coarse_invert(@builtin(local_invocation_index) t: u32) {
    let n = dims.n;
    for (var e = t; e < n * n; e = e + 256u) {
        y[e] = 0.0;
    }
    storageBarrier();
    for (var i = t; i < n; i = i + 256u) {
        for (var k = row_ptr[i]; k < row_ptr[i + 1u]; k = k + 1u) {
            y[i * n + col_idx[k]] = values[k];
        }
    }
    storageBarrier();
    for (var p = 0u; p < n; p = p + 1u) {
        let pivot = y[p * n + p];
        storageBarrier();
        for (var j = t; j < n; j = j + 256u) {
            let a = select(y[p * n + j], 1.0, j == p);
            y[p * n + j] = a / pivot;
        }
        storageBarrier();
        for (var i = t; i < n; i = i + 256u) {
            if (i != p) {
                let f = y[i * n + p];
                for (var j = 0u; j < n; j = j + 1u) {
                    let a = select(y[i * n + j], 0.0, j == p);
                    y[i * n + j] = a - f * y[p * n + j];
                }
            }
        }
        storageBarrier();
    }
}

// y = ½ (D + Dᵀ) b with D the coarsest inverse (dims.n rows): symmetric although f32
// Gauss–Jordan is not exactly, so the V-cycle stays a symmetric preconditioner.
@compute @workgroup_size(256)
fn dense_matvec(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    let n = dims.n;
    if (i >= n) {
        return;
    }
    var s = 0.0;
    for (var j = 0u; j < n; j = j + 1u) {
        s = s + 0.5 * (dense[i * n + j] + dense[j * n + i]) * b[j];
    }
    y[i] = s;
}
