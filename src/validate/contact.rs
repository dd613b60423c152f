//! `contact-projection`: on dense random configurations, the iterative projections (Uzawa and
//! its Nesterov variant) against the exact solution of the QP, obtained by a primal–dual
//! active-set method whose equality-constrained steps are solved exactly (sparse Cholesky).

use super::Quantity;
use crate::particles::contact::{apply_multipliers, constraints, project, Constraint, Method};
use crate::particles::Particle;
use anyhow::{bail, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// A jittered hexagonal packing of `nx × ny` disks (area fraction about 0.7) with random V̂.
pub fn dense_configuration(nx: usize, ny: usize, seed: u64) -> (Vec<Particle>, Vec<[f64; 2]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut ps = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let x = [i as f64 + 0.5 * (j % 2) as f64 + rng.random_range(-0.02..0.02), j as f64 * 0.866_025_403_784_438_6 + rng.random_range(-0.02..0.02)];
            let radius = rng.random_range(0.42..0.45);
            ps.push(Particle { id: ps.len(), x, theta: 0.0, v: [0.0; 2], omega: 0.0, radius, density: rng.random_range(1.0..3.0) });
        }
    }
    let v = (0..ps.len()).map(|_| [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]).collect();
    (ps, v)
}

/// V = V̂ + Δt M⁻¹ Gᵀ λ.
pub fn velocities(cs: &[Constraint], masses: &[f64], dt: f64, v_hat: &[[f64; 2]], lambda: &[f64]) -> Vec<[f64; 2]> {
    let mut v = v_hat.to_vec();
    apply_multipliers(cs, masses, dt, v_hat, lambda, &mut v);
    v
}

fn gap_after(c: &Constraint, dt: f64, v: &[[f64; 2]]) -> f64 {
    let rate = match c.j {
        Some(j) => c.n[0] * (v[j][0] - v[c.i][0]) + c.n[1] * (v[j][1] - v[c.i][1]),
        None => c.n[0] * v[c.i][0] + c.n[1] * v[c.i][1],
    };
    c.gap + dt * rate
}

/// The exact projection: active-set iterations from `start`, each solving
/// (Δt² G_A M⁻¹ G_Aᵀ) λ_A = −(D_A + Δt G_A V̂) exactly. Returns (λ, rounds).
pub fn exact_projection(cs: &[Constraint], masses: &[f64], dt: f64, v_hat: &[[f64; 2]], start: &[f64]) -> Result<(Vec<f64>, usize)> {
    use faer::linalg::solvers::Solve;
    use faer::sparse::{SparseColMat, Triplet};
    let m = cs.len();
    let mut active: Vec<bool> = start.iter().map(|&l| l > 0.0).collect();
    for round in 1..=50 {
        let idx: Vec<usize> = (0..m).filter(|&k| active[k]).collect();
        let mut by_particle: Vec<Vec<(usize, f64, [f64; 2])>> = vec![Vec::new(); masses.len()];
        for (a, &k) in idx.iter().enumerate() {
            let c = &cs[k];
            by_particle[c.i].push((a, if c.j.is_some() { -1.0 } else { 1.0 }, c.n));
            if let Some(j) = c.j {
                by_particle[j].push((a, 1.0, c.n));
            }
        }
        let mut trips = Vec::new();
        for (p, list) in by_particle.iter().enumerate() {
            for &(a, sa, na) in list {
                for &(b, sb, nb) in list {
                    trips.push(Triplet::new(a, b, dt * dt * sa * sb * (na[0] * nb[0] + na[1] * nb[1]) / masses[p]));
                }
            }
        }
        let mut lambda = vec![0.0; m];
        if !idx.is_empty() {
            let k_mat = SparseColMat::<usize, f64>::try_new_from_triplets(idx.len(), idx.len(), &trips).map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let mut rhs: Vec<f64> = idx.iter().map(|&k| -gap_after(&cs[k], dt, v_hat)).collect();
            let llt = k_mat.sp_cholesky(faer::Side::Lower).map_err(|e| anyhow::anyhow!("active constraints are dependent: {e:?}"))?;
            let n = rhs.len();
            llt.solve_in_place(faer::MatMut::from_column_major_slice_mut(&mut rhs, n, 1));
            for (a, &k) in idx.iter().enumerate() {
                lambda[k] = rhs[a];
            }
        }
        let v = velocities(cs, masses, dt, v_hat, &lambda);
        let mut changed = false;
        for k in 0..m {
            if active[k] && lambda[k] < 0.0 {
                active[k] = false;
                changed = true;
            } else if !active[k] && gap_after(&cs[k], dt, &v) < -1e-14 {
                active[k] = true;
                changed = true;
            }
        }
        if !changed {
            return Ok((lambda, round));
        }
    }
    bail!("the active-set method did not settle in 50 rounds")
}

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let dt = 0.1;
    let mut worst_v = 0.0f64;
    let mut worst_violation = 0.0f64;
    for seed in [1u64, 2, 3] {
        let (ps, v_hat) = dense_configuration(40, 25, seed);
        let r_min = ps.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
        let v_max = v_hat.iter().map(|v| v[0].hypot(v[1])).fold(0.0, f64::max);
        let cs = constraints(&ps, &[], &[], 2.0 * dt * v_max + 0.1 * r_min);
        let masses: Vec<f64> = ps.iter().map(|p| p.mass()).collect();
        let area: f64 = ps.iter().map(|p| std::f64::consts::PI * p.radius * p.radius).sum::<f64>() / (40.0 * 25.0 * 0.866_025_403_784_438_6);
        let mut results = Vec::new();
        for method in [Method::Uzawa, Method::Nesterov] {
            let mut v = v_hat.clone();
            let mut lambda = vec![0.0; cs.len()];
            let t0 = Instant::now();
            let r = project(&cs, &masses, dt, &mut v, &mut lambda, 1e-10 * r_min, 2_000_000, method);
            results.push((method, r, v, lambda, t0.elapsed().as_secs_f64()));
        }
        let (lambda_exact, rounds) = exact_projection(&cs, &masses, dt, &v_hat, &results[1].3)?;
        let v_exact = velocities(&cs, &masses, dt, &v_hat, &lambda_exact);
        let norm = v_exact.iter().map(|v| v[0] * v[0] + v[1] * v[1]).sum::<f64>().sqrt();
        for (method, r, v, _, secs) in &results {
            let diff = v.iter().zip(&v_exact).map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sum::<f64>().sqrt() / norm;
            let violation = cs.iter().map(|c| -gap_after(c, dt, v)).fold(0.0, crate::compare::nan_max) / r_min;
            worst_v = crate::compare::nan_max(worst_v, diff);
            worst_violation = crate::compare::nan_max(worst_violation, violation);
            notes.push(format!(
                "seed {seed}: {} disks, area fraction {area:.2}, {} constraints, {} active; {method:?}: {} iterations in {secs:.2} s, |V − V_exact|/|V_exact| = {diff:.2e}, violation {violation:.2e} R",
                ps.len(),
                cs.len(),
                lambda_exact.iter().filter(|&&l| l > 0.0).count(),
                r.iterations
            ));
        }
        notes.push(format!("seed {seed}: exact active-set solution in {rounds} rounds"));
    }
    q.push(Quantity { name: "max |V − V_exact|/|V_exact|".into(), value: worst_v, reference: 0.0, rel_error: worst_v, tolerance: 1e-6, passed: worst_v <= 1e-6 });
    q.push(Quantity { name: "max violation / R".into(), value: worst_violation, reference: 0.0, rel_error: worst_violation, tolerance: 1e-9, passed: worst_violation <= 1e-9 });
    Ok(())
}
