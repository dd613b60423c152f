// The particles' cover on the device in f64 (fem::cover, fem::moments): which elements the
// disks cover, and each covered element's parts (one per body) with their χ-weighted moments,
// in the layout penalized.wgsl reads. Candidate disks come through the contact's particle cell
// grid, never a loop over all particles.
// `cover_classify`: one invocation per element: inside one disk, cut by some, or fluid; how many
// parts. Two exclusive scans (scan.wgsl) number the covered elements and their parts.
// `cover_slots`: one invocation per element: its slot and its parts' start.
// `cover_moments`: one workgroup per element: on a cut element each finest leaf of the cover's
// subdivision (fem::cover, uniform here) gets χ = the clipped area fraction and the body of the
// largest share, as the host's last level does; each part's moments are then the sum over its
// leaves, in leaf order, of χ times the leaf's moments (exact: χ is constant on a leaf and the
// integrands are polynomials). `rigid_*`: the parts grouped by particle for rigid extraction.
// No atomics on floats; f64 throughout (no f64 trigonometry in
// WGSL: atan2 is a reduced series, the same in the twin). CPU twins: gpu::cover_twins.

struct Cover {
    n_elements: u32,
    n_particles: u32,
    grid_nx: u32,
    grid_ny: u32,
    lo: vec2<f32>,
    cell: f32,
    r_max: f32,
    n_leaves: u32,
    // Parts the buffers hold.
    capacity: u32,
    mean_form: u32,
    inertia: u32,
}

@group(0) @binding(0) var<uniform> cp: Cover;
// Per element its corners (x0, y0, x1, y1, x2, y2), area and size h.
@group(0) @binding(1) var<storage, read> corners: array<f64>;
@group(0) @binding(2) var<storage, read> areas: array<f64>;
@group(0) @binding(3) var<storage, read> element_size: array<f64>;
// Per particle: x, y, radius (0 once removed), 1 / mass; and its radius and density in f64.
@group(0) @binding(4) var<storage, read> shape: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> bodies: array<f64>;
@group(0) @binding(6) var<storage, read> cell_start: array<u32>;
@group(0) @binding(7) var<storage, read> sorted: array<u32>;
// Per finest leaf: its corners' barycentric coordinates (9), then its moments ∫_leaf λ^β / |T|.
@group(0) @binding(8) var<storage, read> leaves: array<f64>;
// period (0 without), ρ, BDF mass factor c/Δt, μ, Δt, ε, leaf area / element area
@group(0) @binding(9) var<storage, read> physics: array<f64>;
@group(0) @binding(10) var<storage, read_write> element_parts: array<u32>;
@group(0) @binding(11) var<storage, read_write> element_inside: array<u32>;
@group(0) @binding(12) var<storage, read_write> element_covered: array<u32>;
@group(0) @binding(13) var<storage, read> slot_offset: array<u32>;
@group(0) @binding(14) var<storage, read> part_offset: array<u32>;
@group(0) @binding(15) var<storage, read_write> slot_of: array<u32>;
@group(0) @binding(16) var<storage, read_write> slot_elements: array<u32>;
@group(0) @binding(17) var<storage, read_write> part_start: array<u32>;
// Per part: 15 moments, mass, excess, eta (penalized.wgsl's PART); and its body.
@group(0) @binding(18) var<storage, read_write> parts: array<f64>;
@group(0) @binding(19) var<storage, read_write> part_body: array<u32>;
@group(0) @binding(20) var<storage, read_write> gradients: array<f64>;
@group(0) @binding(21) var<storage, read_write> slot_density: array<f64>;
// 1: an element had more candidate disks than MAX_CANDIDATES; 2: more parts than capacity.
@group(0) @binding(22) var<storage, read_write> overflow: atomic<u32>;
// Each part's element; rigid extraction's lists (bodies.wgsl): per particle its parts in
// increasing order (a counting sort with integer atomics, then each list sorted), and per entry
// the element, the moments and the corners relative to the particle's centre in f32.
@group(0) @binding(23) var<storage, read_write> part_element: array<u32>;
@group(0) @binding(24) var<storage, read_write> rigid_count: array<atomic<u32>>;
@group(0) @binding(25) var<storage, read_write> rigid_fill: array<atomic<u32>>;
@group(0) @binding(26) var<storage, read> rigid_start: array<u32>;
@group(0) @binding(27) var<storage, read_write> rigid_list: array<u32>;
@group(0) @binding(28) var<storage, read_write> rigid_elem: array<u32>;
@group(0) @binding(29) var<storage, read_write> rigid_moments: array<f32>;
@group(0) @binding(30) var<storage, read_write> rigid_corners: array<f32>;
// Per slot: 1 where a particle holds some of the element (χ above HELD_CHI on a leaf), 0 where
// the disks that cut it only graze it (χ of rounding size, fem::cover::HELD_CHI).
@group(0) @binding(31) var<storage, read_write> slot_particle: array<u32>;

