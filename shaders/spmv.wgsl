// CSR sparse matrix-vector products in f32, one invocation per row, summing in column order.
// CPU twins: gpu::twins::{spmv, spmv_add, residual}.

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

fn row_times_x(i: u32) -> f32 {
    var s = 0.0;
    for (var k = row_ptr[i]; k < row_ptr[i + 1u]; k = k + 1u) {
        s = s + values[k] * x[col_idx[k]];
    }
    return s;
}

// y = A x
@compute @workgroup_size(256)
fn spmv(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = g.x + g.y * w.x * 256u;
    if (i < dims.n) {
        y[i] = row_times_x(i);
    }
}

// y = b - A x
@compute @workgroup_size(256)
fn residual(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = g.x + g.y * w.x * 256u;
    if (i < dims.n) {
        y[i] = b[i] - row_times_x(i);
    }
}

// y = y + A x
@compute @workgroup_size(256)
fn spmv_add(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = g.x + g.y * w.x * 256u;
    if (i < dims.n) {
        y[i] = y[i] + row_times_x(i);
    }
}
