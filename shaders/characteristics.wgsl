// Characteristics: trace each point back over dt through the velocity (midpoint rule), locate
// the foot (index arithmetic on a structured rectangle, else through the mesh's bucket grid), and
// interpolate the P2 velocity there. A foot outside the mesh is moved to the nearest point of
// the mesh (on a rectangle by clamping, else searched over at most max_rings rings of grid
// cells), where the boundary values hold. BDF2 traces two feet (DESIGN.md §2).
// CPU twin: gpu::twins::trace_feet.

struct Trace {
    n_points: u32,
    n_nodes: u32,
    grid_nx: u32,
    grid_ny: u32,
    lo: vec2<f32>,
    cell: vec2<f32>,
    dt: f32,
    period: f32,
    bdf2: u32,
    max_rings: u32,
    // 1: the grid is the squares of a structured rectangle, triangles 2(j·nx + i) and + 1.
    structured: u32,
    // Scalars: a vec3 would be 16-byte aligned.
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> tr: Trace;
@group(0) @binding(1) var<storage, read> points: array<vec2<f32>>;
@group(0) @binding(2) var<storage, read> vertices: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read> tri_vertices: array<u32>;
@group(0) @binding(4) var<storage, read> tri_nodes: array<u32>;
@group(0) @binding(5) var<storage, read> cell_start: array<u32>;
@group(0) @binding(6) var<storage, read> cell_items: array<u32>;
@group(0) @binding(7) var<storage, read> u_now: array<f32>;
@group(0) @binding(8) var<storage, read> u_prev: array<f32>;
@group(0) @binding(9) var<storage, read_write> history: array<vec2<f32>>;

struct Loc {
    tri: u32,
    bary: vec3<f32>,
}

fn bary_of(t: u32, p: vec2<f32>) -> vec3<f32> {
    let a = vertices[tri_vertices[3u * t]];
    let b = vertices[tri_vertices[3u * t + 1u]];
    let c = vertices[tri_vertices[3u * t + 2u]];
    let det = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
    let l1 = ((p.x - a.x) * (c.y - a.y) - (c.x - a.x) * (p.y - a.y)) / det;
    let l2 = ((b.x - a.x) * (p.y - a.y) - (p.x - a.x) * (b.y - a.y)) / det;
    return vec3<f32>(1.0 - l1 - l2, l1, l2);
}

fn cell_x(x: f32) -> u32 {
    return min(u32(max(floor((x - tr.lo.x) / tr.cell.x), 0.0)), tr.grid_nx - 1u);
}

fn cell_y(y: f32) -> u32 {
    return min(u32(max(floor((y - tr.lo.y) / tr.cell.y), 0.0)), tr.grid_ny - 1u);
}

// Distance from p to triangle t (w) and the barycentric coordinates of the closest point (xyz).
fn closest(t: u32, p: vec2<f32>) -> vec4<f32> {
    let b = bary_of(t, p);
    if (b.x >= 0.0 && b.y >= 0.0 && b.z >= 0.0) {
        return vec4<f32>(b, 0.0);
    }
    var best = vec4<f32>(0.0, 0.0, 0.0, 3.0e38);
    for (var k = 0u; k < 3u; k = k + 1u) {
        let a = vertices[tri_vertices[3u * t + k]];
        let c = vertices[tri_vertices[3u * t + (k + 1u) % 3u]];
        let e = c - a;
        let s = clamp(dot(p - a, e) / dot(e, e), 0.0, 1.0);
        let d = length(p - (a + s * e));
        if (d < best.w) {
            var bb = vec3<f32>(0.0, 0.0, 0.0);
            bb[k] = 1.0 - s;
            bb[(k + 1u) % 3u] = s;
            best = vec4<f32>(bb, d);
        }
    }
    return best;
}

fn wrap(p: vec2<f32>) -> vec2<f32> {
    if (tr.period > 0.0) {
        return vec2<f32>(p.x - tr.period * floor(p.x / tr.period), p.y);
    }
    return p;
}

fn min3(b: vec3<f32>) -> f32 {
    return min(b.x, min(b.y, b.z));
}

// The square holding p clamped to the rectangle, and of its two triangles the one whose
// smallest barycentric coordinate is largest (the one holding it, up to round-off).
fn locate_structured(p: vec2<f32>) -> Loc {
    let q = clamp(p, tr.lo, tr.lo + tr.cell * vec2<f32>(f32(tr.grid_nx), f32(tr.grid_ny)));
    let t = 2u * (cell_y(q.y) * tr.grid_nx + cell_x(q.x));
    let b0 = bary_of(t, q);
    let b1 = bary_of(t + 1u, q);
    if (min3(b0) >= min3(b1)) {
        return Loc(t, b0);
    }
    return Loc(t + 1u, b1);
}

fn locate(p0: vec2<f32>) -> Loc {
    let p = wrap(p0);
    if (tr.structured != 0u) {
        return locate_structured(p);
    }
    let ci = cell_x(p.x);
    let cj = cell_y(p.y);
    let inside = p.x >= tr.lo.x && p.y >= tr.lo.y && (p.x - tr.lo.x) / tr.cell.x < f32(tr.grid_nx) && (p.y - tr.lo.y) / tr.cell.y < f32(tr.grid_ny);
    if (inside) {
        let c = cj * tr.grid_nx + ci;
        for (var k = cell_start[c]; k < cell_start[c + 1u]; k = k + 1u) {
            let t = cell_items[k];
            let b = bary_of(t, p);
            if (b.x >= -1e-6 && b.y >= -1e-6 && b.z >= -1e-6) {
                return Loc(t, b);
            }
        }
    }
    var best = vec4<f32>(0.0, 0.0, 0.0, 3.0e38);
    var best_t = 0u;
    let cmin = min(tr.cell.x, tr.cell.y);
    for (var ring = 0u; ring < tr.max_rings; ring = ring + 1u) {
        let i0 = select(0u, ci - ring, ci >= ring);
        let i1 = min(ci + ring, tr.grid_nx - 1u);
        let j0 = select(0u, cj - ring, cj >= ring);
        let j1 = min(cj + ring, tr.grid_ny - 1u);
        for (var j = j0; j <= j1; j = j + 1u) {
            for (var i = i0; i <= i1; i = i + 1u) {
                if (ring > 0u && i != i0 && i != i1 && j != j0 && j != j1) {
                    continue;
                }
                let c = j * tr.grid_nx + i;
                for (var k = cell_start[c]; k < cell_start[c + 1u]; k = k + 1u) {
                    let t = cell_items[k];
                    let q = closest(t, p);
                    if (q.w < best.w) {
                        best = q;
                        best_t = t;
                    }
                }
            }
        }
        if (best.w <= f32(ring) * cmin) {
            break;
        }
    }
    return Loc(best_t, best.xyz);
}

fn p2_weights(l: vec3<f32>) -> array<f32, 6> {
    return array<f32, 6>(l.x * (2.0 * l.x - 1.0), l.y * (2.0 * l.y - 1.0), l.z * (2.0 * l.z - 1.0), 4.0 * l.x * l.y, 4.0 * l.y * l.z, 4.0 * l.z * l.x);
}

// Two copies, one per field: WGSL functions cannot take storage arrays as arguments.
fn velocity_now(at: Loc) -> vec2<f32> {
    let w = p2_weights(at.bary);
    var u = vec2<f32>(0.0, 0.0);
    for (var k = 0u; k < 6u; k = k + 1u) {
        let a = tri_nodes[6u * at.tri + k];
        u = u + w[k] * vec2<f32>(u_now[a], u_now[tr.n_nodes + a]);
    }
    return u;
}

fn velocity_prev(at: Loc) -> vec2<f32> {
    let w = p2_weights(at.bary);
    var u = vec2<f32>(0.0, 0.0);
    for (var k = 0u; k < 6u; k = k + 1u) {
        let a = tri_nodes[6u * at.tri + k];
        u = u + w[k] * vec2<f32>(u_prev[a], u_prev[tr.n_nodes + a]);
    }
    return u;
}

fn blend(at: Loc, a: f32, b: f32) -> vec2<f32> {
    return a * velocity_now(at) + b * velocity_prev(at);
}

// Midpoint rule backwards over dt through a * u^n + b * u^(n-1).
fn trace_back(x: vec2<f32>, a: f32, b: f32) -> vec2<f32> {
    let u0 = blend(locate(x), a, b);
    let xm = x - 0.5 * tr.dt * u0;
    let um = blend(locate(xm), a, b);
    return x - tr.dt * um;
}

@compute @workgroup_size(64)
fn trace_feet(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let q = g.x + g.y * w.x * 64u;
    if (q >= tr.n_points) {
        return;
    }
    let x = points[q];
    if (tr.bdf2 != 0u) {
        let x1 = trace_back(x, 1.5, -0.5);
        let x2 = trace_back(x1, 0.5, 0.5);
        let a = velocity_now(locate(x1));
        let b = velocity_prev(locate(x2));
        history[q] = 0.5 * (4.0 * a - b);
    } else {
        history[q] = velocity_now(locate(trace_back(x, 1.0, 0.0)));
    }
}
