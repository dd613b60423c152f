// Broad phase of the contact projection (DESIGN.md §4): a uniform cell grid of the particles by
// counting sort (integer atomics only; each cell's list is then sorted, so the order does not
// depend on scheduling), and the candidate constraints of each particle: pairs with a larger
// index, walls (segments binned in the same grid; collinear segments give one constraint, the
// nearest) and fixed obstacles, for gaps below the margin 2Δt max|V̂| + safety·R_min. In an
// x-periodic channel the grid's columns wrap and pair offsets are the shortest periodic ones.
// Constraints are grouped by their first particle; each takes its multiplier from the previous
// step's constraint with the same key (warm start). Compiled after contact_common.wgsl
// (Params, FIRST_WALL_KEY, index). CPU twins: gpu::contact_twins.

// Second index of a constraint against a wall or obstacle: NO_PARTNER - sector of its normal.
const NO_PARTNER: u32 = 0xFFFFFFFFu;
const VMAX: u32 = 0u;
const MAX_WALLS: u32 = 8u;

@group(0) @binding(0) var<uniform> prm: Params;
// x, y, radius (0 once removed), 1 / mass
@group(0) @binding(1) var<storage, read> shape: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> cell_of: array<u32>;
@group(0) @binding(3) var<storage, read_write> cell_count: array<atomic<u32>>;
@group(0) @binding(4) var<storage, read_write> cell_fill: array<atomic<u32>>;
@group(0) @binding(5) var<storage, read> cell_start: array<u32>;
@group(0) @binding(6) var<storage, read_write> sorted: array<u32>;
// Wall segments (a.x, a.y, b.x, b.y), then obstacles (centre, radius, 0).
@group(0) @binding(7) var<storage, read> solids: array<vec4<f32>>;
// Per grid cell, the wall segments touching it: starts (n_cells + 1, absolute), then items.
@group(0) @binding(8) var<storage, read> wall_cells: array<u32>;
@group(0) @binding(9) var<storage, read> scalars: array<f32>;
@group(0) @binding(10) var<storage, read_write> owned_count: array<u32>;
@group(0) @binding(11) var<storage, read> owned_start: array<u32>;
@group(0) @binding(12) var<storage, read_write> pairs: array<vec2<u32>>;
// gap, normal (from the first particle towards the second, or into the domain), 0
@group(0) @binding(13) var<storage, read_write> geometry: array<vec4<f32>>;
@group(0) @binding(14) var<storage, read_write> lambda: array<f32>;
@group(0) @binding(15) var<storage, read> prev_start: array<u32>;
@group(0) @binding(16) var<storage, read> prev_pairs: array<vec2<u32>>;
@group(0) @binding(17) var<storage, read> prev_lambda: array<f32>;

fn n_cells() -> u32 {
    return prm.grid_nx * prm.grid_ny;
}

fn cell_at(p: vec2<f32>) -> u32 {
    let cx = min(u32(max(floor((p.x - prm.lo.x) / prm.cell), 0.0)), prm.grid_nx - 1u);
    let cy = min(u32(max(floor((p.y - prm.lo.y) / prm.cell), 0.0)), prm.grid_ny - 1u);
    return cy * prm.grid_nx + cx;
}

@compute @workgroup_size(64)
fn grid_clear(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let c = index(g, w);
    if (c < n_cells()) {
        atomicStore(&cell_count[c], 0u);
        atomicStore(&cell_fill[c], 0u);
    }
}

@compute @workgroup_size(64)
fn grid_count(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= prm.n_particles) {
        return;
    }
    let s = shape[i];
    if (s.z <= 0.0) {
        cell_of[i] = NO_PARTNER;
        return;
    }
    let c = cell_at(s.xy);
    cell_of[i] = c;
    atomicAdd(&cell_count[c], 1u);
}

@compute @workgroup_size(64)
fn grid_fill(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= prm.n_particles || cell_of[i] == NO_PARTNER) {
        return;
    }
    let c = cell_of[i];
    sorted[cell_start[c] + atomicAdd(&cell_fill[c], 1u)] = i;
}

@compute @workgroup_size(64)
fn grid_sort(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let c = index(g, w);
    if (c >= n_cells()) {
        return;
    }
    for (var a = cell_start[c] + 1u; a < cell_start[c + 1u]; a = a + 1u) {
        let v = sorted[a];
        var b = a;
        while (b > cell_start[c] && sorted[b - 1u] > v) {
            sorted[b] = sorted[b - 1u];
            b = b - 1u;
        }
        sorted[b] = v;
    }
}

fn margin() -> f32 {
    return 2.0 * prm.dt * scalars[VMAX] + prm.safety_rmin;
}