const NONE: u32 = 0xffffffffu;
const MAX_CANDIDATES: u32 = 8u;
const MAX_LEAVES: u32 = 256u;
const PART: u32 = 18u;
const HELD_CHI: f64 = f64(1e-12);
const OUTSIDE: u32 = 0u;
const INSIDE: u32 = 1u;
const CUT: u32 = 2u;
const PI: f64 = 3.141592653589793lf;

struct Candidate {
    c: vec2<f64>,
    r: f64,
    body: u32,
    side: u32,
}

fn element_corners(t: u32) -> array<vec2<f64>, 3> {
    return array<vec2<f64>, 3>(vec2<f64>(corners[6u * t], corners[6u * t + 1u]), vec2<f64>(corners[6u * t + 2u], corners[6u * t + 3u]), vec2<f64>(corners[6u * t + 4u], corners[6u * t + 5u]));
}

fn cross2(a: vec2<f64>, b: vec2<f64>) -> f64 {
    return a.x * b.y - a.y * b.x;
}

// atan(a) for 0 ≤ a ≤ 1: two half-angle steps to a ≤ tan(π/16), then 22 terms of the series.
fn atan_unit(a0: f64) -> f64 {
    var a = a0;
    for (var h = 0u; h < 2u; h++) {
        a = a / (f64(1.0) + sqrt(f64(1.0) + a * a));
    }
    let x2 = a * a;
    var p = f64(0.0);
    for (var n = 21; n >= 0; n--) {
        var c = f64(1.0) / f64(2 * n + 1);
        if (n % 2 == 1) {
            c = -c;
        }
        p = c + x2 * p;
    }
    return f64(4.0) * (a * p);
}

fn atan_f64(z: f64) -> f64 {
    let a = abs(z);
    var r: f64;
    if (a > f64(1.0)) {
        r = f64(0.5) * PI - atan_unit(f64(1.0) / a);
    } else {
        r = atan_unit(a);
    }
    if (z < f64(0.0)) {
        return -r;
    }
    return r;
}

fn atan2_f64(y: f64, x: f64) -> f64 {
    if (x > f64(0.0)) {
        return atan_f64(y / x);
    }
    if (x < f64(0.0)) {
        if (y >= f64(0.0)) {
            return atan_f64(y / x) + PI;
        }
        return atan_f64(y / x) - PI;
    }
    if (y > f64(0.0)) {
        return f64(0.5) * PI;
    }
    if (y < f64(0.0)) {
        return -(f64(0.5) * PI);
    }
    return f64(0.0);
}

