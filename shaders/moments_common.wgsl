// Shared by penalized.wgsl and bodies.wgsl, which are compiled with this file in front
// (gpu::kernels): the tables of fem::moments, by which a part's moments ∫_T χ λ^β of degree 4
// give the integrals of χ times the P2 basis, its products and its λ-derivatives.
// A monomial (j, k) of λ1, λ2 is numbered s (s + 1) / 2 + k, s = j + k; the six of
// degree ≤ 2 by number; the P2 basis as quadratics over them; ∂N_a/∂λ_k over λ0, λ1, λ2 at
// 9a + 3k (integers, exact in f32).
var<private> EXP_J: array<u32, 6> = array<u32, 6>(0u, 1u, 0u, 2u, 1u, 0u);
var<private> EXP_K: array<u32, 6> = array<u32, 6>(0u, 0u, 1u, 0u, 1u, 2u);
var<private> P2_QUADRATIC: array<f32, 36> = array<f32, 36>(
    1.0, -1.0, -1.0, 0.0, 0.0, 0.0,
    0.0, -1.0, 0.0, 1.0, -1.0, 0.0,
    0.0, 0.0, -1.0, 0.0, -1.0, 1.0,
    0.0, 4.0, 0.0, 0.0, 0.0, 0.0,
    0.0, 0.0, 0.0, 0.0, 4.0, 0.0,
    0.0, 0.0, 4.0, 0.0, 0.0, 0.0);
var<private> P2_DERIVATIVE: array<f32, 54> = array<f32, 54>(
    3.0, -1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    0.0, 0.0, 0.0, -1.0, 3.0, -1.0, 0.0, 0.0, 0.0,
    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, -1.0, 3.0,
    0.0, 4.0, 0.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    0.0, 0.0, 0.0, 0.0, 0.0, 4.0, 0.0, 4.0, 0.0,
    0.0, 0.0, 4.0, 0.0, 0.0, 0.0, 4.0, 0.0, 0.0);

fn monomial(j: u32, k: u32) -> u32 {
    let s = j + k;
    return s * (s + 1u) / 2u + k;
}

fn product(p: u32, q: u32) -> u32 {
    return monomial(EXP_J[p] + EXP_J[q], EXP_K[p] + EXP_K[q]);
}

fn p2_quadratic(a: u32, p: u32) -> f32 {
    return P2_QUADRATIC[6u * a + p];
}

fn p2_derivative(a: u32, k: u32, x: u32) -> f32 {
    return P2_DERIVATIVE[9u * a + 3u * k + x];
}
