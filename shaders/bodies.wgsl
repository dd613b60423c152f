// The particle stages after the solve (DESIGN.md §4): rigid extraction (each particle's V̂ and
// ω as volume averages of u over the elements it covers, one workgroup per particle with a fixed
// tree, so no float atomics), the correction of u at the P2 nodes inside each particle to its
// projected rigid motion (one invocation per node, particles found through the contact grid),
// the move x += Δt V, θ += Δt ω with removal past the outlet, and the re-injection at the inlet
// of the particles that left (in slot order, as the CPU reference does). CPU twins:
// gpu::bodies_twins.

struct Bodies {
    n_particles: u32,
    n_nodes: u32,
    grid_nx: u32,
    grid_ny: u32,
    lo: vec2<f32>,
    cell: f32,
    dt: f32,
    // Particles whose centre passes this x are removed (3e38 without an outlet).
    outlet_x: f32,
    step: u32,
    r_max: f32,
    // Particles past the outlet come back at x = inlet_x + 1.05 R (-3e38: they are removed).
    inlet_x: f32,
    // x-period of a periodic channel (0 without one): positions wrap into [0, L).
    period: f32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> bp: Bodies;
// x, y, radius (0 once removed), 1 / mass
@group(0) @binding(1) var<storage, read_write> shape: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> cell_start: array<u32>;
@group(0) @binding(3) var<storage, read> sorted: array<u32>;
// Each particle's parts (an element it covers): the element, its moments ∫_T χ λ^β of degree 4
// (16 per part, moments_common.wgsl) and its corners relative to the particle's centre.
@group(0) @binding(4) var<storage, read> part_start: array<u32>;
@group(0) @binding(5) var<storage, read> part_elem: array<u32>;
@group(0) @binding(6) var<storage, read> part_moments: array<f32>;
@group(0) @binding(7) var<storage, read> part_corners: array<f32>;
@group(0) @binding(8) var<storage, read> tri_nodes: array<u32>;
@group(0) @binding(9) var<storage, read_write> u: array<f32>;
@group(0) @binding(10) var<storage, read_write> v_hat: array<vec2<f32>>;
@group(0) @binding(11) var<storage, read_write> omega: array<f32>;
@group(0) @binding(12) var<storage, read> v: array<vec2<f32>>;
@group(0) @binding(13) var<storage, read_write> theta: array<f32>;
@group(0) @binding(14) var<storage, read_write> removed: array<u32>;
@group(0) @binding(15) var<storage, read> nodes: array<vec2<f32>>;
// The slots that left through the outlet this step, in slot order (re-injection's work list).
@group(0) @binding(16) var<storage, read_write> exits: array<u32>;
// The projected velocities, written by the re-injection only (binding 12 is read-only).
@group(0) @binding(17) var<storage, read_write> v_out: array<vec2<f32>>;
// The contact stage's scalars: [0] is this step's max |V̂| (gpu::contact::cslot::VMAX).
@group(0) @binding(18) var<storage, read> contact_scalars: array<f32>;
// The shapes when the host last made its tables (gpu::fluid), and how far the particles have
// moved since: [0] holds the largest distance's f32 bits.
@group(0) @binding(19) var<storage, read> table_shape: array<vec4<f32>>;
@group(0) @binding(20) var<storage, read_write> drift: array<atomic<u32>>;

var<workgroup> sums: array<array<f32, 5>, 64>;

// V̂_i = ∫_B u / |B|, ω_i = ∫_B (x − x_i)^⊥·u / ∫_B |x − x_i|², each part's integrals from its
// moments: ∫χ N_a, ∫χ λ_k N_a, ∫χ λ_k λ_l (x − x_i = Σ_k λ_k r_k).
@compute @workgroup_size(64)
fn rigid_extract(@builtin(local_invocation_id) l: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = wg.x + wg.y * w.x;
    var acc = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
    if (i < bp.n_particles) {
        for (var q = part_start[i] + l.x; q < part_start[i + 1u]; q = q + 64u) {
            let mb = 16u * q;
            var m3: array<f32, 10>;
            for (var d = 0u; d < 4u; d++) {
                for (var k = 0u; k <= d; k++) {
                    let j = d - k;
                    m3[monomial(j, k)] = part_moments[mb + monomial(j, k)] + part_moments[mb + monomial(j + 1u, k)] + part_moments[mb + monomial(j, k + 1u)];
                }
            }
            var m2: array<f32, 6>;
            for (var d = 0u; d < 3u; d++) {
                for (var k = 0u; k <= d; k++) {
                    let j = d - k;
                    m2[monomial(j, k)] = m3[monomial(j, k)] + m3[monomial(j + 1u, k)] + m3[monomial(j, k + 1u)];
                }
            }
            let m0 = (m2[0] + m2[1] + m2[2]) + (m2[1] + m2[3] + m2[4]) + (m2[2] + m2[4] + m2[5]);
            var r: array<vec2<f32>, 3>;
            for (var k = 0u; k < 3u; k++) {
                r[k] = vec2<f32>(part_corners[6u * q + 2u * k], part_corners[6u * q + 2u * k + 1u]);
            }
            let t = part_elem[q];
            var uq = vec2<f32>(0.0, 0.0);
            var torque = 0.0;
            for (var a = 0u; a < 6u; a++) {
                let node = tri_nodes[6u * t + a];
                let ua = vec2<f32>(u[node], u[bp.n_nodes + node]);
                var na = 0.0;
                for (var p = 0u; p < 6u; p++) {
                    na = na + p2_quadratic(a, p) * m2[p];
                }
                uq = uq + na * ua;
                for (var k = 0u; k < 3u; k++) {
                    var nk = 0.0;
                    for (var p = 0u; p < 6u; p++) {
                        nk = nk + p2_quadratic(a, p) * m3[product(k, p)];
                    }
                    torque = torque + nk * (-r[k].y * ua.x + r[k].x * ua.y);
                }
            }
            var inertia = 0.0;
            for (var k = 0u; k < 3u; k++) {
                for (var m = 0u; m < 3u; m++) {
                    inertia = inertia + (r[k].x * r[m].x + r[k].y * r[m].y) * m2[product(k, m)];
                }
            }
            acc[0] = acc[0] + uq.x;
            acc[1] = acc[1] + uq.y;
            acc[2] = acc[2] + m0;
            acc[3] = acc[3] + torque;
            acc[4] = acc[4] + inertia;
        }
    }
    sums[l.x] = acc;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s = s >> 1u) {
        if (l.x < s) {
            for (var k = 0u; k < 5u; k = k + 1u) {
                sums[l.x][k] = sums[l.x][k] + sums[l.x + s][k];
            }
        }
        workgroupBarrier();
    }
    if (l.x == 0u && i < bp.n_particles && sums[0][2] > 0.0) {
        v_hat[i] = vec2<f32>(sums[0][0], sums[0][1]) / sums[0][2];
        omega[i] = sums[0][3] / sums[0][4];
    }
}

