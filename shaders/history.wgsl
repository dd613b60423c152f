// The history's load ρ̃/Δt ∫ h·v on the device, in a fixed layout of seven trace points per
// element (cpu::export's history operator lists them compactly): an uncut element's quadrature
// points, a cut element's six P2 nodes (h is interpolated from them there, as on the host) and
// its centroid, which nothing reads. `history_points` places them from the step's cover;
// `history_load`, one invocation per velocity row, sums over the row's elements in increasing
// order: on an uncut element ρ_T/Δt Σ_q w_q N_a h_q (ρ_T the fluid's or the covering body's),
// on a cut element 1/Δt Σ_b (ρ M_ab + the particles' excess mass) h_b; and on every covered
// element the buoyancy ∫ χ(ρ_i − ρ) g N_a, which is g Σ_b of the excess mass (Σ_b N_b = 1).
// f64 sums of the f32 history. Compiled only with SHADER_F64. CPU twins: gpu::history_twins,
// same names.

const NO_SLOT: u32 = 0xffffffffu;

struct History {
    elements: u32,
    rows: u32,
    nodes: u32,
    pad: u32,
    rho: f64,
    inv_dt: f64,
    // 1 / the BDF mass factor: penalized_local's excess mass carries it, the history does not.
    excess_scale: f64,
    pad2: f64,
    gravity: vec2<f64>,
}

@group(0) @binding(0) var<uniform> hp: History;
// The element rule: (λ0, λ1, λ2, w) per point.
@group(0) @binding(1) var<storage, read> rule: array<f64>;
// Per element its corners (x0, y0, x1, y1, x2, y2) and area.
@group(0) @binding(2) var<storage, read> corners: array<f64>;
@group(0) @binding(3) var<storage, read> areas: array<f64>;
@group(0) @binding(4) var<storage, read> slot_of: array<u32>;
@group(0) @binding(5) var<storage, read> slot_density: array<f64>;
@group(0) @binding(6) var<storage, read> mass_local: array<f64>;
@group(0) @binding(7) var<storage, read> dirichlet: array<u32>;
@group(0) @binding(8) var<storage, read> node_ptr: array<u32>;
@group(0) @binding(9) var<storage, read> node_elements: array<u32>;
@group(0) @binding(10) var<storage, read> tri_nodes: array<u32>;
@group(0) @binding(11) var<storage, read_write> points: array<vec2<f32>>;
@group(0) @binding(12) var<storage, read> history: array<vec2<f32>>;
@group(0) @binding(13) var<storage, read_write> rhs_v: array<f32>;

fn is_cut(t: u32) -> bool {
    let s = slot_of[t];
    return s != NO_SLOT && slot_density[s] == f64(0.0);
}

fn rule_point(q: u32) -> vec3<f64> {
    return vec3<f64>(rule[4u * q], rule[4u * q + 1u], rule[4u * q + 2u]);
}

fn node_point(q: u32) -> vec3<f64> {
    let h = f64(0.5);
    let z = f64(0.0);
    let o = f64(1.0);
    switch q {
        case 0u: { return vec3<f64>(o, z, z); }
        case 1u: { return vec3<f64>(z, o, z); }
        case 2u: { return vec3<f64>(z, z, o); }
        case 3u: { return vec3<f64>(h, h, z); }
        case 4u: { return vec3<f64>(z, h, h); }
        case 5u: { return vec3<f64>(h, z, h); }
        default: { return rule_point(0u); }
    }
}

@compute @workgroup_size(64)
fn history_points(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let k = g.x + g.y * w.x * 64u;
    let t = k / 7u;
    if (t >= hp.elements) {
        return;
    }
    let q = k % 7u;
    var l = rule_point(q);
    if (is_cut(t)) {
        l = node_point(q);
    }
    let c = 6u * t;
    let x = l.x * corners[c] + l.y * corners[c + 2u] + l.z * corners[c + 4u];
    let y = l.x * corners[c + 1u] + l.y * corners[c + 3u] + l.z * corners[c + 5u];
    points[k] = vec2<f32>(f32(x), f32(y));
}

@compute @workgroup_size(64)
fn history_load(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let r = g.x + g.y * w.x * 64u;
    if (r >= hp.rows) {
        return;
    }
    if (dirichlet[r] != 0u) {
        rhs_v[r] = 0.0;
        return;
    }
    let ci = r / hp.nodes;
    let node = r - ci * hp.nodes;
    var sum = f64(0.0);
    for (var e = node_ptr[node]; e < node_ptr[node + 1u]; e++) {
        let t = node_elements[e];
        var la = 0u;
        for (var l = 0u; l < 6u; l++) {
            if (tri_nodes[6u * t + l] == node) {
                la = l;
            }
        }
        let area = areas[t];
        let s = slot_of[t];
        if (s != NO_SLOT) {
            var excess = f64(0.0);
            for (var b = 0u; b < 6u; b++) {
                excess = excess + mass_local[36u * s + 6u * la + b];
            }
            sum = sum + hp.gravity[ci] * hp.excess_scale * excess;
        }
        if (is_cut(t)) {
            for (var b = 0u; b < 6u; b++) {
                var m = f64(0.0);
                for (var q = 0u; q < 7u; q++) {
                    let lq = rule_point(q);
                    m = m + rule[4u * q + 3u] * p2_value(la, lq) * p2_value(b, lq);
                }
                let weight = hp.inv_dt * (hp.rho * area * m + hp.excess_scale * mass_local[36u * s + 6u * la + b]);
                sum = sum + weight * f64(history[7u * t + b][ci]);
            }
        } else {
            var rho = hp.rho;
            if (s != NO_SLOT) {
                rho = slot_density[s];
            }
            for (var q = 0u; q < 7u; q++) {
                let weight = hp.inv_dt * rho * rule[4u * q + 3u] * area * p2_value(la, rule_point(q));
                sum = sum + weight * f64(history[7u * t + q][ci]);
            }
        }
    }
    rhs_v[r] = f32(sum);
}
