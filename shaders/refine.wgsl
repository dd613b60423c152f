// Mixed-precision iterative refinement of the step's saddle point (DESIGN.md §3): the iterate
// x = [u; p] in f64, its residual with the f64 matrix, and its update by a correction the f32
// Uzawa-CG solved. Compiled only where the device has SHADER_F64; elsewhere the CPU twins
// (gpu::refine_twins, same names) do this on the host.

struct Refine {
    // Rows of the whole system, and how many of them are velocity rows.
    n: u32,
    nv: u32,
    // The correction's scale s: the residual is handed to f32 as r / s, and x += s · δ.
    scale: f32,
    // K's values from this index on are in values_hi (K above one storage binding).
    split: u32,
}

@group(0) @binding(0) var<uniform> refine: Refine;
@group(0) @binding(1) var<storage, read> row_ptr: array<u32>;
@group(0) @binding(2) var<storage, read> col_idx: array<u32>;
@group(0) @binding(3) var<storage, read> values: array<f64>;
@group(0) @binding(14) var<storage, read> values_hi: array<f64>;
@group(0) @binding(4) var<storage, read_write> x: array<f64>;
// f32 inputs, velocity part and pressure part: the right-hand side, the correction or the state.
@group(0) @binding(5) var<storage, read> in_v: array<f32>;
@group(0) @binding(6) var<storage, read> in_p: array<f32>;
// f32 outputs: the scaled residual, or the state.
@group(0) @binding(7) var<storage, read_write> out_v: array<f32>;
@group(0) @binding(8) var<storage, read_write> out_p: array<f32>;

fn row(g: vec3<u32>, w: vec3<u32>) -> u32 {
    return g.x + g.y * w.x * 256u;
}

fn value(k: u32) -> f64 {
    if (k < refine.split) {
        return values[k];
    }
    return values_hi[k - refine.split];
}

fn input(i: u32) -> f32 {
    if (i < refine.nv) {
        return in_v[i];
    }
    return in_p[i - refine.nv];
}

fn output(i: u32, v: f32) {
    if (i < refine.nv) {
        out_v[i] = v;
    } else {
        out_p[i - refine.nv] = v;
    }
}

// x = [u; p] from the f32 state.
@compute @workgroup_size(256)
fn refine_widen(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = row(g, w);
    if (i < refine.n) {
        x[i] = f64(input(i));
    }
}

// out = (rhs − K x) / s, the sum in f64 in column order.
@compute @workgroup_size(256)
fn refine_residual(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = row(g, w);
    if (i >= refine.n) {
        return;
    }
    var r = f64(input(i));
    for (var k = row_ptr[i]; k < row_ptr[i + 1u]; k = k + 1u) {
        r = r - value(k) * x[col_idx[k]];
    }
    output(i, f32(r / f64(refine.scale)));
}

// x += s · δ
@compute @workgroup_size(256)
fn refine_update(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = row(g, w);
    if (i < refine.n) {
        x[i] = x[i] + f64(refine.scale) * f64(input(i));
    }
}

// The f32 state from x.
@compute @workgroup_size(256)
fn refine_narrow(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = row(g, w);
    if (i < refine.n) {
        output(i, f32(x[i]));
    }
}

// A term computed in f32 each step (the outlet's backflow), added to the f64 system at the
// entries it touches: system[index[e]] = base[e] + term[e].
struct Patch {
    n_entries: u32,
    // K's values from this index on are in patched_hi.
    split: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(9) var<uniform> pp: Patch;
@group(0) @binding(10) var<storage, read> patch_index: array<u32>;
@group(0) @binding(11) var<storage, read_write> patch_base: array<f64>;
@group(0) @binding(12) var<storage, read> patch_term: array<f32>;
@group(0) @binding(13) var<storage, read_write> patched: array<f64>;
@group(0) @binding(15) var<storage, read_write> patched_hi: array<f64>;

fn patched_value(k: u32) -> f64 {
    if (k < pp.split) {
        return patched[k];
    }
    return patched_hi[k - pp.split];
}

fn set_patched(k: u32, v: f64) {
    if (k < pp.split) {
        patched[k] = v;
    } else {
        patched_hi[k - pp.split] = v;
    }
}

@compute @workgroup_size(64)
fn refine_patch(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let e = g.x + g.y * w.x * 64u;
    if (e < pp.n_entries) {
        set_patched(patch_index[e], patch_base[e] + f64(patch_term[e]));
    }
}

// The patch's base from the system's values where the device assembled them.
@compute @workgroup_size(64)
fn refine_rebase(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let e = g.x + g.y * w.x * 64u;
    if (e < pp.n_entries) {
        patch_base[e] = patched_value(patch_index[e]);
    }
}
