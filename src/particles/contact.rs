//! Maury's contact projection: the mass-weighted projection of the a-priori velocities V̂ onto
//! the linearized admissible set {V : D_k + Δt G_k·V ≥ 0}, solved in the dual by Uzawa (or its
//! Nesterov-accelerated variant) with a step size that provably converges.

use super::broad_phase::candidate_pairs;
use super::Particle;

/// One linearized non-overlap constraint: D + Δt (n·(V_j − V_i)) ≥ 0 for a pair, or
/// D + Δt n·V_i ≥ 0 against a wall (n the wall's inward normal).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Constraint {
    pub i: usize,
    /// The second particle, or None for a wall.
    pub j: Option<usize>,
    /// Gap D (m).
    pub gap: f64,
    /// Unit normal from i towards j (pairs) or into the domain (walls).
    pub n: [f64; 2],
}

/// A straight wall segment the particles must stay clear of.
#[derive(Clone, Copy, Debug)]
pub struct WallSegment {
    pub a: [f64; 2],
    pub b: [f64; 2],
}

impl Constraint {
    /// G·V: the rate of change of the gap.
    fn rate(&self, v: &[[f64; 2]]) -> f64 {
        match self.j {
            Some(j) => self.n[0] * (v[j][0] - v[self.i][0]) + self.n[1] * (v[j][1] - v[self.i][1]),
            None => self.n[0] * v[self.i][0] + self.n[1] * v[self.i][1],
        }
    }
}

/// Pair constraints from the broad phase, wall constraints and constraints against fixed disks
/// (centre, radius), for gaps below `margin`.
pub fn constraints(particles: &[Particle], walls: &[WallSegment], fixed: &[([f64; 2], f64)], margin: f64) -> Vec<Constraint> {
    let mut out = Vec::new();
    for (i, j) in candidate_pairs(particles, margin) {
        let (p, q) = (&particles[i], &particles[j]);
        let d = [q.x[0] - p.x[0], q.x[1] - p.x[1]];
        let len = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-300);
        out.push(Constraint { i, j: Some(j), gap: len - p.radius - q.radius, n: [d[0] / len, d[1] / len] });
    }
    for (i, p) in particles.iter().enumerate() {
        let mut mine: Vec<Constraint> = Vec::new();
        for w in walls {
            let e = [w.b[0] - w.a[0], w.b[1] - w.a[1]];
            let s = (((p.x[0] - w.a[0]) * e[0] + (p.x[1] - w.a[1]) * e[1]) / (e[0] * e[0] + e[1] * e[1])).clamp(0.0, 1.0);
            let c = [w.a[0] + s * e[0], w.a[1] + s * e[1]];
            let d = [p.x[0] - c[0], p.x[1] - c[1]];
            let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
            if dist - p.radius >= margin || dist < 1e-300 {
                continue;
            }
            let n = [d[0] / dist, d[1] / dist];
            // Collinear segments of one wall give the same plane: keep the nearest.
            if let Some(k) = mine.iter().position(|m| m.n[0] * n[0] + m.n[1] * n[1] > 0.999) {
                if dist - p.radius < mine[k].gap {
                    mine[k] = Constraint { i, j: None, gap: dist - p.radius, n };
                }
                continue;
            }
            mine.push(Constraint { i, j: None, gap: dist - p.radius, n });
        }
        out.extend(mine);
        for (c, r) in fixed {
            let d = [p.x[0] - c[0], p.x[1] - c[1]];
            let dist = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-300);
            if dist - r - p.radius < margin {
                out.push(Constraint { i, j: None, gap: dist - r - p.radius, n: [d[0] / dist, d[1] / dist] });
            }
        }
    }
    out
}

