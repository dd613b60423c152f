// The Cahouet–Chabard pressure Laplacian B D⁻¹ Bᵀ (cpu::laplacian_layout) from the device's
// own cover, in f64. `laplacian_inverse_mass`: one invocation per velocity unknown, 1/D of its
// node (0 on a Dirichlet row): the particle-free D (fluid and obstacles, from the host) plus,
// on each covered element of the node in increasing order, the node's lumped share (1/19 at a
// vertex, 16/57 at an edge node) of Σ_parts (ρ_b − ρ) c/Δt ∫_T χ. `laplacian_rows`: one
// invocation per pressure row i, which sums b_ik b_jk / d_k over its free unknowns k (B's row
// in column order, then Bᵀ's row k) in a private f64 row and writes its own f32 values only:
// no atomics, and (i, j) and (j, i) sum the same products in the same order. The pinned
// vertex's row is its diagonal 1, and no other row holds it.
// Compiled after grid_common.wgsl, only where the device has SHADER_F64. CPU twins:
// gpu::laplacian_twins, same names.

const NONE: u32 = 0xffffffffu;
const PART: u32 = 18u;
// The longest Laplacian row the private sums hold; the host keeps longer ones.
const ROW_MAX: u32 = 64u;

struct Params {
    // Velocity unknowns (x components, then y), P2 nodes, pressure rows.
    unknowns: u32,
    nodes: u32,
    rows: u32,
    // The pinned pressure vertex (NONE without), and whether the cover's buffers are bound
    // with covered elements in them.
    pinned: u32,
    covered: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> lp: Params;
@group(0) @binding(1) var<storage, read> dirichlet: array<u32>;
// Each P2 node's elements, in increasing order, and each element's six nodes.
@group(0) @binding(2) var<storage, read> node_ptr: array<u32>;
@group(0) @binding(3) var<storage, read> node_elements: array<u32>;
@group(0) @binding(4) var<storage, read> tri_nodes: array<u32>;
// The cover (cover.wgsl): per element its slot, per slot its parts, per part its moments
// ∫_T χ λ^β (degree 4, β = (4 − s, s − k, k) at s(s+1)/2 + k) and its mass coefficient at 15.
@group(0) @binding(5) var<storage, read> slot_of: array<u32>;
@group(0) @binding(6) var<storage, read> part_start: array<u32>;
@group(0) @binding(7) var<storage, read> parts: array<f64>;
@group(0) @binding(8) var<storage, read> fluid_mass: array<f64>;
@group(0) @binding(9) var<storage, read_write> inverse_mass: array<f64>;
@group(0) @binding(10) var<storage, read> b_row_ptr: array<u32>;
@group(0) @binding(11) var<storage, read> b_col_idx: array<u32>;
@group(0) @binding(12) var<storage, read> b_values: array<f32>;
@group(0) @binding(13) var<storage, read> bt_row_ptr: array<u32>;
@group(0) @binding(14) var<storage, read> bt_col_idx: array<u32>;
@group(0) @binding(15) var<storage, read> bt_values: array<f32>;
@group(0) @binding(16) var<storage, read> l_row_ptr: array<u32>;
@group(0) @binding(17) var<storage, read> l_col_idx: array<u32>;
@group(0) @binding(18) var<storage, read_write> l_values: array<f32>;

// ∫_T χ of a part: (λ1 + λ2 + λ3)⁴ = 1 = Σ_β 4!/β! λ^β.
fn covered_area(p: u32) -> f64 {
    var fact = array<f64, 5>(f64(1.0), f64(1.0), f64(2.0), f64(6.0), f64(24.0));
    var sum = f64(0.0);
    for (var s = 0u; s <= 4u; s++) {
        for (var k = 0u; k <= s; k++) {
            sum = sum + f64(24.0) / (fact[4u - s] * fact[s - k] * fact[k]) * parts[PART * p + s * (s + 1u) / 2u + k];
        }
    }
    return sum;
}

@compute @workgroup_size(64)
fn laplacian_inverse_mass(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let k = index(g, w);
    if (k >= lp.unknowns) {
        return;
    }
    if (dirichlet[k] != 0u) {
        inverse_mass[k] = f64(0.0);
        return;
    }
    let n = select(k, k - lp.nodes, k >= lp.nodes);
    var d = fluid_mass[n];
    if (lp.covered != 0u) {
        for (var e = node_ptr[n]; e < node_ptr[n + 1u]; e++) {
            let t = node_elements[e];
            let s = slot_of[t];
            if (s == NONE) {
                continue;
            }
            var share = f64(16.0) / f64(57.0);
            for (var a = 0u; a < 3u; a++) {
                if (tri_nodes[6u * t + a] == n) {
                    share = f64(1.0) / f64(19.0);
                }
            }
            var sum = f64(0.0);
            for (var p = part_start[s]; p < part_start[s + 1u]; p++) {
                sum = sum + parts[PART * p + 15u] * covered_area(p);
            }
            d = d + share * sum;
        }
    }
    inverse_mass[k] = f64(1.0) / d;
}

@compute @workgroup_size(64)
fn laplacian_rows(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= lp.rows) {
        return;
    }
    let start = l_row_ptr[i];
    let len = l_row_ptr[i + 1u] - start;
    if (i == lp.pinned) {
        l_values[start] = f32(1.0);
        return;
    }
    var sums: array<f64, ROW_MAX>;
    for (var e = 0u; e < min(len, ROW_MAX); e++) {
        sums[e] = f64(0.0);
    }
    for (var e = b_row_ptr[i]; e < b_row_ptr[i + 1u]; e++) {
        let k = b_col_idx[e];
        if (dirichlet[k] != 0u) {
            continue;
        }
        let b_ik = f64(b_values[e]);
        let inverse = inverse_mass[k];
        for (var f = bt_row_ptr[k]; f < bt_row_ptr[k + 1u]; f++) {
            let j = bt_col_idx[f];
            if (j == lp.pinned) {
                continue;
            }
            // j's place in row i (sorted columns).
            var lo = 0u;
            var hi = len;
            while (lo < hi) {
                let mid = (lo + hi) / 2u;
                if (l_col_idx[start + mid] < j) {
                    lo = mid + 1u;
                } else {
                    hi = mid;
                }
            }
            if (lo < min(len, ROW_MAX) && l_col_idx[start + lo] == j) {
                sums[lo] = sums[lo] + b_ik * f64(bt_values[f]) * inverse;
            }
        }
    }
    for (var e = 0u; e < min(len, ROW_MAX); e++) {
        l_values[start + e] = f32(sums[e]);
    }
}
