//! P2 and P1 shape functions on a straight-sided triangle. Local P2 nodes: the vertices 0, 1, 2,
//! then the midpoints of edges (0,1), (1,2), (2,0).

pub type Tri = [[f64; 2]; 3];

/// Gradients of the barycentric coordinates (constant on the triangle) and the area.
pub fn bary_gradients(v: &Tri) -> ([[f64; 2]; 3], f64) {
    let det = (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[2][0] - v[0][0]) * (v[1][1] - v[0][1]);
    let g = [[(v[1][1] - v[2][1]) / det, (v[2][0] - v[1][0]) / det], [(v[2][1] - v[0][1]) / det, (v[0][0] - v[2][0]) / det], [(v[0][1] - v[1][1]) / det, (v[1][0] - v[0][0]) / det]];
    (g, 0.5 * det)
}

pub fn point(v: &Tri, l: [f64; 3]) -> [f64; 2] {
    [l[0] * v[0][0] + l[1] * v[1][0] + l[2] * v[2][0], l[0] * v[0][1] + l[1] * v[1][1] + l[2] * v[2][1]]
}

pub fn p2_values(l: [f64; 3]) -> [f64; 6] {
    [l[0] * (2.0 * l[0] - 1.0), l[1] * (2.0 * l[1] - 1.0), l[2] * (2.0 * l[2] - 1.0), 4.0 * l[0] * l[1], 4.0 * l[1] * l[2], 4.0 * l[2] * l[0]]
}

pub fn p2_gradients(l: [f64; 3], g: &[[f64; 2]; 3]) -> [[f64; 2]; 6] {
    let mut d = [[0.0; 2]; 6];
    for k in 0..2 {
        d[0][k] = (4.0 * l[0] - 1.0) * g[0][k];
        d[1][k] = (4.0 * l[1] - 1.0) * g[1][k];
        d[2][k] = (4.0 * l[2] - 1.0) * g[2][k];
        d[3][k] = 4.0 * (l[1] * g[0][k] + l[0] * g[1][k]);
        d[4][k] = 4.0 * (l[2] * g[1][k] + l[1] * g[2][k]);
        d[5][k] = 4.0 * (l[0] * g[2][k] + l[2] * g[0][k]);
    }
    d
}

/// Interpolates a P2 field given at the six local nodes.
pub fn p2_eval(l: [f64; 3], nodal: &[f64; 6]) -> f64 {
    p2_values(l).iter().zip(nodal).map(|(n, u)| n * u).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn p2_reproduces_quadratics() {
        let v: Tri = [[0.1, 0.2], [1.3, 0.1], [0.4, 0.9]];
        let f = |p: [f64; 2]| 1.0 + 2.0 * p[0] - p[1] + 0.5 * p[0] * p[0] - 3.0 * p[0] * p[1] + p[1] * p[1];
        let df = |p: [f64; 2]| [2.0 + p[0] - 3.0 * p[1], -1.0 - 3.0 * p[0] + 2.0 * p[1]];
        let nodes = [[1., 0., 0.], [0., 1., 0.], [0., 0., 1.], [0.5, 0.5, 0.], [0., 0.5, 0.5], [0.5, 0., 0.5]];
        let nodal: [f64; 6] = nodes.map(|l| f(point(&v, l)));
        let (g, _) = bary_gradients(&v);
        let l = [0.2, 0.3, 0.5];
        let p = point(&v, l);
        assert!((p2_eval(l, &nodal) - f(p)).abs() < 1e-13);
        let d = p2_gradients(l, &g);
        for k in 0..2 {
            let s: f64 = (0..6).map(|a| d[a][k] * nodal[a]).sum();
            assert!((s - df(p)[k]).abs() < 1e-12);
        }
    }
}
