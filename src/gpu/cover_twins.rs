//! CPU twins of shaders/cover.wgsl, same names and the same order of operations in f64.

use super::contact_twins::exclusive_scan;
use super::cover::CoverParams;

pub const NONE: u32 = u32::MAX;
const MAX_CANDIDATES: usize = 8;
const MAX_LEAVES: usize = 256;
const PART: usize = 18;
const OUTSIDE: u32 = 0;
const INSIDE: u32 = 1;
const CUT: u32 = 2;
const PI: f64 = std::f64::consts::PI;

/// What the cover kernels read.
pub struct CoverInputs<'a> {
    pub params: CoverParams,
    pub corners: &'a [f64],
    pub areas: &'a [f64],
    pub element_size: &'a [f64],
    pub shape: &'a [[f32; 4]],
    /// Per particle its radius and density.
    pub bodies: &'a [f64],
    pub cell_start: &'a [u32],
    pub sorted: &'a [u32],
    pub leaves: &'a [f64],
    pub physics: &'a [f64],
}

/// What they write.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CoverOutputs {
    pub element_parts: Vec<u32>,
    pub element_inside: Vec<u32>,
    pub element_covered: Vec<u32>,
    pub slot_offset: Vec<u32>,
    pub part_offset: Vec<u32>,
    pub slot_of: Vec<u32>,
    pub slot_elements: Vec<u32>,
    pub part_start: Vec<u32>,
    pub parts: Vec<f64>,
    pub part_body: Vec<u32>,
    pub gradients: Vec<f64>,
    pub slot_density: Vec<f64>,
    /// Per slot: 1 where some leaf's χ is above HELD_CHI (a particle holds part of the element).
    pub slot_particle: Vec<u32>,
    pub overflow: u32,
    pub part_element: Vec<u32>,
    /// Rigid extraction's lists: per particle its parts' start, the parts in increasing order,
    /// and per entry the element, the moments (16) and the corners relative to the centre.
    pub rigid_start: Vec<u32>,
    pub rigid_list: Vec<u32>,
    pub rigid_elem: Vec<u32>,
    pub rigid_moments: Vec<f32>,
    pub rigid_corners: Vec<f32>,
}

#[derive(Clone, Copy, Default)]
struct Candidate {
    c: [f64; 2],
    r: f64,
    body: u32,
    side: u32,
}

type Tri = [[f64; 2]; 3];

fn element_corners(inp: &CoverInputs, t: usize) -> Tri {
    let c = &inp.corners[6 * t..6 * t + 6];
    [[c[0], c[1]], [c[2], c[3]], [c[4], c[5]]]
}

fn cross2(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn atan_unit(a0: f64) -> f64 {
    let mut a = a0;
    for _ in 0..2 {
        a = a / (1.0 + (1.0 + a * a).sqrt());
    }
    let x2 = a * a;
    let mut p = 0.0;
    for n in (0..=21i32).rev() {
        let mut c = 1.0 / (2 * n + 1) as f64;
        if n % 2 == 1 {
            c = -c;
        }
        p = c + x2 * p;
    }
    4.0 * (a * p)
}

fn atan_f64(z: f64) -> f64 {
    let a = z.abs();
    let r = if a > 1.0 { 0.5 * PI - atan_unit(1.0 / a) } else { atan_unit(a) };
    if z < 0.0 {
        -r
    } else {
        r
    }
}

/// atan2 as the kernel computes it (WGSL has no f64 trigonometry).
pub fn atan2_f64(y: f64, x: f64) -> f64 {
    if x > 0.0 {
        return atan_f64(y / x);
    }
    if x < 0.0 {
        return if y >= 0.0 { atan_f64(y / x) + PI } else { atan_f64(y / x) - PI };
    }
    if y > 0.0 {
        0.5 * PI
    } else if y < 0.0 {
        -(0.5 * PI)
    } else {
        0.0
    }
}

fn wedge_area(a: [f64; 2], b: [f64; 2], r: f64) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let qa = d[0] * d[0] + d[1] * d[1];
    let qb = 2.0 * (a[0] * d[0] + a[1] * d[1]);
    let qc = a[0] * a[0] + a[1] * a[1] - r * r;
    let mut ts = [0.0f64; 4];
    let mut n = 1;
    let disc = qb * qb - 4.0 * qa * qc;
    if qa > 0.0 && disc > 0.0 {
        let s = disc.sqrt();
        for root in [(-qb - s) / (2.0 * qa), (-qb + s) / (2.0 * qa)] {
            if root > 0.0 && root < 1.0 {
                ts[n] = root;
                n += 1;
            }
        }
    }
    ts[n] = 1.0;
    let at = |t: f64| [a[0] + t * d[0], a[1] + t * d[1]];
    let mut area = 0.0;
    for k in 0..n {
        let (p, q) = (at(ts[k]), at(ts[k + 1]));
        let m = at(0.5 * (ts[k] + ts[k + 1]));
        if m[0] * m[0] + m[1] * m[1] <= r * r {
            area += 0.5 * cross2(p, q);
        } else {
            let angle = atan2_f64(cross2(p, q), p[0] * q[0] + p[1] * q[1]);
            area += 0.5 * r * r * angle;
        }
    }
    area
}