// Signed area of (triangle with apex at the disk centre, a, b) ∩ disk, centre at the origin.
fn wedge_area(a: vec2<f64>, b: vec2<f64>, r: f64) -> f64 {
    let d = b - a;
    let qa = d.x * d.x + d.y * d.y;
    let qb = f64(2.0) * (a.x * d.x + a.y * d.y);
    let qc = a.x * a.x + a.y * a.y - r * r;
    var ts = array<f64, 4>(f64(0.0), f64(0.0), f64(0.0), f64(0.0));
    var n = 1u;
    let disc = qb * qb - f64(4.0) * qa * qc;
    if (qa > f64(0.0) && disc > f64(0.0)) {
        let s = sqrt(disc);
        var roots = array<f64, 2>((-qb - s) / (f64(2.0) * qa), (-qb + s) / (f64(2.0) * qa));
        for (var k = 0u; k < 2u; k++) {
            if (roots[k] > f64(0.0) && roots[k] < f64(1.0)) {
                ts[n] = roots[k];
                n = n + 1u;
            }
        }
    }
    ts[n] = f64(1.0);
    var area = f64(0.0);
    for (var k = 0u; k < n; k++) {
        let p = a + ts[k] * d;
        let q = a + ts[k + 1u] * d;
        let m = a + (f64(0.5) * (ts[k] + ts[k + 1u])) * d;
        if (m.x * m.x + m.y * m.y <= r * r) {
            area = area + f64(0.5) * cross2(p, q);
        } else {
            let angle = atan2_f64(cross2(p, q), p.x * q.x + p.y * q.y);
            area = area + f64(0.5) * r * r * angle;
        }
    }
    return area;
}

fn disk_triangle_area(c: vec2<f64>, r: f64, v: array<vec2<f64>, 3>) -> f64 {
    let r0 = v[0] - c;
    let r1 = v[1] - c;
    let r2 = v[2] - c;
    return abs(wedge_area(r0, r1, r) + wedge_area(r1, r2, r) + wedge_area(r2, r0, r));
}

fn distance_to_triangle(p: vec2<f64>, corners3: array<vec2<f64>, 3>) -> f64 {
    var v = corners3;
    let det = (v[1].x - v[0].x) * (v[2].y - v[0].y) - (v[2].x - v[0].x) * (v[1].y - v[0].y);
    let l1 = ((p.x - v[0].x) * (v[2].y - v[0].y) - (v[2].x - v[0].x) * (p.y - v[0].y)) / det;
    let l2 = ((v[1].x - v[0].x) * (p.y - v[0].y) - (p.x - v[0].x) * (v[1].y - v[0].y)) / det;
    let l0 = f64(1.0) - l1 - l2;
    if (l0 >= f64(0.0) && l1 >= f64(0.0) && l2 >= f64(0.0)) {
        return f64(0.0);
    }
    // Larger than any distance on a mesh (the host folds from infinity).
    var best = f64(1.0e300);
    for (var k = 0u; k < 3u; k++) {
        let a = v[k];
        let c = v[(k + 1u) % 3u];
        let e = c - a;
        let s = clamp(((p.x - a.x) * e.x + (p.y - a.y) * e.y) / (e.x * e.x + e.y * e.y), f64(0.0), f64(1.0));
        let dx = p.x - a.x - s * e.x;
        let dy = p.y - a.y - s * e.y;
        best = min(best, sqrt(dx * dx + dy * dy));
    }
    return best;
}

fn classify_disk(c: vec2<f64>, r: f64, corners3: array<vec2<f64>, 3>) -> u32 {
    var v = corners3;
    var inside = 0u;
    for (var k = 0u; k < 3u; k++) {
        let dx = v[k].x - c.x;
        let dy = v[k].y - c.y;
        if (dx * dx + dy * dy <= r * r) {
            inside = inside + 1u;
        }
    }
    if (inside == 3u) {
        return INSIDE;
    }
    if (inside > 0u || distance_to_triangle(c, corners3) < r) {
        return CUT;
    }
    return OUTSIDE;
}

