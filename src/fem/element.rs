//! Element matrices and load vectors of the step operator
//!
//!   ∫ m u·v + ∫ μ ∇u:∇v + ∫ 2 η' D(u):D(v) + ∫ ρ c(w; u, v) − ∫ p div v − ∫ q div u = ∫ f·v
//!
//! Local unknowns: u_x at the six P2 nodes, u_y at the six P2 nodes, p at the three vertices.
//! The fluid's own viscosity μ enters in the Laplacian form (so the do-nothing outlet is the
//! standard one and Poiseuille flow is exact); viscosity in excess of μ — the rigidity penalty
//! and variable-viscosity fluids — enters in the symmetric-gradient form.

use super::basis::{bary_gradients, p2_gradients, p2_values, Tri};

/// The coefficients of the operator at one quadrature point.
#[derive(Clone, Copy, Debug, Default)]
pub struct PointCoefficients {
    /// Zeroth-order coefficient: ρ̃ × (BDF factor)/Δt plus the velocity penalty κχ.
    pub mass: f64,
    /// Fluid viscosity, Laplacian form.
    pub mu: f64,
    /// Excess viscosity η − μ, symmetric-gradient form.
    pub excess: f64,
    /// Convection (steady Oseen/Newton solves only).
    pub convection: Option<Convection>,
    /// Load density (body force, characteristics history, Newton's ρ(w·∇)w).
    pub load: [f64; 2],
}

#[derive(Clone, Copy, Debug)]
pub struct Convection {
    pub rho: f64,
    pub w: [f64; 2],
    /// grad_w[i][j] = ∂_j w_i.
    pub grad_w: [[f64; 2]; 2],
    /// Adds the Newton term ρ (u·∇)w.
    pub newton: bool,
}

pub type LocalMatrix = [[f64; 15]; 15];

/// Local matrix and load vector; `points` yields (barycentric coordinates, weight, coefficients).
pub fn element_system(v: &Tri, points: impl IntoIterator<Item = ([f64; 3], f64, PointCoefficients)>, with_matrix: bool) -> (LocalMatrix, [f64; 15]) {
    let (g, _) = bary_gradients(v);
    let mut k = [[0.0; 15]; 15];
    let mut f = [0.0; 15];
    for (l, w, c) in points {
        let n = p2_values(l);
        for a in 0..6 {
            f[a] += w * c.load[0] * n[a];
            f[6 + a] += w * c.load[1] * n[a];
        }
        if !with_matrix {
            continue;
        }
        let d = p2_gradients(l, &g);
        for a in 0..6 {
            for b in 0..6 {
                let grad = d[a][0] * d[b][0] + d[a][1] * d[b][1];
                let mut diag = w * (c.mass * n[a] * n[b] + (c.mu + c.excess) * grad);
                if let Some(cv) = c.convection {
                    diag += w * cv.rho * (cv.w[0] * d[b][0] + cv.w[1] * d[b][1]) * n[a];
                }
                for i in 0..2 {
                    for j in 0..2 {
                        // Symmetric-gradient cross term ∂_j N_a ∂_i N_b.
                        let mut e = w * c.excess * d[a][j] * d[b][i];
                        if i == j {
                            e += diag;
                        }
                        if let Some(cv) = c.convection {
                            if cv.newton {
                                e += w * cv.rho * n[b] * cv.grad_w[i][j] * n[a];
                            }
                        }
                        k[6 * i + a][6 * j + b] += e;
                    }
                }
            }
        }
    }
    if with_matrix {
        // Divergence: exact with the plain rule (degree 1 integrand); weights are the element's.
        let area = 0.5 * ((v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[2][0] - v[0][0]) * (v[1][1] - v[0][1]));
        for (l, w) in super::quadrature::RULE7 {
            let d = p2_gradients(l, &g);
            for cc in 0..3 {
                for b in 0..6 {
                    for j in 0..2 {
                        let e = -w * area * l[cc] * d[b][j];
                        k[12 + cc][6 * j + b] += e;
                        k[6 * j + b][12 + cc] += e;
                    }
                }
            }
        }
    }
    (k, f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::quadrature::RULE7;

    fn pts(area: f64, c: PointCoefficients) -> Vec<([f64; 3], f64, PointCoefficients)> {
        RULE7.iter().map(|(l, w)| (*l, w * area, c)).collect()
    }

    #[test]
    fn rigid_motions_are_in_the_kernel_of_the_symmetric_part() {
        let v: Tri = [[0.0, 0.0], [1.0, 0.2], [0.3, 0.8]];
        let area = 0.5 * (1.0 * 0.8 - 0.3 * 0.2);
        let (k, _) = element_system(&v, pts(area, PointCoefficients { excess: 3.0, ..Default::default() }), true);
        // The translations along x and y and the rotation u = (−y, x), at the six nodes.
        let nodes = [v[0], v[1], v[2], mid(v[0], v[1]), mid(v[1], v[2]), mid(v[2], v[0])];
        let motions: [fn([f64; 2]) -> [f64; 2]; 3] = [|_| [1.0, 0.0], |_| [0.0, 1.0], |x| [-x[1], x[0]]];
        for (m, motion) in motions.iter().enumerate() {
            let mut u = [0.0; 15];
            for a in 0..6 {
                [u[a], u[6 + a]] = motion(nodes[a]);
            }
            for r in 0..12 {
                let s: f64 = (0..12).map(|c| k[r][c] * u[c]).sum();
                assert!(s.abs() < 1e-12, "motion {m}, row {r}: {s}");
            }
        }
        // Not the zero matrix: a stretch u = (x, 0) is resisted.
        let mut stretch = [0.0; 15];
        (0..6).for_each(|a| stretch[a] = nodes[a][0]);
        let energy: f64 = (0..12).flat_map(|r| (0..12).map(move |c| (r, c))).map(|(r, c)| stretch[r] * k[r][c] * stretch[c]).sum();
        assert!(energy > 1e-3, "stretch energy {energy}");
    }

    fn mid(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
        [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])]
    }

    #[test]
    fn mass_matrix_integrates_to_area() {
        let v: Tri = [[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]];
        let (k, _) = element_system(&v, pts(1.0, PointCoefficients { mass: 1.0, ..Default::default() }), true);
        let s: f64 = (0..6).flat_map(|a| (0..6).map(move |b| (a, b))).map(|(a, b)| k[a][b]).sum();
        assert!((s - 1.0).abs() < 1e-13);
    }
}