fn disk_triangle_area(c: [f64; 2], r: f64, v: &Tri) -> f64 {
    let rel = v.map(|p| [p[0] - c[0], p[1] - c[1]]);
    (wedge_area(rel[0], rel[1], r) + wedge_area(rel[1], rel[2], r) + wedge_area(rel[2], rel[0], r)).abs()
}

fn distance_to_triangle(p: [f64; 2], v: &Tri) -> f64 {
    let det = (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[2][0] - v[0][0]) * (v[1][1] - v[0][1]);
    let l1 = ((p[0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[2][0] - v[0][0]) * (p[1] - v[0][1])) / det;
    let l2 = ((v[1][0] - v[0][0]) * (p[1] - v[0][1]) - (p[0] - v[0][0]) * (v[1][1] - v[0][1])) / det;
    let l0 = 1.0 - l1 - l2;
    if l0 >= 0.0 && l1 >= 0.0 && l2 >= 0.0 {
        return 0.0;
    }
    let mut best = 1.0e300f64;
    for k in 0..3 {
        let (a, c) = (v[k], v[(k + 1) % 3]);
        let e = [c[0] - a[0], c[1] - a[1]];
        let s = (((p[0] - a[0]) * e[0] + (p[1] - a[1]) * e[1]) / (e[0] * e[0] + e[1] * e[1])).clamp(0.0, 1.0);
        let (dx, dy) = (p[0] - a[0] - s * e[0], p[1] - a[1] - s * e[1]);
        best = best.min((dx * dx + dy * dy).sqrt());
    }
    best
}

fn classify_disk(c: [f64; 2], r: f64, v: &Tri) -> u32 {
    let inside = v.iter().filter(|p| (p[0] - c[0]) * (p[0] - c[0]) + (p[1] - c[1]) * (p[1] - c[1]) <= r * r).count();
    if inside == 3 {
        INSIDE
    } else if inside > 0 || distance_to_triangle(c, v) < r {
        CUT
    } else {
        OUTSIDE
    }
}

fn gather(inp: &CoverInputs, v: &Tri, overflow: &mut u32) -> Vec<Candidate> {
    let cp = &inp.params;
    let period = inp.physics[0];
    let slack = cp.r_max * 1.001 + 1.0e-6;
    let x0 = v[0][0].min(v[1][0]).min(v[2][0]) as f32 - slack;
    let x1 = v[0][0].max(v[1][0]).max(v[2][0]) as f32 + slack;
    let y0 = v[0][1].min(v[1][1]).min(v[2][1]) as f32 - slack;
    let y1 = v[0][1].max(v[1][1]).max(v[2][1]) as f32 + slack;
    let (nx, ny) = (cp.grid_nx as i32, cp.grid_ny as i32);
    let (mut cx0, mut cx1) = (((x0 - cp.lo[0]) / cp.cell).floor() as i32, ((x1 - cp.lo[0]) / cp.cell).floor() as i32);
    let cy0 = (((y0 - cp.lo[1]) / cp.cell).floor() as i32).clamp(0, ny - 1);
    let cy1 = (((y1 - cp.lo[1]) / cp.cell).floor() as i32).clamp(0, ny - 1);
    if period > 0.0 {
        if cx1 - cx0 + 1 >= nx {
            (cx0, cx1) = (0, nx - 1);
        }
    } else {
        (cx0, cx1) = (cx0.clamp(0, nx - 1), cx1.clamp(0, nx - 1));
    }
    let mut out: Vec<Candidate> = Vec::new();
    for y in cy0..=cy1 {
        for x in cx0..=cx1 {
            let cell = y as usize * nx as usize + ((x % nx + nx) % nx) as usize;
            for q in inp.cell_start[cell]..inp.cell_start[cell + 1] {
                let p = inp.sorted[q as usize];
                let s = inp.shape[p as usize];
                if s[2] <= 0.0 {
                    continue;
                }
                let mut c = [s[0] as f64, s[1] as f64];
                if period > 0.0 {
                    let dx = c[0] - v[0][0];
                    if dx > 0.5 * period {
                        c[0] += -period;
                    } else if dx < -(0.5 * period) {
                        c[0] += period;
                    }
                }
                let r = inp.bodies[2 * p as usize];
                let side = classify_disk(c, r, v);
                if side == OUTSIDE {
                    continue;
                }
                if out.len() == MAX_CANDIDATES {
                    *overflow |= 1;
                    continue;
                }
                let k = out.iter().position(|e| e.body > p).unwrap_or(out.len());
                out.insert(k, Candidate { c, r, body: p, side });
            }
        }
    }
    out
}

/// Twin of cover_classify, then the two scans.
pub fn cover_classify(inp: &CoverInputs, out: &mut CoverOutputs) {
    let n = inp.params.n_elements as usize;
    (out.element_parts, out.element_inside, out.element_covered) = (vec![0; n], vec![NONE; n], vec![0; n]);
    for t in 0..n {
        let cand = gather(inp, &element_corners(inp, t), &mut out.overflow);
        let inside = cand.iter().rev().find(|c| c.side == INSIDE).map_or(NONE, |c| c.body);
        let cut = cand.iter().filter(|c| c.side != INSIDE).count() as u32;
        out.element_parts[t] = if inside != NONE { 1 } else { cut };
        out.element_inside[t] = inside;
        out.element_covered[t] = u32::from(inside != NONE || cut > 0);
    }
    out.slot_offset = exclusive_scan(&out.element_covered);
    out.part_offset = exclusive_scan(&out.element_parts);
}

/// Twin of cover_slots.
pub fn cover_slots(inp: &CoverInputs, out: &mut CoverOutputs) {
    let n = inp.params.n_elements as usize;
    let cap = inp.params.capacity as usize;
    (out.slot_of, out.slot_elements, out.part_start) = (vec![NONE; n], vec![0; n], vec![0; n + 1]);
    out.part_start[out.slot_offset[n] as usize] = out.part_offset[n];
    if out.part_offset[n] as usize > cap {
        out.overflow |= 2;
    }
    for t in 0..n {
        if out.element_covered[t] == 0 {
            continue;
        }
        let s = out.slot_offset[t] as usize;
        out.slot_of[t] = s as u32;
        out.slot_elements[s] = t as u32;
        out.part_start[s] = out.part_offset[t];
    }
}

fn write_coefficients(inp: &CoverInputs, out: &mut CoverOutputs, at: usize, element: usize, body: u32, h: f64, cut: bool) {
    let ph = inp.physics;
    let density = inp.bodies[2 * body as usize + 1];
    let step = if inp.params.inertia != 0 { density * h * h / ph[4] } else { 0.0 };
    let eta = ph[3].max(step) / ph[5];
    out.parts[PART * at + 15] = (density - ph[1]) * ph[2];
    out.part_element[at] = element as u32;
    let (excess, mean) = if cut && inp.params.mean_form != 0 { (0.0, eta) } else { (eta, 0.0) };
    out.parts[PART * at + 16] = excess;
    out.parts[PART * at + 17] = mean;
    out.part_body[at] = body;
}

/// Twin of cover_moments.
pub fn cover_moments(inp: &CoverInputs, out: &mut CoverOutputs) {
    let cp = &inp.params;
    let (n, cap) = (cp.n_elements as usize, cp.capacity as usize);
    (out.parts, out.part_body, out.gradients, out.slot_density, out.part_element) = (vec![0.0; PART * cap], vec![0; cap], vec![0.0; 6 * n], vec![0.0; n], vec![0; cap]);
    out.slot_particle = vec![0; n];
    let n_leaves = (cp.n_leaves as usize).min(MAX_LEAVES);
    for t in 0..n {
        if out.slot_of[t] == NONE {
            continue;
        }
        let v = element_corners(inp, t);
        let slot = out.slot_of[t] as usize;
        let base = out.part_offset[t] as usize;
        let (area, h) = (inp.areas[t], inp.element_size[t]);
        let det = (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[2][0] - v[0][0]) * (v[1][1] - v[0][1]);
        let g = [(v[1][1] - v[2][1]) / det, (v[2][0] - v[1][0]) / det, (v[2][1] - v[0][1]) / det, (v[0][0] - v[2][0]) / det, (v[0][1] - v[1][1]) / det, (v[1][0] - v[0][0]) / det];
        out.gradients[6 * slot..6 * slot + 6].copy_from_slice(&g);
        if out.element_inside[t] != NONE {
            if base < cap {
                let body = out.element_inside[t];
                let fact = [1.0, 1.0, 2.0, 6.0, 24.0];
                for s in 0..=4 {
                    for k in 0..=s {
                        out.parts[PART * base + s * (s + 1) / 2 + k] = 2.0 * area * fact[4 - s] * fact[s - k] * fact[k] / 720.0;
                    }
                }
                write_coefficients(inp, out, base, t, body, h, false);
                out.slot_density[slot] = inp.bodies[2 * body as usize + 1];
            }
            out.slot_particle[slot] = 1;
            continue;
        }
        let mut overflow = out.overflow;
        let cand = gather(inp, &v, &mut overflow);
        out.overflow = overflow;
        let cut: Vec<Candidate> = cand.into_iter().filter(|c| c.side == CUT).collect();
        let leaf_area = area * inp.physics[6];
        let (mut leaf_chi, mut leaf_label) = (vec![0.0f64; n_leaves], vec![NONE; n_leaves]);
        for leaf in 0..n_leaves {
            let b = &inp.leaves[24 * leaf..24 * leaf + 9];
            let lv: Tri = [0, 1, 2].map(|c| [b[3 * c] * v[0][0] + b[3 * c + 1] * v[1][0] + b[3 * c + 2] * v[2][0], b[3 * c] * v[0][1] + b[3 * c + 1] * v[1][1] + b[3 * c + 2] * v[2][1]]);
            let sides: Vec<u32> = cut.iter().map(|d| classify_disk(d.c, d.r, &lv)).collect();
            let inside = sides.iter().rposition(|&s| s == INSIDE);
            let (mut chi, mut label) = (0.0, NONE);
            if let Some(j) = inside {
                (chi, label) = (1.0, j as u32);
            } else if sides.contains(&CUT) {
                let (mut best, mut best_j) = (0.0, NONE);
                for (j, d) in cut.iter().enumerate() {
                    if sides[j] != CUT {
                        continue;
                    }
                    if best_j == NONE {
                        best_j = j as u32;
                    }
                    let f = (disk_triangle_area(d.c, d.r, &lv) / leaf_area).min(1.0);
                    chi += f;
                    if f > best {
                        (best, best_j) = (f, j as u32);
                    }
                }
                (chi, label) = (chi.min(1.0), best_j);
            }
            (leaf_chi[leaf], leaf_label[leaf]) = (chi, label);
        }
        for e in 0..15 * cut.len() {
            let (p, beta) = (e / 15, e % 15);
            let mut sum = 0.0;
            for leaf in 0..n_leaves {
                if leaf_label[leaf] == p as u32 {
                    sum += leaf_chi[leaf] * inp.leaves[24 * leaf + 9 + beta];
                }
            }
            if base + p < cap {
                out.parts[PART * (base + p) + beta] = sum * area;
            }
        }
        for (p, d) in cut.iter().enumerate() {
            if base + p < cap {
                write_coefficients(inp, out, base + p, t, d.body, h, true);
            }
        }
        out.slot_density[slot] = 0.0;
        out.slot_particle[slot] = u32::from(leaf_chi.iter().any(|&c| c > crate::fem::cover::HELD_CHI));
    }
}

/// Twin of rigid_clear, rigid_count_parts, the scan, rigid_fill_parts and rigid_sort: each
/// particle's parts in increasing order.
pub fn rigid_lists(inp: &CoverInputs, out: &mut CoverOutputs) {
    let total = (out.part_offset[inp.params.n_elements as usize] as usize).min(inp.params.capacity as usize);
    let mut count = vec![0u32; inp.params.n_particles as usize];
    out.part_body[..total].iter().for_each(|&b| count[b as usize] += 1);
    out.rigid_start = exclusive_scan(&count);
    let mut fill = out.rigid_start.clone();
    out.rigid_list = vec![0; inp.params.capacity as usize];
    for p in 0..total {
        let b = out.part_body[p] as usize;
        out.rigid_list[fill[b] as usize] = p as u32;
        fill[b] += 1;
    }
}

/// Twin of rigid_gather.
pub fn rigid_gather(inp: &CoverInputs, out: &mut CoverOutputs) {
    let cap = inp.params.capacity as usize;
    let total = (out.part_offset[inp.params.n_elements as usize] as usize).min(cap);
    (out.rigid_elem, out.rigid_moments, out.rigid_corners) = (vec![0; cap], vec![0.0; 16 * cap], vec![0.0; 6 * cap]);
    let period = inp.physics[0];
    for q in 0..total {
        let p = out.rigid_list[q] as usize;
        let t = out.part_element[p] as usize;
        out.rigid_elem[q] = t as u32;
        for beta in 0..15 {
            out.rigid_moments[16 * q + beta] = out.parts[PART * p + beta] as f32;
        }
        let s = inp.shape[out.part_body[p] as usize];
        let c = [s[0] as f64, s[1] as f64];
        let v = element_corners(inp, t);
        for k in 0..3 {
            let mut dx = v[k][0] - c[0];
            if period > 0.0 {
                dx = dx - period * (dx / period + 0.5).floor();
            }
            out.rigid_corners[6 * q + 2 * k] = dx as f32;
            out.rigid_corners[6 * q + 2 * k + 1] = (v[k][1] - c[1]) as f32;
        }
    }
}
