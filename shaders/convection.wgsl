// The convection load of a steady solve, N(w)_a = ∫ ρ (w·∇)w · N_a, at every free velocity node:
// one invocation per P2 node sums, in table order, the 7-point quadrature of each element that
// holds the node (exact: the integrand is of degree 5). No atomics, deterministic. Nodes with
// Dirichlet rows have no elements in the table and get 0. CPU twin:
// gpu::convection_twins::convection_load.

struct Convection {
    // P2 velocity nodes: w_y of node a is w[n_nodes + a].
    n_nodes: u32,
    density: f32,
    pad: vec2<u32>,
}

@group(0) @binding(0) var<uniform> cv: Convection;
// The elements of each node: refs[node_ptr[a] .. node_ptr[a + 1]] = 8 · element + local node.
@group(0) @binding(1) var<storage, read> node_ptr: array<u32>;
@group(0) @binding(2) var<storage, read> node_refs: array<u32>;
// Six P2 node numbers per element (vertices, then midpoints of edges 01, 12, 20).
@group(0) @binding(3) var<storage, read> elem_nodes: array<u32>;
// Per element: (∇λ0, ∇λ1), (∇λ2, area), computed in f64 on the host (f32 coordinates differ
// by too little on fine meshes to give the gradients).
@group(0) @binding(4) var<storage, read> elem_geom: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> w: array<f32>;
@group(0) @binding(6) var<storage, read_write> load: array<f32>;

const RULE7_POINTS = array<vec3<f32>, 7>(
    vec3<f32>(0.333333333333333, 0.333333333333333, 0.333333333333333),
    vec3<f32>(0.059715871789770, 0.470142064105115, 0.470142064105115),
    vec3<f32>(0.470142064105115, 0.059715871789770, 0.470142064105115),
    vec3<f32>(0.470142064105115, 0.470142064105115, 0.059715871789770),
    vec3<f32>(0.797426985353087, 0.101286507323456, 0.101286507323456),
    vec3<f32>(0.101286507323456, 0.797426985353087, 0.101286507323456),
    vec3<f32>(0.101286507323456, 0.101286507323456, 0.797426985353087),
);
const RULE7_WEIGHTS = array<f32, 7>(0.225, 0.132394152788506, 0.132394152788506, 0.132394152788506, 0.125939180544827, 0.125939180544827, 0.125939180544827);

// ∫_T ρ (w·∇)w N_local over element t.
fn element_term(t: u32, local: u32) -> vec2<f32> {
    let g0 = elem_geom[2u * t].xy;
    let g1 = elem_geom[2u * t].zw;
    let g2 = elem_geom[2u * t + 1u].xy;
    let area = elem_geom[2u * t + 1u].z;
    var wx: array<f32, 6>;
    var wy: array<f32, 6>;
    for (var a = 0u; a < 6u; a++) {
        let n = elem_nodes[6u * t + a];
        wx[a] = w[n];
        wy[a] = w[cv.n_nodes + n];
    }
    var points = RULE7_POINTS;
    var weights = RULE7_WEIGHTS;
    var s = vec2<f32>(0.0, 0.0);
    for (var q = 0u; q < 7u; q++) {
        let l = points[q];
        var values = array<f32, 6>(l.x * (2.0 * l.x - 1.0), l.y * (2.0 * l.y - 1.0), l.z * (2.0 * l.z - 1.0), 4.0 * l.x * l.y, 4.0 * l.y * l.z, 4.0 * l.z * l.x);
        var grads = array<vec2<f32>, 6>((4.0 * l.x - 1.0) * g0, (4.0 * l.y - 1.0) * g1, (4.0 * l.z - 1.0) * g2, 4.0 * (l.y * g0 + l.x * g1), 4.0 * (l.z * g1 + l.y * g2), 4.0 * (l.x * g2 + l.z * g0));
        var at = vec2<f32>(0.0, 0.0);
        var grad_x = vec2<f32>(0.0, 0.0);
        var grad_y = vec2<f32>(0.0, 0.0);
        for (var a = 0u; a < 6u; a++) {
            at += values[a] * vec2<f32>(wx[a], wy[a]);
            grad_x += wx[a] * grads[a];
            grad_y += wy[a] * grads[a];
        }
        let conv = vec2<f32>(dot(at, grad_x), dot(at, grad_y));
        s += (weights[q] * values[local]) * conv;
    }
    return (cv.density * area) * s;
}

@compute @workgroup_size(64)
fn convection_load(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let a = g.x + g.y * nw.x * 64u;
    if (a >= cv.n_nodes) {
        return;
    }
    var s = vec2<f32>(0.0, 0.0);
    for (var k = node_ptr[a]; k < node_ptr[a + 1u]; k++) {
        s += element_term(node_refs[k] / 8u, node_refs[k] % 8u);
    }
    load[a] = s.x;
    load[cv.n_nodes + a] = s.y;
}