// The disks that touch the triangle (inside or cut), in increasing body order: through the
// grid cells within r_max of its bounding box, at the periodic image nearest its first corner.
fn gather(v: array<vec2<f64>, 3>, out: ptr<function, array<Candidate, 8>>) -> u32 {
    let period = physics[0];
    let slack = cp.r_max * 1.001 + 1.0e-6;
    let x0 = f32(min(min(v[0].x, v[1].x), v[2].x)) - slack;
    let x1 = f32(max(max(v[0].x, v[1].x), v[2].x)) + slack;
    let y0 = f32(min(min(v[0].y, v[1].y), v[2].y)) - slack;
    let y1 = f32(max(max(v[0].y, v[1].y), v[2].y)) + slack;
    var cx0 = i32(floor((x0 - cp.lo.x) / cp.cell));
    var cx1 = i32(floor((x1 - cp.lo.x) / cp.cell));
    let cy0 = clamp(i32(floor((y0 - cp.lo.y) / cp.cell)), 0, i32(cp.grid_ny) - 1);
    let cy1 = clamp(i32(floor((y1 - cp.lo.y) / cp.cell)), 0, i32(cp.grid_ny) - 1);
    if (period > f64(0.0)) {
        if (cx1 - cx0 + 1 >= i32(cp.grid_nx)) {
            cx0 = 0;
            cx1 = i32(cp.grid_nx) - 1;
        }
    } else {
        cx0 = clamp(cx0, 0, i32(cp.grid_nx) - 1);
        cx1 = clamp(cx1, 0, i32(cp.grid_nx) - 1);
    }
    var n = 0u;
    for (var y = cy0; y <= cy1; y++) {
        for (var x = cx0; x <= cx1; x++) {
            let cell = u32(y) * cp.grid_nx + u32(((x % i32(cp.grid_nx)) + i32(cp.grid_nx)) % i32(cp.grid_nx));
            for (var q = cell_start[cell]; q < cell_start[cell + 1u]; q++) {
                let p = sorted[q];
                let s = shape[p];
                if (s.z <= 0.0) {
                    continue;
                }
                var c = vec2<f64>(f64(s.x), f64(s.y));
                if (period > f64(0.0)) {
                    let dx = c.x - v[0].x;
                    if (dx > f64(0.5) * period) {
                        c.x = c.x + (-period);
                    } else if (dx < -(f64(0.5) * period)) {
                        c.x = c.x + period;
                    }
                }
                let r = bodies[2u * p];
                let side = classify_disk(c, r, v);
                if (side == OUTSIDE) {
                    continue;
                }
                if (n == MAX_CANDIDATES) {
                    atomicOr(&overflow, 1u);
                    continue;
                }
                // Insertion in increasing body order.
                var k = n;
                while (k > 0u && (*out)[k - 1u].body > p) {
                    (*out)[k] = (*out)[k - 1u];
                    k = k - 1u;
                }
                (*out)[k] = Candidate(c, r, p, side);
                n = n + 1u;
            }
        }
    }
    return n;
}

@compute @workgroup_size(64)
fn cover_classify(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let t = index(g, w);
    if (t >= cp.n_elements) {
        return;
    }
    var cand: array<Candidate, 8>;
    let n = gather(element_corners(t), &cand);
    var inside = NONE;
    var cut = 0u;
    for (var k = 0u; k < n; k++) {
        if (cand[k].side == INSIDE) {
            inside = cand[k].body;
        } else {
            cut = cut + 1u;
        }
    }
    if (inside != NONE) {
        element_parts[t] = 1u;
    } else {
        element_parts[t] = cut;
    }
    element_inside[t] = inside;
    element_covered[t] = u32(inside != NONE || cut > 0u);
}

@compute @workgroup_size(64)
fn cover_slots(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let t = index(g, w);
    if (t >= cp.n_elements) {
        return;
    }
    if (t == 0u) {
        part_start[slot_offset[cp.n_elements]] = part_offset[cp.n_elements];
        if (part_offset[cp.n_elements] > cp.capacity) {
            atomicOr(&overflow, 2u);
        }
    }
    if (element_covered[t] == 0u) {
        slot_of[t] = NONE;
        return;
    }
    let s = slot_offset[t];
    slot_of[t] = s;
    slot_elements[s] = t;
    part_start[s] = part_offset[t];
}

// A part's mass, excess and eta (cpu::penalized): (ρ_b − ρ) c/Δt, and the rigidity penalty
// max(μ, ρ_b h²/Δt) / ε on every point, or on the mean of D(u) on a cut element of the mean form.
fn write_coefficients(at: u32, element: u32, body: u32, h: f64, cut: bool) {
    let density = bodies[2u * body + 1u];
    var step = f64(0.0);
    if (cp.inertia != 0u) {
        step = density * h * h / physics[4];
    }
    let eta = max(physics[3], step) / physics[5];
    parts[PART * at + 15u] = (density - physics[1]) * physics[2];
    part_element[at] = element;
    if (cut && cp.mean_form != 0u) {
        parts[PART * at + 16u] = f64(0.0);
        parts[PART * at + 17u] = eta;
    } else {
        parts[PART * at + 16u] = eta;
        parts[PART * at + 17u] = f64(0.0);
    }
    part_body[at] = body;
}

