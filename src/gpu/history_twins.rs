//! CPU twins of shaders/history.wgsl, same names and the same order of operations.

use super::penalized_twins::p2_value;
use crate::cpu::NO_SLOT;

/// What the history kernels read: per element its corners, area, slot (or NO_SLOT); per slot
/// its density (0 on a cut element) and excess mass; and the gather tables.
pub struct HistoryTables<'a> {
    pub rule: &'a [f64],
    pub corners: &'a [f64],
    pub areas: &'a [f64],
    pub slot_of: &'a [u32],
    pub slot_density: &'a [f64],
    pub mass_local: &'a [f64],
    pub dirichlet: &'a [bool],
    pub node_ptr: &'a [u32],
    pub node_elements: &'a [u32],
    pub tri_nodes: &'a [u32],
    pub n_nodes: usize,
    pub rho: f64,
    pub inv_dt: f64,
    pub excess_scale: f64,
    pub gravity: [f64; 2],
}

const NODES: [[f64; 3]; 6] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]];

/// The rule as the kernels read it: (λ0, λ1, λ2, w) per point.
pub fn rule_table() -> Vec<f64> {
    crate::fem::quadrature::RULE7.iter().flat_map(|(l, w)| [l[0], l[1], l[2], *w]).collect()
}

impl HistoryTables<'_> {
    fn is_cut(&self, t: usize) -> bool {
        let s = self.slot_of[t];
        s != NO_SLOT && self.slot_density[s as usize] == 0.0
    }

    fn rule_point(&self, q: usize) -> [f64; 3] {
        [self.rule[4 * q], self.rule[4 * q + 1], self.rule[4 * q + 2]]
    }
}

/// Seven trace points per element.
pub fn history_points(t: &HistoryTables) -> Vec<[f32; 2]> {
    (0..t.areas.len() * 7)
        .map(|k| {
            let (e, q) = (k / 7, k % 7);
            let l = match (t.is_cut(e), q) {
                (true, 0..=5) => NODES[q],
                (true, _) => t.rule_point(0),
                (false, _) => t.rule_point(q),
            };
            let c = &t.corners[6 * e..6 * e + 6];
            let x = l[0] * c[0] + l[1] * c[2] + l[2] * c[4];
            let y = l[0] * c[1] + l[1] * c[3] + l[2] * c[5];
            [x as f32, y as f32]
        })
        .collect()
}

/// The velocity rows' history load from the history at the seven points per element, and the
/// particles' buoyancy.
pub fn history_load(t: &HistoryTables, history: &[[f32; 2]]) -> Vec<f32> {
    (0..t.dirichlet.len())
        .map(|r| {
            if t.dirichlet[r] {
                return 0.0;
            }
            let (ci, node) = (r / t.n_nodes, r % t.n_nodes);
            let mut sum = 0.0;
            for &e in &t.node_elements[t.node_ptr[node] as usize..t.node_ptr[node + 1] as usize] {
                let e = e as usize;
                let la = t.tri_nodes[6 * e..6 * e + 6].iter().position(|&n| n as usize == node).expect("the node's element holds it");
                let (area, s) = (t.areas[e], t.slot_of[e]);
                if s != NO_SLOT {
                    let excess = (0..6).fold(0.0, |m, b| m + t.mass_local[36 * s as usize + 6 * la + b]);
                    sum += t.gravity[ci] * t.excess_scale * excess;
                }
                if t.is_cut(e) {
                    for b in 0..6 {
                        let m = (0..7).fold(0.0, |m, q| m + t.rule[4 * q + 3] * p2_value(la, t.rule_point(q)) * p2_value(b, t.rule_point(q)));
                        let weight = t.inv_dt * (t.rho * area * m + t.excess_scale * t.mass_local[36 * s as usize + 6 * la + b]);
                        sum += weight * history[7 * e + b][ci] as f64;
                    }
                } else {
                    let rho = if s != NO_SLOT { t.slot_density[s as usize] } else { t.rho };
                    for q in 0..7 {
                        let weight = t.inv_dt * rho * t.rule[4 * q + 3] * area * p2_value(la, t.rule_point(q));
                        sum += weight * history[7 * e + q][ci] as f64;
                    }
                }
            }
            sum as f32
        })
        .collect()
}
