// BLAS-1 on f32 vectors. Scalars (CG's alpha, beta) are read from a device buffer, so solver
// loops never read back. CPU twins: gpu::twins::{axpy_scalar, xpay_scalar, mul, copy}.

struct Op {
    n: u32,
    slot: u32,
    sign: f32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> op: Op;
@group(0) @binding(1) var<storage, read> scalars: array<f32>;
@group(0) @binding(2) var<storage, read> x: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;
@group(0) @binding(4) var<storage, read> d: array<f32>;

fn index(g: vec3<u32>, w: vec3<u32>) -> u32 {
    return g.x + g.y * w.x * 256u;
}

// y = y + sign * scalars[slot] * x
@compute @workgroup_size(256)
fn axpy_scalar(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i < op.n) {
        y[i] = y[i] + op.sign * scalars[op.slot] * x[i];
    }
}

// y = x + scalars[slot] * y
@compute @workgroup_size(256)
fn xpay_scalar(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i < op.n) {
        y[i] = x[i] + scalars[op.slot] * y[i];
    }
}

// y = x * d (elementwise: the Jacobi preconditioner with d = 1 / diag)
@compute @workgroup_size(256)
fn mul(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i < op.n) {
        y[i] = x[i] * d[i];
    }
}

// y = x
@compute @workgroup_size(256)
fn copy(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i < op.n) {
        y[i] = x[i];
    }
}
