//! CPU twins of shaders/penalized.wgsl, same names and the same order of operations.

use crate::cpu::{PenalizedElements, NO_SLOT};
use crate::fem::moments::{lower_twice, product, MOMENTS, P2_DERIVATIVE, P2_QUADRATIC};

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

/// A part's moments of degrees 2, 1 and 0 from its degree-4 ones (fem::moments::lower).
fn lowered(m4: &[f64; MOMENTS]) -> ([f64; 6], [f64; 3], f64) {
    let (_, m2) = lower_twice(m4);
    let m1 = [m2[0] + m2[1] + m2[2], m2[1] + m2[3] + m2[4], m2[2] + m2[4] + m2[5]];
    (m2, m1, m1[0] + m1[1] + m1[2])
}

/// ∫χ N_a N_b of a part.
fn mass_moment(m4: &[f64; MOMENTS], a: usize, b: usize) -> f64 {
    let mut sum = 0.0;
    for p in 0..6 {
        for q in 0..6 {
            sum += P2_QUADRATIC[a][p] * P2_QUADRATIC[b][q] * m4[product(p, q)];
        }
    }
    sum
}

/// ∫χ ∂N_a/∂λ_k ∂N_b/∂λ_m of a part at [3k + m].
fn derivative_moments(m2: &[f64; 6], a: usize, b: usize) -> [f64; 9] {
    let mut out = [0.0; 9];
    for (km, slot) in out.iter_mut().enumerate() {
        let (k, m) = (km / 3, km % 3);
        let mut sum = 0.0;
        for x in 0..3 {
            for y in 0..3 {
                sum += P2_DERIVATIVE[a][k][x] * P2_DERIVATIVE[b][m][y] * m2[product(x, y)];
            }
        }
        *slot = sum;
    }
    out
}

/// ∫χ ∇N_a of a part, `g` the element's ∂λ_k/∂x_c.
fn gradient_moment(m1: &[f64; 3], a: usize, g: &[f64; 6]) -> [f64; 2] {
    let mut out = [0.0; 2];
    for k in 0..3 {
        let d = P2_DERIVATIVE[a][k][0] * m1[0] + P2_DERIVATIVE[a][k][1] * m1[1] + P2_DERIVATIVE[a][k][2] * m1[2];
        out = [out[0] + d * g[2 * k], out[1] + d * g[2 * k + 1]];
    }
    out
}

/// The local matrix of slot `s`, entry (6i + a, 6j + b) at 12 (6i + a) + 6j + b: per part,
/// excess ∫χ ∂_j N_a ∂_i N_b + δ_ij (mass ∫χ N_a N_b + excess ∫χ ∇N_a·∇N_b), and on a mean-form
/// part η/|B∩T| (g_a,j g_b,i + δ_ij g_a·g_b) with g = ∫χ ∇N.
pub fn penalized_local(pen: &PenalizedElements, s: usize) -> [f64; LOCAL] {
    let g = &pen.gradients[s];
    let parts = &pen.parts[pen.part_start[s] as usize..pen.part_start[s + 1] as usize];
    let mut out = [0.0; LOCAL];
    for (e, slot) in out.iter_mut().enumerate() {
        let (r, c) = (e / 12, e % 12);
        let (i, a, j, b) = (r / 6, r % 6, c / 6, c % 6);
        let mut sum = 0.0;
        for part in parts {
            let (m2, m1, m0) = lowered(&part.moments);
            let dd = derivative_moments(&m2, a, b);
            let (mut cross, mut dot) = (0.0, 0.0);
            for km in 0..9 {
                let (k, m) = (km / 3, km % 3);
                cross += g[2 * k + j] * g[2 * m + i] * dd[km];
                dot += (g[2 * k] * g[2 * m] + g[2 * k + 1] * g[2 * m + 1]) * dd[km];
            }
            let mut term = part.excess * cross;
            if i == j {
                term = term + part.mass * mass_moment(&part.moments, a, b) + part.excess * dot;
            }
            sum += term;
            if part.eta > 0.0 && m0 > 0.0 {
                let (ga, gb) = (gradient_moment(&m1, a, g), gradient_moment(&m1, b, g));
                let mut t = ga[j] * gb[i];
                if i == j {
                    t += ga[0] * gb[0] + ga[1] * gb[1];
                }
                sum += part.eta / m0 * t;
            }
        }
        *slot = sum;
    }
    out
}

/// The excess mass alone of slot `s`: Σ_parts mass ∫χ N_a N_b at 6a + b (penalized_local's
/// `mass_local`).
pub fn penalized_mass(pen: &PenalizedElements, s: usize) -> [f64; 36] {
    let parts = &pen.parts[pen.part_start[s] as usize..pen.part_start[s + 1] as usize];
    let mut out = [0.0; 36];
    for (e, slot) in out.iter_mut().enumerate() {
        let (a, b) = (e / 6, e % 6);
        *slot = parts.iter().fold(0.0, |sum, p| sum + p.mass * mass_moment(&p.moments, a, b));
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
    /// Per velocity row its boundary value at full inflow (0 off the inflow).
    pub inflow: &'a [f64],
}

/// Adds the local matrices `delta` (LOCAL per slot) onto `system_values` (f64) at every
/// velocity row touching a covered element, and writes A's values and Jacobi diagonal there.
/// The inflow columns' share, −Σ_c δK_rc g_c, is added in f64 to `lift` (the particle-free
/// inflow lift) at the rows it touches.
#[allow(clippy::too_many_arguments)]
pub fn penalized_gather(t: &GatherTables, slot_of: &[u32], delta: &[f64], system_values: &mut [f64], a_values: &mut [f32], inv_diag: &mut [f32], lift: &mut [f32]) {
    let nn = t.n_nodes;
    for r in (0..t.dirichlet.len()).filter(|&r| !t.dirichlet[r]) {
        let (ci, node) = (r / nn, r % nn);
        let elements = &t.node_elements[t.node_ptr[node] as usize..t.node_ptr[node + 1] as usize];
        if elements.iter().all(|&e| slot_of[e as usize] == NO_SLOT) {
            continue;
        }
        let (first, first_a) = (t.system_row_ptr[r] as usize, t.a_row_ptr[r] as usize);
        let mut moved = 0.0;
        for q in 0..(t.a_row_ptr[r + 1] as usize - first_a) {
            let col = t.system_col_idx[first + q] as usize;
            let boundary = t.dirichlet[col];
            if boundary && t.inflow[col] == 0.0 {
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
            if boundary {
                moved += sum * t.inflow[col];
                continue;
            }
            let v = system_values[first + q] + sum;
            system_values[first + q] = v;
            a_values[first_a + q] = v as f32;
            if col == r {
                inv_diag[r] = 1.0 / v as f32;
            }
        }
        lift[r] = (lift[r] as f64 - moved) as f32;
    }
}
