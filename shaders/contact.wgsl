// Maury's projection on the device (DESIGN.md §4): each particle's list of constraints (an
// adjacency list by counting sort, each list then sorted), and the dual iteration
//     λ ← max(0, y − ρ (D + Δt G V(y))),   V(λ) = V̂ + Δt M⁻¹ Gᵀ λ,
// one invocation per constraint for λ and one per particle gathering its own constraints for V:
// no float atomics, so every run gives the same bits. Uzawa keeps y = λ; the Nesterov variant
// extrapolates y with gradient restart. ρ = 1 / (Δt² · Gershgorin bound of G M⁻¹ Gᵀ).
// Compiled after contact_common.wgsl (Params, FIRST_WALL_KEY, index). CPU twins:
// gpu::contact_twins.

const BOUND: u32 = 1u;
const RHO: u32 = 2u;
const T_K: u32 = 3u;
const BETA: u32 = 4u;
const UPHILL: u32 = 5u;
const TOTAL: u32 = 9u;

@group(0) @binding(0) var<uniform> prm: Params;
@group(0) @binding(1) var<storage, read> shape: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> owned_start: array<u32>;
@group(0) @binding(3) var<storage, read> pairs: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read> geometry: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> degree: array<atomic<u32>>;
@group(0) @binding(6) var<storage, read_write> adj_fill: array<atomic<u32>>;
@group(0) @binding(7) var<storage, read> adj_start: array<u32>;
@group(0) @binding(8) var<storage, read_write> adj: array<u32>;
@group(0) @binding(9) var<storage, read_write> scalars: array<f32>;
@group(0) @binding(10) var<storage, read> v_hat: array<vec2<f32>>;
@group(0) @binding(11) var<storage, read> lam_src: array<f32>;
@group(0) @binding(12) var<storage, read_write> v_out: array<vec2<f32>>;
@group(0) @binding(13) var<storage, read> v_in: array<vec2<f32>>;
@group(0) @binding(14) var<storage, read_write> lam: array<f32>;
@group(0) @binding(15) var<storage, read_write> lam_prev: array<f32>;
@group(0) @binding(16) var<storage, read_write> y: array<f32>;
@group(0) @binding(17) var<storage, read_write> work: array<f32>;
@group(0) @binding(18) var<storage, read_write> work2: array<f32>;
@group(0) @binding(19) var<storage, read_write> is_active: array<f32>;

fn total() -> u32 {
    return min(owned_start[prm.n_particles], prm.capacity);
}

fn is_pair(c: vec2<u32>) -> bool {
    return c.y < FIRST_WALL_KEY;
}

@compute @workgroup_size(64)
fn adjacency_clear(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i < prm.n_particles) {
        atomicStore(&degree[i], 0u);
        atomicStore(&adj_fill[i], 0u);
    }
}

@compute @workgroup_size(64)
fn adjacency_count(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let k = index(g, w);
    if (k >= total()) {
        return;
    }
    let c = pairs[k];
    atomicAdd(&degree[c.x], 1u);
    if (is_pair(c)) {
        atomicAdd(&degree[c.y], 1u);
    }
}

@compute @workgroup_size(64)
fn adjacency_fill(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let k = index(g, w);
    if (k >= total()) {
        return;
    }
    let c = pairs[k];
    adj[adj_start[c.x] + atomicAdd(&adj_fill[c.x], 1u)] = k;
    if (is_pair(c)) {
        adj[adj_start[c.y] + atomicAdd(&adj_fill[c.y], 1u)] = k;
    }
}

@compute @workgroup_size(64)
fn adjacency_sort(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= prm.n_particles) {
        return;
    }
    for (var a = adj_start[i] + 1u; a < adj_start[i + 1u]; a = a + 1u) {
        let v = adj[a];
        var b = a;
        while (b > adj_start[i] && adj[b - 1u] > v) {
            adj[b] = adj[b - 1u];
            b = b - 1u;
        }
        adj[b] = v;
    }
}

// work[i] = |V̂_i|: its maximum sets the candidate margin.
@compute @workgroup_size(64)
fn particle_speed(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i < prm.n_particles) {
        var s = 0.0;
        if (shape[i].z > 0.0) {
            s = length(v_hat[i]);
        }
        work[i] = s;
    }
}