@compute @workgroup_size(64)
fn correct_velocity(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let a = index(g, w);
    if (a >= bp.n_nodes) {
        return;
    }
    let p = nodes[a];
    let k = i32(ceil(bp.r_max / bp.cell));
    let cx = i32(min(u32(max(floor((p.x - bp.lo.x) / bp.cell), 0.0)), bp.grid_nx - 1u));
    let cy = i32(min(u32(max(floor((p.y - bp.lo.y) / bp.cell), 0.0)), bp.grid_ny - 1u));
    let xs = column_span(cx, k, bp.grid_nx, bp.period);
    for (var y = max(cy - k, 0); y <= min(cy + k, i32(bp.grid_ny) - 1); y = y + 1) {
        for (var dx = 0; dx < xs.y; dx = dx + 1) {
            let c = u32(y) * bp.grid_nx + column(xs.x + dx, bp.grid_nx);
            for (var s = cell_start[c]; s < cell_start[c + 1u]; s = s + 1u) {
                let j = sorted[s];
                let b = shape[j];
                let d = vec2<f32>(periodic_dx(p.x - b.x, bp.period), p.y - b.y);
                if (b.z > 0.0 && d.x * d.x + d.y * d.y < b.z * b.z) {
                    u[a] = v[j].x - omega[j] * d.y;
                    u[bp.n_nodes + a] = v[j].y + omega[j] * d.x;
                }
            }
        }
    }
}

@compute @workgroup_size(64)
fn move_bodies(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= bp.n_particles || shape[i].z <= 0.0) {
        return;
    }
    var x = shape[i].xy + bp.dt * v[i];
    if (bp.period > 0.0) {
        x.x = x.x - bp.period * floor(x.x / bp.period);
    }
    theta[i] = theta[i] + bp.dt * omega[i];
    shape[i] = vec4<f32>(x, shape[i].zw);
    if (x.x > bp.outlet_x) {
        removed[i] = bp.step;
        // A negative radius marks it for reinject_bodies, which runs next.
        shape[i].z = select(0.0, -shape[i].z, bp.inlet_x > -1.0e38);
    }
}

