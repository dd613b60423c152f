//! CPU twin of shaders/convection.wgsl, the same arithmetic in f32 on the same tables.

use super::convection::ConvectionTables;
use crate::fem::quadrature::RULE7;

/// ∫_T ρ (w·∇)w N_local over element t.
fn element_term(c: &ConvectionTables, w: &[f32], t: usize, local: usize) -> [f32; 2] {
    let g = &c.elem_geom[2 * t..2 * t + 2];
    let grad = [[g[0][0], g[0][1]], [g[0][2], g[0][3]], [g[1][0], g[1][1]]];
    let area = g[1][2];
    let nodes = &c.elem_nodes[6 * t..6 * t + 6];
    let n = c.n_nodes as usize;
    let (wx, wy): (Vec<f32>, Vec<f32>) = nodes.iter().map(|&a| (w[a as usize], w[n + a as usize])).unzip();
    let mut s = [0.0f32; 2];
    for (l, weight) in RULE7 {
        let l = l.map(|v| v as f32);
        let values = [l[0] * (2.0 * l[0] - 1.0), l[1] * (2.0 * l[1] - 1.0), l[2] * (2.0 * l[2] - 1.0), 4.0 * l[0] * l[1], 4.0 * l[1] * l[2], 4.0 * l[2] * l[0]];
        let d = |k: usize| {
            [
                (4.0 * l[0] - 1.0) * grad[0][k],
                (4.0 * l[1] - 1.0) * grad[1][k],
                (4.0 * l[2] - 1.0) * grad[2][k],
                4.0 * (l[1] * grad[0][k] + l[0] * grad[1][k]),
                4.0 * (l[2] * grad[1][k] + l[1] * grad[2][k]),
                4.0 * (l[0] * grad[2][k] + l[2] * grad[0][k]),
            ]
        };
        let (dx, dy) = (d(0), d(1));
        let mut at = [0.0f32; 2];
        let (mut grad_x, mut grad_y) = ([0.0f32; 2], [0.0f32; 2]);
        for a in 0..6 {
            at[0] += values[a] * wx[a];
            at[1] += values[a] * wy[a];
            grad_x[0] += wx[a] * dx[a];
            grad_x[1] += wx[a] * dy[a];
            grad_y[0] += wy[a] * dx[a];
            grad_y[1] += wy[a] * dy[a];
        }
        let conv = [at[0] * grad_x[0] + at[1] * grad_x[1], at[0] * grad_y[0] + at[1] * grad_y[1]];
        let f = weight as f32 * values[local];
        s[0] += f * conv[0];
        s[1] += f * conv[1];
    }
    [c.density * area * s[0], c.density * area * s[1]]
}

/// N(w) at every velocity row (0 on Dirichlet rows), as `convection_load` writes it.
pub fn convection_load(c: &ConvectionTables, w: &[f32]) -> Vec<f32> {
    let n = c.n_nodes as usize;
    let mut load = vec![0.0f32; 2 * n];
    for a in 0..n {
        let mut s = [0.0f32; 2];
        for &r in &c.node_refs[c.node_ptr[a] as usize..c.node_ptr[a + 1] as usize] {
            let e = element_term(c, w, (r / 8) as usize, (r % 8) as usize);
            s[0] += e[0];
            s[1] += e[1];
        }
        load[a] = s[0];
        load[n + a] = s[1];
    }
    load
}
