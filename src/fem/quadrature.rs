//! Triangle quadrature in barycentric coordinates.

/// Radon's 7-point rule, exact to degree 5; weights sum to one (multiply by the area).
pub const RULE7: [([f64; 3], f64); 7] = {
    const A1: f64 = 0.059_715_871_789_770;
    const B1: f64 = 0.470_142_064_105_115;
    const W1: f64 = 0.132_394_152_788_506;
    const A2: f64 = 0.797_426_985_353_087;
    const B2: f64 = 0.101_286_507_323_456;
    const W2: f64 = 0.125_939_180_544_827;
    [([1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0], 0.225), ([A1, B1, B1], W1), ([B1, A1, B1], W1), ([B1, B1, A1], W1), ([A2, B2, B2], W2), ([B2, A2, B2], W2), ([B2, B2, A2], W2)]
};

#[cfg(test)]
mod tests {
    use super::*;

    /// ∫_T λ0^a λ1^b λ2^c = 2|T| a! b! c! / (a+b+c+2)!
    #[test]
    fn rule7_is_exact_to_degree_5() {
        let fact = |n: u32| (1..=n).product::<u32>().max(1) as f64;
        for a in 0..=5u32 {
            for b in 0..=(5 - a) {
                let c = 5 - a - b;
                let exact = 2.0 * fact(a) * fact(b) * fact(c) / fact(a + b + c + 2);
                let q: f64 = RULE7.iter().map(|(l, w)| w * l[0].powi(a as i32) * l[1].powi(b as i32) * l[2].powi(c as i32)).sum();
                assert!((q - exact).abs() < 1e-14, "{a} {b} {c}: {q} vs {exact}");
            }
        }
    }
}
