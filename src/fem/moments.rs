//! χ-weighted moments of an element: m[β] = ∫_T χ λ^β over the fifteen barycentric monomials
//! λ0^i λ1^j λ2^k of degree i + j + k = 4.
//!
//! Every integrand of the particles' operators is χ times a polynomial of degree ≤ 4 in λ (the
//! P2 products, their gradients' products, the mean form's ∫∇N), and χ is constant on each leaf
//! of the cover, whose 7-point rule is exact to degree 5. So these fifteen numbers give the
//! points' integrals to rounding, in a fixed size per element and body. Lower degrees follow
//! from Σλ = 1: m_{d−1}[(j, k)] = m_d[(j, k)] + m_d[(j + 1, k)] + m_d[(j, k + 1)].
//!
//! A monomial of any degree is numbered by its exponents of λ1 and λ2 alone:
//! `index(j, k) = s (s + 1) / 2 + k` with s = j + k, so the degree-d ones are 0..(d+1)(d+2)/2.
//! The tables below are the ones shaders/penalized.wgsl holds.

/// Moments per element and body.
pub const MOMENTS: usize = 15;

/// (j, k) of the six monomials of degree ≤ 2 by index: the first three are also degree 1's.
pub const EXPONENTS: [[usize; 2]; 6] = [[0, 0], [1, 0], [0, 1], [2, 0], [1, 1], [0, 2]];

/// The P2 basis (vertices, then edges (0,1), (1,2), (2,0)) as homogeneous quadratics over the
/// degree-2 monomials λ0², λ0λ1, λ0λ2, λ1², λ1λ2, λ2²: λ0(2λ0 − 1) = λ0² − λ0λ1 − λ0λ2, …
pub const P2_QUADRATIC: [[f64; 6]; 6] = [
    [1.0, -1.0, -1.0, 0.0, 0.0, 0.0],
    [0.0, -1.0, 0.0, 1.0, -1.0, 0.0],
    [0.0, 0.0, -1.0, 0.0, -1.0, 1.0],
    [0.0, 4.0, 0.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 0.0, 4.0, 0.0],
    [0.0, 0.0, 4.0, 0.0, 0.0, 0.0],
];

/// ∂N_a/∂λ_k over λ0, λ1, λ2 at [a][k] (4λ0 − 1 = 3λ0 − λ1 − λ2): ∇N_a = Σ_k ∂N_a/∂λ_k ∇λ_k.
pub const P2_DERIVATIVE: [[[f64; 3]; 3]; 6] = [
    [[3.0, -1.0, -1.0], [0.0; 3], [0.0; 3]],
    [[0.0; 3], [-1.0, 3.0, -1.0], [0.0; 3]],
    [[0.0; 3], [0.0; 3], [-1.0, -1.0, 3.0]],
    [[0.0, 4.0, 0.0], [4.0, 0.0, 0.0], [0.0; 3]],
    [[0.0; 3], [0.0, 0.0, 4.0], [0.0, 4.0, 0.0]],
    [[0.0, 0.0, 4.0], [0.0; 3], [4.0, 0.0, 0.0]],
];

pub fn index(j: usize, k: usize) -> usize {
    let s = j + k;
    s * (s + 1) / 2 + k
}

/// The index of the product of the monomials numbered `p` and `q` (both of degree ≤ 2).
pub fn product(p: usize, q: usize) -> usize {
    index(EXPONENTS[p][0] + EXPONENTS[q][0], EXPONENTS[p][1] + EXPONENTS[q][1])
}

/// The degree-4 monomials at barycentric coordinates `l`, by index.
pub fn monomials(l: [f64; 3]) -> [f64; MOMENTS] {
    let pow = |x: f64| [1.0, x, x * x, x * x * x, x * x * x * x];
    let (p0, p1, p2) = (pow(l[0]), pow(l[1]), pow(l[2]));
    let mut out = [0.0; MOMENTS];
    for s in 0..=4 {
        for k in 0..=s {
            out[index(s - k, k)] = p0[4 - s] * p1[s - k] * p2[k];
        }
    }
    out
}

/// ∫_T λ^β of the whole element, `area` = |T|: 2|T| i! j! k! / (i + j + k + 2)!.
pub fn whole_element(area: f64) -> [f64; MOMENTS] {
    let fact = [1.0, 1.0, 2.0, 6.0, 24.0];
    let mut out = [0.0; MOMENTS];
    for s in 0..=4 {
        for k in 0..=s {
            out[index(s - k, k)] = 2.0 * area * fact[4 - s] * fact[s - k] * fact[k] / 720.0;
        }
    }
    out
}