/// V = V̂ + Δt M⁻¹ Gᵀ λ, written into `out`.
pub fn apply_multipliers(constraints: &[Constraint], masses: &[f64], dt: f64, v_hat: &[[f64; 2]], lambda: &[f64], out: &mut [[f64; 2]]) {
    out.copy_from_slice(v_hat);
    for (c, &l) in constraints.iter().zip(lambda) {
        if l == 0.0 {
            continue;
        }
        let s = dt * l;
        match c.j {
            Some(j) => {
                out[c.i][0] -= s * c.n[0] / masses[c.i];
                out[c.i][1] -= s * c.n[1] / masses[c.i];
                out[j][0] += s * c.n[0] / masses[j];
                out[j][1] += s * c.n[1] / masses[j];
            }
            None => {
                out[c.i][0] += s * c.n[0] / masses[c.i];
                out[c.i][1] += s * c.n[1] / masses[c.i];
            }
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    Uzawa,
    /// Nesterov-accelerated projected gradient on the dual, with gradient restart.
    Nesterov,
}

#[derive(Clone, Debug, Default)]
pub struct ProjectionReport {
    pub iterations: usize,
    /// Largest violation max(0, −(D + Δt G·V)) at the end (m).
    pub max_violation: f64,
    /// Constraints ending with λ > 0.
    pub active: usize,
    pub constraints: usize,
    pub converged: bool,
}

impl ProjectionReport {
    /// The error that stops a run whose projection missed its tolerance.
    pub fn not_converged(&self, step: usize, t: f64, r_min: f64) -> anyhow::Error {
        anyhow::anyhow!(
            "step {step}, t = {t:.6e} s, stage contact: the projection did not converge in {} iterations (largest violation {:.3e} m = {:.2e} R_min, {} constraints)",
            self.iterations,
            self.max_violation,
            self.max_violation / r_min,
            self.constraints
        )
    }
}

/// Projects `v` (a-priori velocities, overwritten) with multipliers `lambda` (warm start in,
/// result out; one per constraint). Stops when the largest violation and the largest
/// complementarity defect (|D + Δt G·V| where λ > 0) fall below `tol`.
#[allow(clippy::too_many_arguments)] // one argument per binding or setting, as the kernels take them
pub fn project(constraints: &[Constraint], masses: &[f64], dt: f64, v: &mut [[f64; 2]], lambda: &mut [f64], tol: f64, max_iter: usize, method: Method) -> ProjectionReport {
    let m = constraints.len();
    let mut report = ProjectionReport { constraints: m, converged: true, ..Default::default() };
    if m == 0 {
        return report;
    }
    let v_hat: Vec<[f64; 2]> = v.to_vec();
    // Gershgorin bound on ‖G M⁻¹ Gᵀ‖: ρ = 1/(Δt² bound) < 2/L guarantees convergence.
    let mut by_particle: Vec<Vec<usize>> = vec![Vec::new(); v.len()];
    for (k, c) in constraints.iter().enumerate() {
        by_particle[c.i].push(k);
        if let Some(j) = c.j {
            by_particle[j].push(k);
        }
    }
    let mut bound: f64 = 0.0;
    for c in constraints {
        let mut row = 0.0;
        for p in std::iter::once(c.i).chain(c.j) {
            // |G_k,p · G_l,p| / m_p ≤ 1/m_p for unit normals.
            row += by_particle[p].len() as f64 / masses[p];
        }
        bound = bound.max(row);
    }
    let rho = 1.0 / (dt * dt * bound);
    let apply = |lam: &[f64], out: &mut [[f64; 2]]| apply_multipliers(constraints, masses, dt, &v_hat, lam, out);
    let residuals = |vv: &[[f64; 2]], lam: &[f64]| -> (f64, f64) {
        let (mut viol, mut comp) = (0.0f64, 0.0f64);
        for (c, &l) in constraints.iter().zip(lam) {
            let g = c.gap + dt * c.rate(vv);
            viol = viol.max(-g);
            if l > 0.0 {
                comp = comp.max(g.abs());
            }
        }
        (viol.max(0.0), comp)
    };
    let mut lam: Vec<f64> = lambda.to_vec();
    let mut prev = lam.clone();
    let mut y = lam.clone();
    let mut t_k = 1.0f64;
    let mut vy = v_hat.clone();
    apply(&lam, v);
    for it in 0..max_iter {
        let (viol, comp) = residuals(v, &lam);
        if viol <= tol && comp <= tol {
            report.iterations = it;
            break;
        }
        report.iterations = it + 1;
        match method {
            Method::Uzawa => {
                for (k, c) in constraints.iter().enumerate() {
                    lam[k] = (lam[k] - rho * (c.gap + dt * c.rate(v))).max(0.0);
                }
                apply(&lam, v);
            }
            Method::Nesterov => {
                apply(&y, &mut vy);
                prev.copy_from_slice(&lam);
                for (k, c) in constraints.iter().enumerate() {
                    lam[k] = (y[k] - rho * (c.gap + dt * c.rate(&vy))).max(0.0);
                }
                // Gradient restart: drop the momentum when it points uphill.
                let uphill: f64 = constraints.iter().enumerate().map(|(k, c)| -(c.gap + dt * c.rate(&vy)) * (lam[k] - prev[k])).sum();
                let t_next = if uphill < 0.0 { 1.0 } else { 0.5 * (1.0 + (1.0 + 4.0 * t_k * t_k).sqrt()) };
                let beta = if uphill < 0.0 { 0.0 } else { (t_k - 1.0) / t_next };
                for k in 0..m {
                    y[k] = (lam[k] + beta * (lam[k] - prev[k])).max(0.0);
                }
                t_k = t_next;
                apply(&lam, v);
            }
        }
    }
    let (viol, comp) = residuals(v, &lam);
    report.max_violation = viol;
    report.converged = viol <= tol && comp <= tol;
    report.active = lam.iter().filter(|&&l| l > 0.0).count();
    lambda.copy_from_slice(&lam);
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disk(id: usize, x: f64, y: f64, vx: f64, vy: f64) -> Particle {
        Particle { id, x: [x, y], theta: 0.0, v: [vx, vy], omega: 0.0, radius: 0.1, density: 1.0 }
    }

    #[test]
    fn two_approaching_disks_stop_at_contact_with_momentum_conserved() {
        let ps = [disk(0, 0.0, 0.0, 1.0, 0.0), disk(1, 0.25, 0.0, -1.0, 0.0)];
        let c = constraints(&ps, &[], &[], 0.5);
        assert_eq!(c.len(), 1);
        let masses: Vec<f64> = ps.iter().map(|p| p.mass()).collect();
        for method in [Method::Uzawa, Method::Nesterov] {
            let mut v: Vec<[f64; 2]> = ps.iter().map(|p| p.v).collect();
            let mut lam = vec![0.0; c.len()];
            let r = project(&c, &masses, 0.1, &mut v, &mut lam, 1e-12, 10_000, method);
            assert!(r.converged, "{method:?}: {r:?}");
            // Gap 0.05 closes exactly in one step: relative velocity −0.5, total momentum zero.
            assert!((v[1][0] - v[0][0] + 0.5).abs() < 1e-10, "{v:?}");
            assert!((v[0][0] + v[1][0]).abs() < 1e-12);
            assert_eq!(r.active, 1);
        }
    }

    #[test]
    fn wall_stops_a_falling_disk() {
        let ps = [disk(0, 0.5, 0.15, 0.3, -2.0)];
        let walls = [WallSegment { a: [0.0, 0.0], b: [0.5, 0.0] }, WallSegment { a: [0.5, 0.0], b: [1.0, 0.0] }];
        let c = constraints(&ps, &walls, &[], 0.5);
        assert_eq!(c.len(), 1, "collinear segments give one constraint");
        let mut v = vec![ps[0].v];
        let mut lam = vec![0.0];
        project(&c, &[ps[0].mass()], 0.1, &mut v, &mut lam, 1e-12, 1000, Method::Uzawa);
        assert!((v[0][1] + 0.5).abs() < 1e-10 && (v[0][0] - 0.3).abs() < 1e-15, "{v:?}");
    }
}
