// The outlet's backflow stabilization β ρ ∫_out (u^n·n)⁻ u·v ds (cpu::backflow) on the device:
// one invocation per nonzero of A the term touches, summing its Gauss-point terms in table
// order (no atomics). It writes A's value (base + term) and the term itself, which the f64
// refinement adds to its copy of the system. CPU twin: gpu::twins::outlet_backflow.
// `backflow_rebase` takes each entry's base from A's values where the device assembled them.

struct Backflow {
    n_entries: u32,
    // Velocity nodes: u_y of node a is u[n_nodes + a].
    n_nodes: u32,
    pad: vec2<u32>,
}

struct OutletPoint {
    nodes: vec4<u32>,
    phi: vec4<f32>,
    normal: vec4<f32>,
}

@group(0) @binding(0) var<uniform> bf: Backflow;
// A Gauss point's term: coef · (u^n·n)⁻ at points[point].
struct Term {
    point: u32,
    coef: f32,
}

// Where an entry sits in A's values, and A's value there without the term.
struct Entry {
    index: u32,
    base: f32,
}

@group(0) @binding(1) var<storage, read> points: array<OutletPoint>;
@group(0) @binding(2) var<storage, read> term_ptr: array<u32>;
@group(0) @binding(3) var<storage, read> terms: array<Term>;
@group(0) @binding(4) var<storage, read_write> entries: array<Entry>;
@group(0) @binding(5) var<storage, read> u: array<f32>;
@group(0) @binding(6) var<storage, read_write> a_values: array<f32>;
@group(0) @binding(7) var<storage, read_write> term: array<f32>;

// (u^n·n)⁻ at an outlet Gauss point.
fn inflow(p: OutletPoint) -> f32 {
    var un = 0.0;
    for (var a = 0u; a < 3u; a++) {
        un += p.phi[a] * (u[p.nodes[a]] * p.normal.x + u[bf.n_nodes + p.nodes[a]] * p.normal.y);
    }
    return max(0.0, -un);
}

@compute @workgroup_size(64)
fn outlet_backflow(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let e = g.x + g.y * w.x * 64u;
    if (e >= bf.n_entries) {
        return;
    }
    var s = 0.0;
    for (var t = term_ptr[e]; t < term_ptr[e + 1u]; t++) {
        s += terms[t].coef * inflow(points[terms[t].point]);
    }
    term[e] = s;
    a_values[entries[e].index] = entries[e].base + s;
}

@compute @workgroup_size(64)
fn backflow_rebase(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let e = g.x + g.y * w.x * 64u;
    if (e < bf.n_entries) {
        entries[e].base = a_values[entries[e].index];
    }
}