fn wall_key(n: vec2<f32>) -> u32 {
    // Sectors centred on the axes, so axis-aligned walls never sit on a sector boundary.
    return NO_PARTNER - (u32(floor(atan2(n.y, n.x) / 6.2831853 * 64.0 + 64.5)) % 64u);
}

// The previous step's multiplier of the constraint (i, key), or 0.
fn warm_start(i: u32, key: u32) -> f32 {
    let end = min(prev_start[i + 1u], arrayLength(&prev_lambda));
    for (var a = prev_start[i]; a < end; a = a + 1u) {
        if (prev_pairs[a].y == key) {
            return prev_lambda[a];
        }
    }
    return 0.0;
}

fn emit(slot: u32, i: u32, key: u32, gap: f32, n: vec2<f32>) {
    if (slot < prm.capacity) {
        pairs[slot] = vec2<u32>(i, key);
        geometry[slot] = vec4<f32>(gap, n, 0.0);
        lambda[slot] = warm_start(i, key);
    }
}

// The constraints of particle i (written from `base` when `write`); returns how many.
fn visit(i: u32, write: bool) -> u32 {
    let s = shape[i];
    if (s.z <= 0.0) {
        return 0u;
    }
    let m = margin();
    let k = i32(ceil((2.0 * prm.r_max + m) / prm.cell));
    let cx = i32(cell_of[i] % prm.grid_nx);
    let cy = i32(cell_of[i] / prm.grid_nx);
    let xs = column_span(cx, k, prm.grid_nx, prm.period);
    let y0 = max(cy - k, 0);
    let y1 = min(cy + k, i32(prm.grid_ny) - 1);
    var base = 0u;
    if (write) {
        base = owned_start[i];
    }
    var count = 0u;
    for (var y = y0; y <= y1; y = y + 1) {
        for (var dx = 0; dx < xs.y; dx = dx + 1) {
            let c = u32(y) * prm.grid_nx + column(xs.x + dx, prm.grid_nx);
            for (var a = cell_start[c]; a < cell_start[c + 1u]; a = a + 1u) {
                let j = sorted[a];
                if (j <= i) {
                    continue;
                }
                let q = shape[j];
                let d = vec2<f32>(periodic_dx(q.x - s.x, prm.period), q.y - s.y);
                let len = max(sqrt(d.x * d.x + d.y * d.y), 1e-30);
                let gap = len - s.z - q.z;
                if (gap < m) {
                    if (write) {
                        emit(base + count, i, j, gap, d / len);
                    }
                    count = count + 1u;
                }
            }
        }
    }
    var walls: array<vec3<f32>, MAX_WALLS>;
    var nw = 0u;
    for (var y = y0; y <= y1; y = y + 1) {
        for (var dx = 0; dx < xs.y; dx = dx + 1) {
            let c = u32(y) * prm.grid_nx + column(xs.x + dx, prm.grid_nx);
            for (var a = wall_cells[c]; a < wall_cells[c + 1u]; a = a + 1u) {
                let seg = solids[wall_cells[a]];
                let e = seg.zw - seg.xy;
                let t = clamp(dot(s.xy - seg.xy, e) / dot(e, e), 0.0, 1.0);
                let d = s.xy - (seg.xy + t * e);
                let dist = sqrt(d.x * d.x + d.y * d.y);
                if (dist - s.z >= m || dist < 1e-30) {
                    continue;
                }
                let n = d / dist;
                var merged = false;
                for (var b = 0u; b < nw; b = b + 1u) {
                    if (dot(walls[b].yz, n) > 0.999) {
                        if (dist - s.z < walls[b].x) {
                            walls[b] = vec3<f32>(dist - s.z, n);
                        }
                        merged = true;
                        break;
                    }
                }
                if (!merged && nw < MAX_WALLS) {
                    walls[nw] = vec3<f32>(dist - s.z, n);
                    nw = nw + 1u;
                }
            }
        }
    }
    for (var b = 0u; b < nw; b = b + 1u) {
        if (write) {
            emit(base + count, i, wall_key(walls[b].yz), walls[b].x, walls[b].yz);
        }
        count = count + 1u;
    }
    for (var o = 0u; o < prm.n_obstacles; o = o + 1u) {
        let ob = solids[prm.n_walls + o];
        let d = vec2<f32>(periodic_dx(s.x - ob.x, prm.period), s.y - ob.y);
        let dist = max(sqrt(d.x * d.x + d.y * d.y), 1e-30);
        let gap = dist - ob.z - s.z;
        if (gap < m) {
            if (write) {
                emit(base + count, i, wall_key(d / dist), gap, d / dist);
            }
            count = count + 1u;
        }
    }
    return count;
}

@compute @workgroup_size(64)
fn constraints_count(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i < prm.n_particles) {
        owned_count[i] = visit(i, false);
    }
}

@compute @workgroup_size(64)
fn constraints_fill(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i < prm.n_particles) {
        visit(i, true);
    }
}
