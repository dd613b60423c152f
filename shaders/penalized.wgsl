// The particles' share of the velocity block (cpu::penalized) assembled on the device in f64.
// `penalized_local`: one workgroup per covered element, one invocation per entry (i a, j b) of
// its 12×12 local matrix: Σ_points w (excess ∂_j N_a ∂_i N_b + δ_ij (mass N_a N_b + excess
// ∇N_a·∇N_b)), plus per body run of a mean-form cut element η/|B∩T| (g_a,j g_b,i + δ_ij g_a·g_b)
// with g = ∫_{B∩T} ∇N. `penalized_gather`: one invocation per velocity row touching a covered
// element, which sums the local entries of its elements onto the particle-free system (f64) in
// its columns that are not boundary rows (eliminated symmetrically, as on the host), and writes
// A's f32 copy and its Jacobi diagonal (no atomics; elements in increasing order). The excess
// mass alone goes to `mass_local` for the history's load (history.wgsl).
// Compiled only where the device has SHADER_F64. CPU twins: gpu::penalized_twins, same names.

const NO_SLOT: u32 = 0xffffffffu;

struct Local {
    slots: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

struct Gather {
    // Velocity rows, and P2 nodes (u_y of node a is row nodes + a).
    rows: u32,
    nodes: u32,
    pad0: u32,
    pad1: u32,
}

struct Run {
    start: u32,
    end: u32,
    eta: f64,
}

@group(0) @binding(0) var<uniform> lp: Local;
// Per slot ∂λ_k/∂x_c at [6 slot + 2k + c]; per point (λ0, λ1, λ2, weight, mass, excess, moment).
@group(0) @binding(1) var<storage, read> gradients: array<f64>;
@group(0) @binding(2) var<storage, read> point_start: array<u32>;
@group(0) @binding(3) var<storage, read> points: array<f64>;
@group(0) @binding(4) var<storage, read> run_start: array<u32>;
@group(0) @binding(5) var<storage, read> runs: array<Run>;
@group(0) @binding(6) var<storage, read_write> delta: array<f64>;
@group(0) @binding(7) var<uniform> gp: Gather;
@group(0) @binding(8) var<storage, read> dirichlet: array<u32>;
// Each P2 node's elements, in increasing order.
@group(0) @binding(9) var<storage, read> node_ptr: array<u32>;
@group(0) @binding(10) var<storage, read> node_elements: array<u32>;
@group(0) @binding(11) var<storage, read> tri_nodes: array<u32>;
@group(0) @binding(12) var<storage, read> slot_of: array<u32>;
@group(0) @binding(13) var<storage, read> system_row_ptr: array<u32>;
@group(0) @binding(14) var<storage, read> system_col_idx: array<u32>;
@group(0) @binding(15) var<storage, read> a_row_ptr: array<u32>;
@group(0) @binding(16) var<storage, read_write> system_values: array<f64>;
@group(0) @binding(17) var<storage, read_write> a_values: array<f32>;
@group(0) @binding(18) var<storage, read_write> inv_diag: array<f32>;
// Per slot the 6×6 excess mass Σ w mass N_a N_b alone (the history's ρ̃ mass, history.wgsl).
@group(0) @binding(19) var<storage, read_write> mass_local: array<f64>;

fn bary_at(p: u32) -> vec3<f64> {
    return vec3<f64>(points[7u * p], points[7u * p + 1u], points[7u * p + 2u]);
}

fn p2_gradient(a: u32, l: vec3<f64>, s: u32) -> vec2<f64> {
    let g0 = vec2<f64>(gradients[6u * s], gradients[6u * s + 1u]);
    let g1 = vec2<f64>(gradients[6u * s + 2u], gradients[6u * s + 3u]);
    let g2 = vec2<f64>(gradients[6u * s + 4u], gradients[6u * s + 5u]);
    switch a {
        case 0u: { return (f64(4.0) * l.x - f64(1.0)) * g0; }
        case 1u: { return (f64(4.0) * l.y - f64(1.0)) * g1; }
        case 2u: { return (f64(4.0) * l.z - f64(1.0)) * g2; }
        case 3u: { return f64(4.0) * (l.y * g0 + l.x * g1); }
        case 4u: { return f64(4.0) * (l.z * g1 + l.y * g2); }
        default: { return f64(4.0) * (l.x * g2 + l.z * g0); }
    }
}

@compute @workgroup_size(144)
fn penalized_local(@builtin(local_invocation_index) e: u32, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let s = wg.x + wg.y * nw.x;
    if (s >= lp.slots) {
        return;
    }
    let r = e / 12u;
    let c = e % 12u;
    let i = r / 6u;
    let a = r % 6u;
    let j = c / 6u;
    let b = c % 6u;
    var sum = f64(0.0);
    var mass_sum = f64(0.0);
    for (var p = point_start[s]; p < point_start[s + 1u]; p++) {
        let l = bary_at(p);
        let w = points[7u * p + 3u];
        let mass = points[7u * p + 4u];
        let excess = points[7u * p + 5u];
        let da = p2_gradient(a, l, s);
        let db = p2_gradient(b, l, s);
        var term = excess * da[j] * db[i];
        let mass_term = mass * p2_value(a, l) * p2_value(b, l);
        if (i == j) {
            term = term + mass_term + excess * (da.x * db.x + da.y * db.y);
        }
        sum = sum + w * term;
        mass_sum = mass_sum + w * mass_term;
    }
    if (i == 0u && j == 0u) {
        mass_local[36u * s + 6u * a + b] = mass_sum;
    }
    for (var k = run_start[s]; k < run_start[s + 1u]; k++) {
        let run = runs[k];
        var area = f64(0.0);
        var ga = vec2<f64>(f64(0.0), f64(0.0));
        var gb = vec2<f64>(f64(0.0), f64(0.0));
        for (var p = run.start; p < run.end; p++) {
            let l = bary_at(p);
            let m = points[7u * p + 6u];
            area = area + m;
            ga = ga + m * p2_gradient(a, l, s);
            gb = gb + m * p2_gradient(b, l, s);
        }
        if (area > f64(0.0)) {
            var t = ga[j] * gb[i];
            if (i == j) {
                t = t + (ga.x * gb.x + ga.y * gb.y);
            }
            sum = sum + run.eta / area * t;
        }
    }
    delta[144u * s + e] = sum;
}

@compute @workgroup_size(64)
fn penalized_gather(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let r = g.x + g.y * w.x * 64u;
    if (r >= gp.rows) {
        return;
    }
    if (dirichlet[r] != 0u) {
        return;
    }
    let ci = r / gp.nodes;
    let node = r - ci * gp.nodes;
    let e0 = node_ptr[node];
    let e1 = node_ptr[node + 1u];
    var covered = false;
    for (var e = e0; e < e1; e++) {
        covered = covered || slot_of[node_elements[e]] != NO_SLOT;
    }
    if (!covered) {
        return;
    }
    let first = system_row_ptr[r];
    let first_a = a_row_ptr[r];
    let len = a_row_ptr[r + 1u] - first_a;
    for (var q = 0u; q < len; q++) {
        let col = system_col_idx[first + q];
        // Boundary columns are eliminated (the inflow's share is in the lift).
        if (dirichlet[col] != 0u) {
            continue;
        }
        let cj = col / gp.nodes;
        let m = col - cj * gp.nodes;
        var sum = f64(0.0);
        for (var e = e0; e < e1; e++) {
            let t = node_elements[e];
            let s = slot_of[t];
            if (s == NO_SLOT) {
                continue;
            }
            var la = 6u;
            var lb = 6u;
            for (var l = 0u; l < 6u; l++) {
                let nd = tri_nodes[6u * t + l];
                if (nd == node) {
                    la = l;
                }
                if (nd == m) {
                    lb = l;
                }
            }
            if (lb < 6u) {
                sum = sum + delta[144u * s + (6u * ci + la) * 12u + 6u * cj + lb];
            }
        }
        let v = system_values[first + q] + sum;
        system_values[first + q] = v;
        a_values[first_a + q] = f32(v);
        if (col == r) {
            inv_diag[r] = 1.0 / f32(v);
        }
    }
}
