// The particles' share of the velocity block (cpu::penalized) assembled on the device in f64.
// `penalized_local`: one workgroup per covered element, one invocation per entry (i a, j b) of
// its 12×12 local matrix from each body's χ-weighted moments (a part): excess ∫χ ∂_j N_a ∂_i N_b
// + δ_ij (mass ∫χ N_a N_b + excess ∫χ ∇N_a·∇N_b), and on a mean-form part η/|B∩T| (g_a,j g_b,i
// + δ_ij g_a·g_b) with g = ∫χ ∇N. `penalized_gather`: one invocation per velocity row touching
// a covered element, which sums the local entries of its elements onto the particle-free system
// (f64) in its columns that are not boundary rows (eliminated symmetrically, as on the host), and
// writes A's f32 copy and its Jacobi diagonal (no atomics; elements in increasing order). The
// excess mass alone goes to `mass_local` for the history's load (history.wgsl).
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
    // The system's values from this index on are in system_values_hi (above one binding).
    split: u32,
    pad0: u32,
}

@group(0) @binding(0) var<uniform> lp: Local;
// Per slot ∂λ_k/∂x_c at [6 slot + 2k + c]; per part (fem::moments) its fifteen moments
// ∫_T χ λ^β, then mass, excess and eta: PART values at [PART p].
@group(0) @binding(1) var<storage, read> gradients: array<f64>;
@group(0) @binding(2) var<storage, read> part_start: array<u32>;
@group(0) @binding(3) var<storage, read> parts: array<f64>;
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
@group(0) @binding(22) var<storage, read_write> system_values_hi: array<f64>;
@group(0) @binding(17) var<storage, read_write> a_values: array<f32>;
@group(0) @binding(18) var<storage, read_write> inv_diag: array<f32>;
// Per slot the 6×6 excess mass Σ mass ∫χ N_a N_b alone (the history's ρ̃ mass, history.wgsl).
@group(0) @binding(19) var<storage, read_write> mass_local: array<f64>;
// Per velocity row its boundary value at full inflow (0 off the inflow), and the inflow lift,
// particle-free as exported, to which the particles' share −Σ_c δK_rc g_c over the eliminated
// inflow columns c is added in f64 (the share and the fluid's lift can nearly cancel).
@group(0) @binding(20) var<storage, read> inflow: array<f64>;
@group(0) @binding(21) var<storage, read_write> lift: array<f32>;

const PART: u32 = 18u;

fn system_value(k: u32) -> f64 {
    if (k < gp.split) {
        return system_values[k];
    }
    return system_values_hi[k - gp.split];
}

fn set_system_value(k: u32, v: f64) {
    if (k < gp.split) {
        system_values[k] = v;
    } else {
        system_values_hi[k - gp.split] = v;
    }
}

fn derivative(a: u32, k: u32, x: u32) -> f64 {
    return f64(p2_derivative(a, k, x));
}

// ∫χ N_a N_b of the part at `base`.
fn mass_moment(base: u32, a: u32, b: u32) -> f64 {
    var sum = f64(0.0);
    for (var p = 0u; p < 6u; p++) {
        for (var q = 0u; q < 6u; q++) {
            sum = sum + f64(p2_quadratic(a, p)) * f64(p2_quadratic(b, q)) * parts[base + product(p, q)];
        }
    }
    return sum;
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
    var g: array<f64, 6>;
    for (var q = 0u; q < 6u; q++) {
        g[q] = gradients[6u * s + q];
    }
    var sum = f64(0.0);
    var mass_sum = f64(0.0);
    for (var p = part_start[s]; p < part_start[s + 1u]; p++) {
        let base = PART * p;
        let mass = parts[base + 15u];
        let excess = parts[base + 16u];
        let eta = parts[base + 17u];
        // The degree-2, 1 and 0 moments from the degree-4 ones, by Σλ = 1.
        var m3: array<f64, 10>;
        for (var d = 0u; d < 4u; d++) {
            for (var k = 0u; k <= d; k++) {
                let jj = d - k;
                m3[monomial(jj, k)] = parts[base + monomial(jj, k)] + parts[base + monomial(jj + 1u, k)] + parts[base + monomial(jj, k + 1u)];
            }
        }
        var m2: array<f64, 6>;
        for (var d = 0u; d < 3u; d++) {
            for (var k = 0u; k <= d; k++) {
                let jj = d - k;
                m2[monomial(jj, k)] = m3[monomial(jj, k)] + m3[monomial(jj + 1u, k)] + m3[monomial(jj, k + 1u)];
            }
        }
        let m1 = array<f64, 3>(m2[0] + m2[1] + m2[2], m2[1] + m2[3] + m2[4], m2[2] + m2[4] + m2[5]);
        let m0 = m1[0] + m1[1] + m1[2];
        // ∫χ ∂N_a/∂λ_k ∂N_b/∂λ_m, contracted with the gradients of λ.
        var cross = f64(0.0);
        var dot = f64(0.0);
        for (var km = 0u; km < 9u; km++) {
            let k = km / 3u;
            let m = km % 3u;
            var dd = f64(0.0);
            for (var x = 0u; x < 3u; x++) {
                for (var y = 0u; y < 3u; y++) {
                    dd = dd + derivative(a, k, x) * derivative(b, m, y) * m2[product(x, y)];
                }
            }
            cross = cross + g[2u * k + j] * g[2u * m + i] * dd;
            dot = dot + (g[2u * k] * g[2u * m] + g[2u * k + 1u] * g[2u * m + 1u]) * dd;
        }
        var term = excess * cross;
        let mass_ab = mass_moment(base, a, b);
        if (i == j) {
            term = term + mass * mass_ab + excess * dot;
        }
        sum = sum + term;
        mass_sum = mass_sum + mass * mass_ab;
        if (eta > f64(0.0) && m0 > f64(0.0)) {
            var ga = vec2<f64>(f64(0.0), f64(0.0));
            var gb = vec2<f64>(f64(0.0), f64(0.0));
            for (var k = 0u; k < 3u; k++) {
                let da = derivative(a, k, 0u) * m1[0] + derivative(a, k, 1u) * m1[1] + derivative(a, k, 2u) * m1[2];
                let db = derivative(b, k, 0u) * m1[0] + derivative(b, k, 1u) * m1[1] + derivative(b, k, 2u) * m1[2];
                let gk = vec2<f64>(g[2u * k], g[2u * k + 1u]);
                ga = vec2<f64>(ga.x + da * gk.x, ga.y + da * gk.y);
                gb = vec2<f64>(gb.x + db * gk.x, gb.y + db * gk.y);
            }
            var t = ga[j] * gb[i];
            if (i == j) {
                t = t + (ga.x * gb.x + ga.y * gb.y);
            }
            sum = sum + eta / m0 * t;
        }
    }
    if (i == 0u && j == 0u) {
        mass_local[36u * s + 6u * a + b] = mass_sum;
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
    var moved = f64(0.0);
    for (var q = 0u; q < len; q++) {
        let col = system_col_idx[first + q];
        // Boundary columns are eliminated: the inflow's go into the lift.
        let boundary = dirichlet[col] != 0u;
        if (boundary && inflow[col] == f64(0.0)) {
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
        if (boundary) {
            moved = moved + sum * inflow[col];
            continue;
        }
        let v = system_value(first + q) + sum;
        set_system_value(first + q, v);
        a_values[first_a + q] = f32(v);
        if (col == r) {
            inv_diag[r] = 1.0 / f32(v);
        }
    }
    lift[r] = f32(f64(lift[r]) - moved);
}