fn degree_of(i: u32) -> f32 {
    return f32(adj_start[i + 1u] - adj_start[i]);
}

// work[k] = the Gershgorin row sum of constraint k, |G_k,p · G_l,p| / m_p ≤ 1 / m_p.
@compute @workgroup_size(64)
fn contact_bound(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let k = index(g, w);
    if (k >= prm.capacity) {
        return;
    }
    var row = 0.0;
    if (k < total()) {
        let c = pairs[k];
        row = degree_of(c.x) * shape[c.x].w;
        if (is_pair(c)) {
            row = row + degree_of(c.y) * shape[c.y].w;
        }
    }
    work[k] = row;
}

@compute @workgroup_size(1)
fn contact_setup() {
    let b = scalars[BOUND];
    var rho = 0.0;
    if (b > 0.0) {
        rho = 1.0 / (prm.dt * prm.dt * b);
    }
    scalars[RHO] = rho;
    scalars[T_K] = 1.0;
    scalars[BETA] = 0.0;
    scalars[TOTAL] = f32(owned_start[prm.n_particles]);
}

// v_out = V̂ + Δt M⁻¹ Gᵀ lam_src, each particle summing its own constraints in index order.
@compute @workgroup_size(64)
fn contact_velocity(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= prm.n_particles) {
        return;
    }
    var acc = vec2<f32>(0.0, 0.0);
    for (var a = adj_start[i]; a < adj_start[i + 1u]; a = a + 1u) {
        let k = adj[a];
        let c = pairs[k];
        var sign = 1.0;
        if (is_pair(c) && c.x == i) {
            sign = -1.0;
        }
        acc = acc + (sign * lam_src[k]) * geometry[k].yz;
    }
    v_out[i] = v_hat[i] + (prm.dt * shape[i].w) * acc;
}

// D + Δt G·V for constraint k.
fn gap_after(k: u32) -> f32 {
    let c = pairs[k];
    let geo = geometry[k];
    var rel = v_in[c.x];
    if (is_pair(c)) {
        rel = v_in[c.y] - v_in[c.x];
    }
    return geo.x + prm.dt * dot(geo.yz, rel);
}

// λ ← max(0, y − ρ g(V(y))); work = −g (λ − λ_prev), whose sum decides the restart.
@compute @workgroup_size(64)
fn contact_dual(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let k = index(g, w);
    if (k >= prm.capacity) {
        return;
    }
    if (k >= total()) {
        work[k] = 0.0;
        return;
    }
    let gk = gap_after(k);
    let old = lam[k];
    let fresh = max(0.0, y[k] - scalars[RHO] * gk);
    lam_prev[k] = old;
    lam[k] = fresh;
    work[k] = -gk * (fresh - old);
}

// Nesterov's momentum, dropped (restart) when the last step went uphill.
@compute @workgroup_size(1)
fn nesterov_momentum() {
    let t = scalars[T_K];
    if (scalars[UPHILL] < 0.0) {
        scalars[T_K] = 1.0;
        scalars[BETA] = 0.0;
    } else {
        let t_next = 0.5 * (1.0 + sqrt(1.0 + 4.0 * t * t));
        scalars[BETA] = (t - 1.0) / t_next;
        scalars[T_K] = t_next;
    }
}

@compute @workgroup_size(64)
fn contact_extrapolate(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let k = index(g, w);
    if (k < total()) {
        y[k] = max(0.0, lam[k] + scalars[BETA] * (lam[k] - lam_prev[k]));
    }
}

// work = violation max(0, −g), work2 = complementarity defect |g| where λ > 0, active = λ > 0,
// at V = v_in.
@compute @workgroup_size(64)
fn contact_residual(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let k = index(g, w);
    if (k >= prm.capacity) {
        return;
    }
    var viol = 0.0;
    var comp = 0.0;
    var on = 0.0;
    if (k < total()) {
        let gk = gap_after(k);
        viol = max(0.0, -gk);
        if (lam[k] > 0.0) {
            comp = abs(gk);
            on = 1.0;
        }
    }
    work[k] = viol;
    work2[k] = comp;
    is_active[k] = on;
}
