// The smoothed-aggregation V-cycle that preconditions the Cahouet–Chabard pressure Laplacian
// (gpu::multigrid): per step, each level's l1-Jacobi diagonal and the coarsest level's dense
// inverse; per application, Jacobi sweeps and the coarsest product. spmv.wgsl's products do
// the rest: each level's values from the finer one's (the gather map is a CSR matrix over the
// fine nonzeros), restriction and prolongation.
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
