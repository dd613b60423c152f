// Deterministic dot products and maxima of non-negative values: each workgroup owns a fixed slice and sums it with a fixed
// shared-memory tree (no float atomics, nothing depends on the subgroup size), then one
// workgroup sums the partials the same way. CPU twins: gpu::twins::{dot_partial, reduce_partials, max_partial, reduce_max}.

struct Red {
    n: u32,
    per_group: u32,
    m: u32,
    slot: u32,
}

@group(0) @binding(0) var<uniform> red: Red;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> partials: array<f32>;
@group(0) @binding(4) var<storage, read_write> scalars: array<f32>;

var<workgroup> tree: array<f32, 256>;

fn tree_sum(t: u32) {
    workgroupBarrier();
    for (var s = 128u; s > 0u; s = s >> 1u) {
        if (t < s) {
            tree[t] = tree[t] + tree[t + s];
        }
        workgroupBarrier();
    }
}

// partials[group] = sum of a[i] b[i] over the group's slice
@compute @workgroup_size(256)
fn dot_partial(@builtin(local_invocation_id) l: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let group = wg.x + wg.y * w.x;
    let start = group * red.per_group;
    let end = min(start + red.per_group, red.n);
    var s = 0.0;
    for (var i = start + l.x; i < end; i = i + 256u) {
        s = s + a[i] * b[i];
    }
    tree[l.x] = s;
    tree_sum(l.x);
    if (l.x == 0u && group < red.m) {
        partials[group] = tree[0];
    }
}

// scalars[slot] = sum of partials[0..m]
@compute @workgroup_size(256)
fn reduce_partials(@builtin(local_invocation_id) l: vec3<u32>) {
    var s = 0.0;
    for (var i = l.x; i < red.m; i = i + 256u) {
        s = s + partials[i];
    }
    tree[l.x] = s;
    tree_sum(l.x);
    if (l.x == 0u) {
        scalars[red.slot] = tree[0];
    }
}

fn tree_max(t: u32) {
    workgroupBarrier();
    for (var s = 128u; s > 0u; s = s >> 1u) {
        if (t < s) {
            tree[t] = max(tree[t], tree[t + s]);
        }
        workgroupBarrier();
    }
}

// partials[group] = max of a[i] (all ≥ 0) over the group's slice
@compute @workgroup_size(256)
fn max_partial(@builtin(local_invocation_id) l: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let group = wg.x + wg.y * w.x;
    let start = group * red.per_group;
    let end = min(start + red.per_group, red.n);
    var s = 0.0;
    for (var i = start + l.x; i < end; i = i + 256u) {
        s = max(s, a[i]);
    }
    tree[l.x] = s;
    tree_max(l.x);
    if (l.x == 0u && group < red.m) {
        partials[group] = tree[0];
    }
}

// scalars[slot] = max of partials[0..m]
@compute @workgroup_size(256)
fn reduce_max(@builtin(local_invocation_id) l: vec3<u32>) {
    var s = 0.0;
    for (var i = l.x; i < red.m; i = i + 256u) {
        s = max(s, partials[i]);
    }
    tree[l.x] = s;
    tree_max(l.x);
    if (l.x == 0u) {
        scalars[red.slot] = tree[0];
    }
}
