// Assembly into the fixed CSR pattern through a precomputed gather map: one invocation per
// nonzero sums, in element order, the local-matrix entries that land on it. Deterministic, no
// float atomics. CPU twin: gpu::twins::assemble_gather.

struct Dims {
    nnz: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> dims: Dims;
@group(0) @binding(1) var<storage, read> gather_ptr: array<u32>;
@group(0) @binding(2) var<storage, read> gather_src: array<u32>;
@group(0) @binding(3) var<storage, read> local_entries: array<f32>;
@group(0) @binding(4) var<storage, read_write> values: array<f32>;

@compute @workgroup_size(256)
fn assemble_gather(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let k = g.x + g.y * w.x * 256u;
    if (k < dims.nnz) {
        var s = 0.0;
        for (var j = gather_ptr[k]; j < gather_ptr[k + 1u]; j = j + 1u) {
            s = s + local_entries[gather_src[j]];
        }
        values[k] = s;
    }
}
