//! CPU twins of shaders/laplacian.wgsl, same names and the same arithmetic (f64 sums of the
//! f32 B values, in the kernels' order).

use crate::cpu::Csr32;
use crate::fem::moments::index;

const NONE: u32 = u32::MAX;
const PART: usize = 18;
const FACTORIAL: [f64; 5] = [1.0, 1.0, 2.0, 6.0, 24.0];

/// What laplacian_inverse_mass reads of the mesh: each velocity row's Dirichlet flag, each P2
/// node's elements (increasing) and each element's six nodes.
pub struct MassTables<'a> {
    pub nodes: usize,
    pub dirichlet: &'a [bool],
    pub node_ptr: &'a [u32],
    pub node_elements: &'a [u32],
    pub tri_nodes: &'a [u32],
}

/// The step's covered elements: per element its slot (u32::MAX: none), per slot where its
/// parts begin, and the parts (cover.wgsl's layout).
pub struct CoveredParts<'a> {
    pub slot_of: &'a [u32],
    pub part_start: &'a [u32],
    pub parts: &'a [f64],
}

/// ∫_T χ of part `p`: Σ_β 4!/β! ∫_T χ λ^β.
pub fn covered_area(parts: &[f64], p: usize) -> f64 {
    let mut sum = 0.0;
    for s in 0..=4 {
        for k in 0..=s {
            sum += 24.0 / (FACTORIAL[4 - s] * FACTORIAL[s - k] * FACTORIAL[k]) * parts[PART * p + index(s - k, k)];
        }
    }
    sum
}

/// 1/D per velocity unknown (0 on Dirichlet rows): the particle-free D plus each covered
/// element's lumped share of Σ_parts (ρ_b − ρ) c/Δt ∫_T χ.
pub fn laplacian_inverse_mass(m: &MassTables, particle_free_mass: &[f64], covered: Option<&CoveredParts>) -> Vec<f64> {
    (0..m.dirichlet.len())
        .map(|k| {
            if m.dirichlet[k] {
                return 0.0;
            }
            let n = if k >= m.nodes { k - m.nodes } else { k };
            let mut d = particle_free_mass[n];
            if let Some(c) = covered {
                for &t in &m.node_elements[m.node_ptr[n] as usize..m.node_ptr[n + 1] as usize] {
                    let s = c.slot_of[t as usize];
                    if s == NONE {
                        continue;
                    }
                    let vertex = m.tri_nodes[6 * t as usize..6 * t as usize + 3].contains(&(n as u32));
                    let share = if vertex { 1.0 / 19.0 } else { 16.0 / 57.0 };
                    let sum: f64 = (c.part_start[s as usize]..c.part_start[s as usize + 1]).map(|p| c.parts[PART * p as usize + 15] * covered_area(c.parts, p as usize)).sum();
                    d += share * sum;
                }
            }
            1.0 / d
        })
        .collect()
}

/// The values of B D⁻¹ Bᵀ in `structure` (its pinned row the diagonal 1), each row summed in
/// f64 over B's row and Bᵀ's rows, then rounded once.
pub fn laplacian_rows(structure: &Csr32, b: &Csr32, bt: &Csr32, dirichlet: &[bool], inverse_mass: &[f64], pinned: Option<usize>) -> Vec<f32> {
    let mut values = vec![0.0f32; structure.col_idx.len()];
    for i in 0..structure.n_rows() {
        let (start, end) = (structure.row_ptr[i] as usize, structure.row_ptr[i + 1] as usize);
        if Some(i) == pinned {
            values[start] = 1.0;
            continue;
        }
        let cols = &structure.col_idx[start..end];
        let mut sums = vec![0.0f64; cols.len()];
        for e in b.row_ptr[i] as usize..b.row_ptr[i + 1] as usize {
            let k = b.col_idx[e] as usize;
            if dirichlet[k] {
                continue;
            }
            let b_ik = b.values[e] as f64;
            for f in bt.row_ptr[k] as usize..bt.row_ptr[k + 1] as usize {
                let j = bt.col_idx[f];
                if Some(j as usize) == pinned {
                    continue;
                }
                if let Ok(at) = cols.binary_search(&j) {
                    sums[at] += b_ik * bt.values[f] as f64 * inverse_mass[k];
                }
            }
        }
        values[start..end].iter_mut().zip(&sums).for_each(|(v, s)| *v = *s as f32);
    }
    values
}