var<workgroup> state: u32;
var<workgroup> leaf_chi: array<f64, 256>;
var<workgroup> leaf_label: array<u32, 256>;

@compute @workgroup_size(64)
fn cover_moments(@builtin(local_invocation_index) l: u32, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let t = wg.x + wg.y * nw.x;
    if (l == 0u) {
        state = 0u;
        if (t < cp.n_elements && slot_of[t] != NONE) {
            state = select(CUT, INSIDE, element_inside[t] != NONE);
        }
    }
    let kind = workgroupUniformLoad(&state);
    if (kind == 0u) {
        return;
    }
    let v = element_corners(t);
    let slot = slot_of[t];
    let base = part_offset[t];
    let area = areas[t];
    let h = element_size[t];
    if (l == 0u) {
        let det = (v[1].x - v[0].x) * (v[2].y - v[0].y) - (v[2].x - v[0].x) * (v[1].y - v[0].y);
        gradients[6u * slot] = (v[1].y - v[2].y) / det;
        gradients[6u * slot + 1u] = (v[2].x - v[1].x) / det;
        gradients[6u * slot + 2u] = (v[2].y - v[0].y) / det;
        gradients[6u * slot + 3u] = (v[0].x - v[2].x) / det;
        gradients[6u * slot + 4u] = (v[0].y - v[1].y) / det;
        gradients[6u * slot + 5u] = (v[1].x - v[0].x) / det;
    }
    if (kind == INSIDE) {
        if (l == 0u && base < cp.capacity) {
            let body = element_inside[t];
            // ∫_T λ^β = 2|T| i! j! k! / 6! (fem::moments::whole_element).
            var fact = array<f64, 5>(f64(1.0), f64(1.0), f64(2.0), f64(6.0), f64(24.0));
            for (var s = 0u; s <= 4u; s++) {
                for (var k = 0u; k <= s; k++) {
                    parts[PART * base + s * (s + 1u) / 2u + k] = f64(2.0) * area * fact[4u - s] * fact[s - k] * fact[k] / f64(720.0);
                }
            }
            write_coefficients(base, t, body, h, false);
            slot_density[slot] = bodies[2u * body + 1u];
        }
        if (l == 0u) {
            slot_particle[slot] = 1u;
        }
        return;
    }
    var cand: array<Candidate, 8>;
    let n = gather(v, &cand);
    var cut: array<u32, 8>;
    var k_cut = 0u;
    for (var k = 0u; k < n; k++) {
        if (cand[k].side == CUT) {
            cut[k_cut] = k;
            k_cut = k_cut + 1u;
        }
    }
    let leaf_area = area * physics[6];
    for (var leaf = l; leaf < min(cp.n_leaves, MAX_LEAVES); leaf += 64u) {
        var lv: array<vec2<f64>, 3>;
        for (var c = 0u; c < 3u; c++) {
            let b0 = leaves[24u * leaf + 3u * c];
            let b1 = leaves[24u * leaf + 3u * c + 1u];
            let b2 = leaves[24u * leaf + 3u * c + 2u];
            lv[c] = vec2<f64>(b0 * v[0].x + b1 * v[1].x + b2 * v[2].x, b0 * v[0].y + b1 * v[1].y + b2 * v[2].y);
        }
        var inside = NONE;
        var sides: array<u32, 8>;
        var any_cut = false;
        for (var j = 0u; j < k_cut; j++) {
            let d = cand[cut[j]];
            sides[j] = classify_disk(d.c, d.r, lv);
            if (sides[j] == INSIDE) {
                inside = j;
            } else if (sides[j] == CUT) {
                any_cut = true;
            }
        }
        var chi = f64(0.0);
        var label = NONE;
        if (inside != NONE) {
            chi = f64(1.0);
            label = inside;
        } else if (any_cut) {
            var best = f64(0.0);
            var best_j = NONE;
            for (var j = 0u; j < k_cut; j++) {
                if (sides[j] != CUT) {
                    continue;
                }
                if (best_j == NONE) {
                    best_j = j;
                }
                let d = cand[cut[j]];
                let f = min(disk_triangle_area(d.c, d.r, lv) / leaf_area, f64(1.0));
                chi = chi + f;
                if (f > best) {
                    best = f;
                    best_j = j;
                }
            }
            chi = min(chi, f64(1.0));
            label = best_j;
        }
        leaf_chi[leaf] = chi;
        leaf_label[leaf] = label;
    }
    workgroupBarrier();
    for (var e = l; e < 15u * k_cut; e += 64u) {
        let p = e / 15u;
        let beta = e % 15u;
        var sum = f64(0.0);
        for (var leaf = 0u; leaf < min(cp.n_leaves, MAX_LEAVES); leaf++) {
            if (leaf_label[leaf] == p) {
                sum = sum + leaf_chi[leaf] * leaves[24u * leaf + 9u + beta];
            }
        }
        if (base + p < cp.capacity) {
            parts[PART * (base + p) + beta] = sum * area;
        }
    }
    for (var p = l; p < k_cut; p += 64u) {
        if (base + p < cp.capacity) {
            write_coefficients(base + p, t, cand[cut[p]].body, h, true);
        }
    }
    if (l == 0u) {
        slot_density[slot] = f64(0.0);
        var held = 0u;
        for (var leaf = 0u; leaf < min(cp.n_leaves, MAX_LEAVES); leaf++) {
            held = held | u32(leaf_chi[leaf] > HELD_CHI);
        }
        slot_particle[slot] = held;
    }
}

