//! CPU twins of shaders/penalized.wgsl, same names and the same order of operations.

use crate::cpu::{PenalizedElements, NO_SLOT};

/// Entries of a covered element's local velocity matrix (u_x at the six nodes, then u_y).
pub const LOCAL: usize = 144;

pub(super) fn p2_value(a: usize, l: [f64; 3]) -> f64 {
    match a {
        0 => l[0] * (2.0 * l[0] - 1.0),
        1 => l[1] * (2.0 * l[1] - 1.0),
        2 => l[2] * (2.0 * l[2] - 1.0),
        3 => 4.0 * l[0] * l[1],
        4 => 4.0 * l[1] * l[2],
        _ => 4.0 * l[2] * l[0],
    }
}

fn p2_gradient(a: usize, l: [f64; 3], g: &[f64; 6]) -> [f64; 2] {
    let gk = |k: usize| [g[2 * k], g[2 * k + 1]];
    let lin = |s: f64, v: [f64; 2]| [s * v[0], s * v[1]];
    let pair = |s: f64, v: [f64; 2], t: f64, u: [f64; 2]| [4.0 * (s * v[0] + t * u[0]), 4.0 * (s * v[1] + t * u[1])];
    match a {
        0 => lin(4.0 * l[0] - 1.0, gk(0)),
        1 => lin(4.0 * l[1] - 1.0, gk(1)),
        2 => lin(4.0 * l[2] - 1.0, gk(2)),
        3 => pair(l[1], gk(0), l[0], gk(1)),
        4 => pair(l[2], gk(1), l[1], gk(2)),
        _ => pair(l[0], gk(2), l[2], gk(0)),
    }
}

/// The local matrix of slot `s`, entry (6i + a, 6j + b) at 12 (6i + a) + 6j + b.
pub fn penalized_local(pen: &PenalizedElements, s: usize) -> [f64; LOCAL] {
    let g = &pen.gradients[s];
    let points = &pen.points;
    let mut out = [0.0; LOCAL];
    for (e, slot) in out.iter_mut().enumerate() {
        let (r, c) = (e / 12, e % 12);
        let (i, a, j, b) = (r / 6, r % 6, c / 6, c % 6);
        let mut sum = 0.0;
        for p in &points[pen.point_start[s] as usize..pen.point_start[s + 1] as usize] {
            let (da, db) = (p2_gradient(a, p.bary, g), p2_gradient(b, p.bary, g));
            let mut term = p.excess * da[j] * db[i];
            let mass_term = p.mass * p2_value(a, p.bary) * p2_value(b, p.bary);
            if i == j {
                term = term + mass_term + p.excess * (da[0] * db[0] + da[1] * db[1]);
            }
            sum += p.weight * term;
        }
        for run in &pen.runs[pen.run_start[s] as usize..pen.run_start[s + 1] as usize] {
            let (mut area, mut ga, mut gb) = (0.0, [0.0; 2], [0.0; 2]);
            for p in &points[run.start as usize..run.end as usize] {
                let (da, db) = (p2_gradient(a, p.bary, g), p2_gradient(b, p.bary, g));
                area += p.moment;
                ga = [ga[0] + p.moment * da[0], ga[1] + p.moment * da[1]];
                gb = [gb[0] + p.moment * db[0], gb[1] + p.moment * db[1]];
            }
            if area > 0.0 {
                let mut t = ga[j] * gb[i];
                if i == j {
                    t += ga[0] * gb[0] + ga[1] * gb[1];
                }
                sum += run.eta / area * t;
            }
        }
        *slot = sum;
    }
    out
}

/// The excess mass alone of slot `s`: Σ w mass N_a N_b at 6a + b (penalized_local's
/// `mass_local`).
pub fn penalized_mass(pen: &PenalizedElements, s: usize) -> [f64; 36] {
    let mut out = [0.0; 36];
    for (e, slot) in out.iter_mut().enumerate() {
        let (a, b) = (e / 6, e % 6);
        *slot = pen.points[pen.point_start[s] as usize..pen.point_start[s + 1] as usize].iter().fold(0.0, |m, p| m + p.weight * (p.mass * p2_value(a, p.bary) * p2_value(b, p.bary)));
    }
    out
}

/// Each P2 node's elements in increasing order, as CSR (`tri_nodes`: six nodes per element).
pub fn node_elements(tri_nodes: &[u32], n_nodes: usize) -> (Vec<u32>, Vec<u32>) {
    let mut ptr = vec![0u32; n_nodes + 1];
    tri_nodes.iter().for_each(|&n| ptr[n as usize + 1] += 1);
    for i in 0..n_nodes {
        ptr[i + 1] += ptr[i];
    }
    let mut fill = ptr[..n_nodes].to_vec();
    let mut elements = vec![0u32; tri_nodes.len()];
    for (k, &n) in tri_nodes.iter().enumerate() {
        elements[fill[n as usize] as usize] = (k / 6) as u32;
        fill[n as usize] += 1;
    }
    (ptr, elements)
}

/// What penalized_gather reads of the mesh and the system's structure.
pub struct GatherTables<'a> {
    pub n_nodes: usize,
    pub dirichlet: &'a [bool],
    pub node_ptr: &'a [u32],
    pub node_elements: &'a [u32],
    pub tri_nodes: &'a [u32],
    pub system_row_ptr: &'a [u32],
    pub system_col_idx: &'a [u32],
    pub a_row_ptr: &'a [u32],
}

/// Adds the local matrices `delta` (LOCAL per slot) onto `system_values` (f64) at every
/// velocity row touching a covered element, and writes A's values and Jacobi diagonal there.
pub fn penalized_gather(t: &GatherTables, slot_of: &[u32], delta: &[f64], system_values: &mut [f64], a_values: &mut [f32], inv_diag: &mut [f32]) {
    let nn = t.n_nodes;
    for r in (0..t.dirichlet.len()).filter(|&r| !t.dirichlet[r]) {
        let (ci, node) = (r / nn, r % nn);
        let elements = &t.node_elements[t.node_ptr[node] as usize..t.node_ptr[node + 1] as usize];
        if elements.iter().all(|&e| slot_of[e as usize] == NO_SLOT) {
            continue;
        }
        let (first, first_a) = (t.system_row_ptr[r] as usize, t.a_row_ptr[r] as usize);
        for q in 0..(t.a_row_ptr[r + 1] as usize - first_a) {
            let col = t.system_col_idx[first + q] as usize;
            if t.dirichlet[col] {
                continue;
            }
            let (cj, m) = (col / nn, col % nn);
            let mut sum = 0.0;
            for &e in elements {
                let s = slot_of[e as usize];
                if s == NO_SLOT {
                    continue;
                }
                let nodes = &t.tri_nodes[6 * e as usize..6 * e as usize + 6];
                let la = nodes.iter().position(|&n| n as usize == node).expect("the node's element holds it");
                if let Some(lb) = nodes.iter().position(|&n| n as usize == m) {
                    sum += delta[LOCAL * s as usize + (6 * ci + la) * 12 + 6 * cj + lb];
                }
            }
            let v = system_values[first + q] + sum;
            system_values[first + q] = v;
            a_values[first_a + q] = v as f32;
            if col == r {
                inv_diag[r] = 1.0 / v as f32;
            }
        }
    }
}