const REINJECT_LANES: u32 = 256u;
var<workgroup> lane_exits: array<u32, 256>;
var<workgroup> n_exits: u32;

// Cells each way that hold every particle overlapping a disk re-injected at the inlet: they
// were binned before the move, which took them up to Δt max|V| (twice the a-priori maximum,
// as the contact margin allows) from their cells.
fn reinject_reach() -> i32 {
    return 2 + i32(ceil(2.0 * bp.dt * contact_scalars[0] / bp.cell));
}

fn reinject_is_free(i: u32, c: vec2<f32>, r: f32, upto: u32) -> bool {
    // Particles that stayed, through the contact grid, and those re-injected before this one.
    let cx = i32(min(u32(max(floor((c.x - bp.lo.x) / bp.cell), 0.0)), bp.grid_nx - 1u));
    let cy = i32(min(u32(max(floor((c.y - bp.lo.y) / bp.cell), 0.0)), bp.grid_ny - 1u));
    let k = reinject_reach();
    for (var y = max(cy - k, 0); y <= min(cy + k, i32(bp.grid_ny) - 1); y = y + 1) {
        for (var x = max(cx - k, 0); x <= min(cx + k, i32(bp.grid_nx) - 1); x = x + 1) {
            let cell = u32(y) * bp.grid_nx + u32(x);
            for (var s = cell_start[cell]; s < cell_start[cell + 1u]; s = s + 1u) {
                let b = shape[sorted[s]];
                let d = c - b.xy;
                if (sorted[s] != i && b.z > 0.0 && sqrt(d.x * d.x + d.y * d.y) <= r + b.z) {
                    return false;
                }
            }
        }
    }
    for (var e = 0u; e < upto; e = e + 1u) {
        let b = shape[exits[e]];
        let d = c - b.xy;
        if (b.z > 0.0 && sqrt(d.x * d.x + d.y * d.y) <= r + b.z) {
            return false;
        }
    }
    return true;
}

// One workgroup: the lanes list the marked slots of their chunks, a prefix sum puts the lists
// in slot order, and lane 0 re-injects them one after the other (few per step), each where it
// overlaps nothing, else removes it. No atomics, the same result for any lane timing.
@compute @workgroup_size(256)
fn reinject_bodies(@builtin(local_invocation_id) l: vec3<u32>) {
    let chunk = (bp.n_particles + REINJECT_LANES - 1u) / REINJECT_LANES;
    let begin = min(l.x * chunk, bp.n_particles);
    let end = min(begin + chunk, bp.n_particles);
    var count = 0u;
    for (var i = begin; i < end; i = i + 1u) {
        if (shape[i].z < 0.0) {
            count = count + 1u;
        }
    }
    lane_exits[l.x] = count;
    workgroupBarrier();
    if (l.x == 0u) {
        var total = 0u;
        for (var k = 0u; k < REINJECT_LANES; k = k + 1u) {
            let c = lane_exits[k];
            lane_exits[k] = total;
            total = total + c;
        }
        n_exits = total;
    }
    workgroupBarrier();
    var at = lane_exits[l.x];
    for (var i = begin; i < end; i = i + 1u) {
        if (shape[i].z < 0.0) {
            exits[at] = i;
            at = at + 1u;
        }
    }
    storageBarrier();
    workgroupBarrier();
    if (l.x != 0u) {
        return;
    }
    for (var e = 0u; e < n_exits; e = e + 1u) {
        let i = exits[e];
        let r = -shape[i].z;
        let c = vec2<f32>(bp.inlet_x + 1.05 * r, shape[i].y);
        if (reinject_is_free(i, c, r, e)) {
            shape[i] = vec4<f32>(c, r, shape[i].w);
            v_out[i] = vec2<f32>(0.0, 0.0);
            omega[i] = 0.0;
        } else {
            shape[i].z = 0.0;
        }
    }
}

// The largest move since the host's tables: the max of non-negative f32s is the max of their
// bits, so atomicMax gives one answer in any order. A radius that changed (removal,
// re-injection) counts as infinite.
@compute @workgroup_size(64)
fn table_drift(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= bp.n_particles) {
        return;
    }
    let now = shape[i];
    let then = table_shape[i];
    var d = 0x7f800000u;
    if (now.z == then.z) {
        let dx = periodic_dx(now.x - then.x, bp.period);
        let dy = now.y - then.y;
        d = bitcast<u32>(sqrt(dx * dx + dy * dy));
    }
    atomicMax(&drift[0], d);
}