/// The moments of degrees 3 and 2 from those of degree 4 (the first 15 of `m4`), by Σλ = 1, in
/// the kernels' order of additions (penalized.wgsl in f64, bodies.wgsl in f32).
pub fn lower_twice<T: Copy + Default + std::ops::Add<Output = T>>(m4: &[T]) -> ([T; 10], [T; 6]) {
    let m3 = lower(m4, 4);
    let m2 = lower(&m3, 3);
    (m3.try_into().unwrap_or_else(|_| unreachable!("10 moments of degree 3")), m2.try_into().unwrap_or_else(|_| unreachable!("6 moments of degree 2")))
}

/// The moments of degree `degree − 1` from those of `degree`, by Σλ = 1.
pub fn lower<T: Copy + Default + std::ops::Add<Output = T>>(m: &[T], degree: usize) -> Vec<T> {
    let n = degree * (degree + 1) / 2;
    let mut out = vec![T::default(); n];
    for s in 0..degree {
        for k in 0..=s {
            let j = s - k;
            out[index(j, k)] = m[index(j, k)] + m[index(j + 1, k)] + m[index(j, k + 1)];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::quadrature::RULE7;

    /// The closed form equals the 7-point rule (exact to degree 5), and lowering the degree-4
    /// moments gives the rule's moments of each lower degree.
    #[test]
    fn whole_element_moments_and_their_lowering_match_the_rule() {
        let area = 0.37;
        let by_rule = |degree: usize| -> Vec<f64> {
            let mut m = vec![0.0; (degree + 1) * (degree + 2) / 2];
            for (l, w) in RULE7 {
                for s in 0..=degree {
                    for k in 0..=s {
                        m[index(s - k, k)] += w * area * l[0].powi((degree - s) as i32) * l[1].powi((s - k) as i32) * l[2].powi(k as i32);
                    }
                }
            }
            m
        };
        let m4 = whole_element(area);
        let rule4 = by_rule(4);
        assert!(m4.iter().zip(&rule4).all(|(a, b)| (a - b).abs() < 4e-15 * area), "{m4:?} vs {rule4:?}");
        let mut m = m4.to_vec();
        for degree in (1..=4).rev() {
            m = lower(&m, degree);
            let want = by_rule(degree - 1);
            assert!(m.iter().zip(&want).all(|(a, b)| (a - b).abs() < 4e-15 * area), "degree {}: {m:?} vs {want:?}", degree - 1);
        }
        assert!((m[0] - area).abs() < 1e-15);
    }

    /// The tables' quadratics and derivatives are the P2 basis and its λ-derivatives.
    #[test]
    fn the_tables_are_the_p2_basis() {
        let l = [0.2, 0.3, 0.5];
        let mono = monomials(l);
        let quad: Vec<f64> = (0..6).map(|p| l[0].powi((2 - EXPONENTS[p][0] - EXPONENTS[p][1]) as i32) * l[1].powi(EXPONENTS[p][0] as i32) * l[2].powi(EXPONENTS[p][1] as i32)).collect();
        let n = crate::fem::basis::p2_values(l);
        for a in 0..6 {
            let v: f64 = (0..6).map(|p| P2_QUADRATIC[a][p] * quad[p]).sum();
            assert!((v - n[a]).abs() < 1e-15, "N_{a}: {v} vs {}", n[a]);
            for b in 0..6 {
                let prod: f64 = (0..6).flat_map(|p| (0..6).map(move |q| (p, q))).map(|(p, q)| P2_QUADRATIC[a][p] * P2_QUADRATIC[b][q] * mono[product(p, q)]).sum();
                assert!((prod - n[a] * n[b]).abs() < 1e-15);
            }
        }
        // ∂N_a/∂λ_k by central differences in λ_k (the formula, not the constraint Σλ = 1).
        let p2 = |l: [f64; 3]| [l[0] * (2.0 * l[0] - 1.0), l[1] * (2.0 * l[1] - 1.0), l[2] * (2.0 * l[2] - 1.0), 4.0 * l[0] * l[1], 4.0 * l[1] * l[2], 4.0 * l[2] * l[0]];
        for k in 0..3 {
            let (mut up, mut down) = (l, l);
            up[k] += 1e-6;
            down[k] -= 1e-6;
            let (nu, nd) = (p2(up), p2(down));
            for a in 0..6 {
                let fd = (nu[a] - nd[a]) / 2e-6;
                let table: f64 = (0..3).map(|x| P2_DERIVATIVE[a][k][x] * l[x]).sum();
                // The table is homogeneous (−1 → −(λ0 + λ1 + λ2)): equal on Σλ = 1.
                assert!((fd - table).abs() < 1e-8, "∂N_{a}/∂λ_{k}: {fd} vs {table}");
            }
        }
    }
}