fn total_parts() -> u32 {
    return min(part_offset[cp.n_elements], cp.capacity);
}

@compute @workgroup_size(64)
fn rigid_clear(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i < cp.n_particles) {
        atomicStore(&rigid_count[i], 0u);
        atomicStore(&rigid_fill[i], 0u);
    }
}

@compute @workgroup_size(64)
fn rigid_count_parts(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let p = index(g, w);
    if (p < total_parts()) {
        atomicAdd(&rigid_count[part_body[p]], 1u);
    }
}

@compute @workgroup_size(64)
fn rigid_fill_parts(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let p = index(g, w);
    if (p < total_parts()) {
        let b = part_body[p];
        rigid_list[rigid_start[b] + atomicAdd(&rigid_fill[b], 1u)] = p;
    }
}

// Each particle's list in increasing part order (the element order): the same sums on every run.
@compute @workgroup_size(64)
fn rigid_sort(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= cp.n_particles) {
        return;
    }
    for (var a = rigid_start[i] + 1u; a < rigid_start[i + 1u]; a++) {
        let x = rigid_list[a];
        var b = a;
        while (b > rigid_start[i] && rigid_list[b - 1u] > x) {
            rigid_list[b] = rigid_list[b - 1u];
            b = b - 1u;
        }
        rigid_list[b] = x;
    }
}

@compute @workgroup_size(64)
fn rigid_gather(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let q = index(g, w);
    if (q >= total_parts()) {
        return;
    }
    let p = rigid_list[q];
    let t = part_element[p];
    rigid_elem[q] = t;
    for (var beta = 0u; beta < 15u; beta++) {
        rigid_moments[16u * q + beta] = f32(parts[PART * p + beta]);
    }
    rigid_moments[16u * q + 15u] = 0.0;
    let s = shape[part_body[p]];
    let c = vec2<f64>(f64(s.x), f64(s.y));
    let period = physics[0];
    let v = element_corners(t);
    for (var k = 0u; k < 3u; k++) {
        var dx = v[k].x - c.x;
        if (period > f64(0.0)) {
            dx = dx - period * floor(dx / period + f64(0.5));
        }
        rigid_corners[6u * q + 2u * k] = f32(dx);
        rigid_corners[6u * q + 2u * k + 1u] = f32(v[k].y - c.y);
    }
}
