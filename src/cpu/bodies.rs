//! The particle stages of the CPU reference: cover, rigid extraction, contact projection,
//! correction of the fluid velocity inside the particles, and motion.

use super::fluid::{bodies, CpuFluid};
use crate::fem::basis::{p2_eval, point};
use crate::fem::moments::MOMENTS;
use crate::fem::Cover;
use crate::mesh::Role;
use crate::particles::contact::{constraints, project, Constraint, WallSegment};
use crate::problem::OutletRule;
use anyhow::Result;

/// An element a particle covers: its index, its moments ∫_T χ λ^β and its corners relative to
/// the particle's centre.
pub type RigidPart = (usize, [f64; MOMENTS], [[f64; 2]; 3]);

/// The fluid's force and torque on a particle over one step, from its momentum balance
/// m (V̂ − Vⁿ)/Δt = F + (m − ρ_f |B|) g and I (ω̂ − ωⁿ)/Δt = T, with V̂, ω̂ the rigid
/// extraction before the contact projection (so no contact force is in F) and the
/// buoyancy-form gravity of the momentum equation (F excludes the hydrostatic part).
pub fn hydrodynamic_load(p: &crate::particles::Particle, v: [f64; 2], omega: f64, dt: f64, rho_f: f64, g: [f64; 2]) -> [f64; 3] {
    let (m, excess) = (p.mass(), p.excess_mass(rho_f));
    let inertia = 0.5 * m * p.radius * p.radius;
    [m * (v[0] - p.v[0]) / dt - excess * g[0], m * (v[1] - p.v[1]) / dt - excess * g[1], inertia * (omega - p.omega) / dt]
}

/// Solves per step the implicit coupling may add (each a triangular solve on the CPU).
const MAX_COUPLING_SOLVES: usize = 25;

impl CpuFluid {
    /// The cover of obstacles and particles at the current positions.
    pub fn cover_particles(&mut self) {
        self.cover_particles_grown(0.0);
    }

    /// The cover of obstacles and of the particles with radii grown by `margin` (m): tables
    /// that hold while each particle moves less than that (gpu::fluid).
    pub fn cover_particles_grown(&mut self, margin: f64) {
        // Where the device covers the particles itself, the host's cover only serves the
        // preconditioners' tables and the clusters, which need each element's covered area
        // (exact at any level): no subdivision.
        let levels = if self.device_cover { 0 } else { self.problem.cut_levels };
        let mut disks = bodies(&self.problem.obstacles, &self.particles);
        disks[self.problem.obstacles.len()..].iter_mut().for_each(|d| d.radius += margin);
        self.cover = Cover::new(&self.space.mesh, &self.locator, &disks, levels);
        self.history.resize(self.cover.total_points(), [0.0; 2]);
    }

    /// V̂_i and ω_i of every particle from the solved field (`extract_rigid`), and each one's
    /// hydrodynamic load over the step.
    pub(super) fn rigid_velocities(&mut self) {
        if self.particles.is_empty() {
            return;
        }
        let acc = self.extract_rigid();
        let (dt, rho_f, g, mass_factor) = (self.problem.dt, self.problem.density, self.problem.gravity, self.mass_factor());
        self.last_hydrodynamic.clear();
        for (p, a) in self.particles.iter_mut().zip(acc) {
            if let Some((v, omega)) = a {
                let mut load = hydrodynamic_load(p, v, omega, dt, rho_f, g);
                // The contact force the solve held (assemble.rs: m ΔV × the mass factor) is not
                // the fluid's.
                if let Some(dv) = self.contact_impulse.get(&p.id) {
                    let m = p.mass();
                    load[0] -= m * mass_factor * dv[0];
                    load[1] -= m * mass_factor * dv[1];
                }
                self.last_hydrodynamic.insert(p.id, load);
                p.v = v;
                p.omega = omega;
            }
        }
    }

    /// Adds the contact forces ρ_p δ_i × (BDF mass factor) of velocity changes `delta` (in the
    /// particles' order) to the assembled load, as `assemble` puts `contact_impulse` in it.
    pub(super) fn add_contact_load(&mut self, delta: &[[f64; 2]]) {
        let n_obstacles = self.problem.obstacles.len() as u32;
        let (nn, mass_factor) = (self.space.n_velocity_nodes(), self.mass_factor());
        for &t in self.cover.covered_elements() {
            let el = self.space.elements[t];
            let (particles, rhs) = (&self.particles, &mut self.assembled_rhs);
            self.cover.for_each_point(t, |q| {
                if q.chi <= 0.0 || q.body < n_obstacles {
                    return;
                }
                let k = (q.body - n_obstacles) as usize;
                let s = q.weight * q.chi * particles[k].density * mass_factor;
                let n = crate::fem::basis::p2_values(q.bary);
                for a in 0..6 {
                    rhs[el[a]] += s * delta[k][0] * n[a];
                    rhs[nn + el[a]] += s * delta[k][1] * n[a];
                }
            });
        }
    }

    /// V̂_i = ∫_B u / |B|, ω_i = ∫_B (x − x_i)^⊥·u / ∫_B |x − x_i|², with the assembly quadrature
    /// (None for a particle the mesh does not see).
    fn extract_rigid(&self) -> Vec<Option<([f64; 2], f64)>> {
        let n_obstacles = self.problem.obstacles.len() as u32;
        let nn = self.space.n_velocity_nodes();
        let mut acc = vec![[0.0f64; 5]; self.particles.len()];
        for &t in self.cover.covered_elements() {
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let el = self.space.elements[t];
            let (ux, uy) = (el.map(|a| self.x[a]), el.map(|a| self.x[nn + a]));
            self.cover.for_each_point(t, |q| {
                if q.chi <= 0.0 || q.body < n_obstacles {
                    return;
                }
                let k = (q.body - n_obstacles) as usize;
                let c = self.particles[k].x;
                let x = point(&v, q.bary);
                let u = [p2_eval(q.bary, &ux), p2_eval(q.bary, &uy)];
                let r = self.space.mesh.offset(x, c);
                let w = q.weight * q.chi;
                acc[k][0] += w * u[0];
                acc[k][1] += w * u[1];
                acc[k][2] += w;
                acc[k][3] += w * (-r[1] * u[0] + r[0] * u[1]);
                acc[k][4] += w * (r[0] * r[0] + r[1] * r[1]);
            });
        }
        acc.into_iter().map(|a| (a[2] > 0.0).then(|| ([a[0] / a[2], a[1] / a[2]], a[3] / a[4]))).collect()
    }

    /// What rigid extraction integrates, per particle: each element it covers, with its
    /// moments ∫_T χ λ^β (fem::moments) and its corners relative to the particle's centre.
    pub fn rigid_parts(&self) -> Vec<Vec<RigidPart>> {
        let n_obstacles = self.problem.obstacles.len() as u32;
        let mesh = &self.space.mesh;
        let mut out = vec![Vec::new(); self.particles.len()];
        let mut by_body = Vec::new();
        for &t in self.cover.covered_elements() {
            self.cover.body_moments(t, &mut by_body);
            for &(b, m) in by_body.iter().filter(|e| e.0 >= n_obstacles) {
                let k = (b - n_obstacles) as usize;
                let c = self.particles[k].x;
                out[k].push((t, m, mesh.triangles[t].map(|i| mesh.offset(mesh.points[i], c))));
            }
        }
        out
    }

    /// Largest |D(u)| at the quadrature points of elements wholly inside particle k (1/s).
    pub fn rigidity_residual(&self, k: usize) -> f64 {
        use crate::fem::basis::{bary_gradients, p2_gradients};
        let body = (self.problem.obstacles.len() + k) as u32;
        let nn = self.space.n_velocity_nodes();
        let mut worst: f64 = 0.0;
        for &t in self.cover.covered_elements() {
            if self.cover.is_cut(t) {
                continue;
            }
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let (g, _) = bary_gradients(&v);
            let el = self.space.elements[t];
            self.cover.for_each_point(t, |q| {
                if q.body != body {
                    return;
                }
                let d = p2_gradients(q.bary, &g);
                let grad = |c: usize, j: usize| (0..6).map(|a| d[a][j] * self.x[c * nn + el[a]]).sum::<f64>();
                let (dxx, dyy, dxy) = (grad(0, 0), grad(1, 1), 0.5 * (grad(0, 1) + grad(1, 0)));
                worst = worst.max((dxx * dxx + dyy * dyy + 2.0 * dxy * dxy).sqrt());
            });
        }
        worst
    }

    /// Largest |D(u)| at the quadrature points of elements no body covers (1/s): the scale the
    /// rigidity residual is measured against.
    pub fn max_strain_outside(&self) -> f64 {
        use crate::fem::basis::{bary_gradients, p2_gradients};
        let nn = self.space.n_velocity_nodes();
        let mut worst: f64 = 0.0;
        for t in (0..self.space.mesh.triangles.len()).filter(|&t| !self.cover.is_covered(t)) {
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let (g, _) = bary_gradients(&v);
            let el = self.space.elements[t];
            self.cover.for_each_point(t, |q| {
                let d = p2_gradients(q.bary, &g);
                let grad = |c: usize, j: usize| (0..6).map(|a| d[a][j] * self.x[c * nn + el[a]]).sum::<f64>();
                let (dxx, dyy, dxy) = (grad(0, 0), grad(1, 1), 0.5 * (grad(0, 1) + grad(1, 0)));
                worst = worst.max((dxx * dxx + dyy * dyy + 2.0 * dxy * dxy).sqrt());
            });
        }
        worst
    }

    /// Walls (and the inlet) as segments, and the fixed obstacles, for the contact constraints.
    pub fn contact_geometry(&self) -> (Vec<WallSegment>, Vec<([f64; 2], f64)>) {
        let m = &self.space.mesh;
        let walls = m.boundary.iter().filter(|e| matches!(e.role, Role::Wall | Role::Inlet | Role::Obstacle)).map(|e| WallSegment { a: m.points[e.v[0]], b: m.points[e.v[1]] }).collect();
        let fixed = self.problem.obstacles.iter().map(|d| (d.center, d.radius)).collect();
        (walls, fixed)
    }

    /// Projects V̂ onto the admissible velocities, warm-starting λ from the previous step.
    pub(super) fn project_contacts(&mut self) -> Result<()> {
        if self.particles.is_empty() {
            return Ok(());
        }
        let dt = self.problem.dt;
        let settings = self.problem.contact;
        let r_min = self.particles.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
        let v_max = self.particles.iter().map(|p| p.v[0].hypot(p.v[1])).fold(0.0, f64::max);
        let margin = 2.0 * dt * v_max + settings.safety * r_min;
        let (walls, fixed) = self.contact_geometry();
        let cs = match self.space.mesh.period {
            Some(l) => periodic_constraints(&self.particles, &walls, &fixed, margin, l),
            None => constraints(&self.particles, &walls, &fixed, margin),
        };
        let key = |c: &Constraint| -> (usize, usize) {
            match c.j {
                Some(j) => (self.particles[c.i].id, self.particles[j].id),
                // Walls by the direction of their normal, in 64 sectors.
                None => (self.particles[c.i].id, usize::MAX - ((c.n[1].atan2(c.n[0]) / std::f64::consts::TAU + 0.5) * 64.0) as usize),
            }
        };
        let keys: Vec<(usize, usize)> = cs.iter().map(key).collect();
        let mut lambda: Vec<f64> = keys.iter().map(|k| self.contact_multipliers.get(k).copied().unwrap_or(0.0)).collect();
        let masses: Vec<f64> = self.particles.iter().map(|p| p.mass()).collect();
        // The velocities without the contact force the solve already held (none when explicit).
        let lagged: Vec<[f64; 2]> = self.particles.iter().map(|p| self.contact_impulse.get(&p.id).copied().unwrap_or([0.0; 2])).collect();
        let mut free: Vec<[f64; 2]> = self.particles.iter().zip(&lagged).map(|(p, d)| [p.v[0] - d[0], p.v[1] - d[1]]).collect();
        let mut v = free.clone();
        let mut report = project(&cs, &masses, dt, &mut v, &mut lambda, settings.tolerance * r_min, settings.max_iter, settings.method);
        if !report.converged {
            return Err(report.not_converged(self.step, self.t, r_min));
        }
        if settings.implicit {
            // The projection's velocity change as a force in the solve, until the solved
            // particles move as the projection has them: a fixed point on the impulse ΔV,
            // ΔV ← ΔV + ω (V − V̂), with Aitken's relaxation ω (the solve passes only part of a
            // force on to a particle that the fluid or a wall holds back).
            let tol = settings.tolerance * r_min / dt;
            let mut impulse = lagged.clone();
            let mut solved: Vec<[f64; 2]> = self.particles.iter().map(|p| p.v).collect();
            let (mut omega, mut last_defect): (f64, Option<Vec<[f64; 2]>>) = (1.0, None);
            for _ in 0..MAX_COUPLING_SOLVES {
                let defect: Vec<[f64; 2]> = v.iter().zip(&solved).map(|(a, b)| [a[0] - b[0], a[1] - b[1]]).collect();
                let change = defect.iter().map(|d| d[0].hypot(d[1])).fold(0.0, crate::compare::nan_max);
                if change <= tol {
                    break;
                }
                if let Some(last) = &last_defect {
                    let (mut num, mut den) = (0.0, 0.0);
                    for (d, l) in defect.iter().zip(last) {
                        let r = [d[0] - l[0], d[1] - l[1]];
                        num += l[0] * r[0] + l[1] * r[1];
                        den += r[0] * r[0] + r[1] * r[1];
                    }
                    if den > 0.0 {
                        omega = (-omega * num / den).clamp(0.1, 50.0);
                    }
                }
                let delta: Vec<[f64; 2]> = defect.iter().map(|d| [omega * d[0], omega * d[1]]).collect();
                impulse.iter_mut().zip(&delta).for_each(|(i, d)| *i = [i[0] + d[0], i[1] + d[1]]);
                self.contact_impulse = self.particles.iter().zip(&impulse).map(|(p, d)| (p.id, *d)).collect();
                self.solve_with_contact_forces(&delta)?;
                solved = self.extract_rigid().iter().zip(&solved).map(|(s, old)| s.map_or(*old, |(vh, _)| vh)).collect();
                free = solved.iter().zip(&impulse).map(|(vh, d)| [vh[0] - d[0], vh[1] - d[1]]).collect();
                v.clone_from(&free);
                report = project(&cs, &masses, dt, &mut v, &mut lambda, settings.tolerance * r_min, settings.max_iter, settings.method);
                if !report.converged {
                    return Err(report.not_converged(self.step, self.t, r_min));
                }
                last_defect = Some(defect);
            }
            // The force the next step's solve starts from: this projection's.
            self.contact_impulse = self.particles.iter().zip(v.iter().zip(&free)).map(|(p, (a, b))| (p.id, [a[0] - b[0], a[1] - b[1]])).filter(|(_, d)| *d != [0.0; 2]).collect();
        }
        self.contact_multipliers = keys.iter().zip(&lambda).filter(|(_, l)| **l > 0.0).map(|(k, l)| (*k, *l)).collect();
        for (p, vi) in self.particles.iter_mut().zip(v) {
            p.v = vi;
        }
        self.last_contact = report;
        Ok(())
    }

    /// Sets the fluid velocity at the P2 nodes inside each particle to its rigid motion.
    pub(super) fn impose_rigid_motion(&mut self) {
        let nn = self.space.n_velocity_nodes();
        let mesh = &self.space.mesh;
        let shifts: Vec<f64> = match mesh.period {
            Some(l) => vec![0.0, l, -l],
            None => vec![0.0],
        };
        for p in &self.particles {
            let r = p.radius;
            for s in &shifts {
                let c = [p.x[0] + s, p.x[1]];
                for t in self.locator.triangles_in_box([c[0] - r, c[1] - r], [c[0] + r, c[1] + r]) {
                    for &a in &self.space.elements[t] {
                        // The node's periodic offset from the centre, so x = 0 and x = L agree.
                        let d = mesh.offset(self.space.nodes[a], p.x);
                        if d[0] * d[0] + d[1] * d[1] < r * r {
                            let u = p.rigid_velocity([p.x[0] + d[0], p.x[1] + d[1]]);
                            self.x[a] = u[0];
                            self.x[nn + a] = u[1];
                        }
                    }
                }
            }
        }
    }

    /// Where a particle is removed: the smallest x of the outlet, if there is one.
    pub fn outlet_x(&self) -> Option<f64> {
        let m = &self.space.mesh;
        m.boundary.iter().filter(|e| e.role == Role::Outlet).flat_map(|e| e.v.map(|i| m.points[i][0])).reduce(f64::min)
    }

    /// Where a re-injected particle comes back: the largest x of the inlet, else the domain's
    /// left end.
    pub fn inlet_x(&self) -> f64 {
        let m = &self.space.mesh;
        m.boundary.iter().filter(|e| e.role == Role::Inlet).flat_map(|e| e.v.map(|i| m.points[i][0])).reduce(f64::max).unwrap_or(m.bounds().0[0])
    }

    /// x += Δt V, θ += Δt ω; a particle whose centre passes the outlet is removed or re-injected.
    pub(super) fn advance_particles(&mut self) {
        let dt = self.problem.dt;
        let m = &self.space.mesh;
        for p in &mut self.particles {
            p.x = m.wrap([p.x[0] + dt * p.v[0], p.x[1] + dt * p.v[1]]);
            p.theta += dt * p.omega;
        }
        let Some(outlet_x) = self.outlet_x() else { return };
        let inlet_x = self.inlet_x();
        let mut k = 0;
        while k < self.particles.len() {
            if self.particles[k].x[0] <= outlet_x {
                k += 1;
                continue;
            }
            let mut p = self.particles[k];
            self.removed.push((p.id, self.step, self.t));
            if self.problem.outlet == OutletRule::Reinject {
                p.x[0] = inlet_x + 1.05 * p.radius;
                p.v = [0.0; 2];
                p.omega = 0.0;
                let free = self.particles.iter().enumerate().all(|(j, q)| j == k || (q.x[0] - p.x[0]).hypot(q.x[1] - p.x[1]) > q.radius + p.radius);
                if free {
                    self.particles[k] = p;
                    k += 1;
                    continue;
                }
            }
            self.particles.remove(k);
        }
    }
}

/// Constraints in an x-periodic channel: particles near either end get images shifted by ∓L,
/// pairs with an image are mapped back to the particle, and each pair is kept once.
fn periodic_constraints(particles: &[crate::particles::Particle], walls: &[WallSegment], fixed: &[([f64; 2], f64)], margin: f64, length: f64) -> Vec<Constraint> {
    let n = particles.len();
    let reach = 2.0 * particles.iter().map(|p| p.radius).fold(0.0, f64::max) + margin;
    let mut all = particles.to_vec();
    let mut origin: Vec<usize> = (0..n).collect();
    for (i, p) in particles.iter().enumerate() {
        for shift in [length, -length] {
            let x = p.x[0] + shift;
            if x > -reach && x < length + reach {
                let mut q = *p;
                q.x[0] = x;
                all.push(q);
                origin.push(i);
            }
        }
    }
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    for c in constraints(&all, walls, fixed, margin) {
        if c.i >= n && c.j.is_none_or(|j| j >= n) {
            continue;
        }
        let (i, j) = (origin[c.i], c.j.map(|j| origin[j]));
        if j == Some(i) {
            continue;
        }
        let Some(j) = j else { continue };
        // A pair across the ends shows up from both sides: keep it once.
        if seen.insert((i.min(j), i.max(j))) {
            out.push(Constraint { i, j: Some(j), gap: c.gap, n: c.n });
        }
    }
    // Walls: from the particles themselves (the walls span the period). Fixed obstacles: from
    // the nearest image of each particle (one across the ends is nearer through them).
    out.extend(constraints(particles, walls, &[], margin).into_iter().filter(|c| c.j.is_none()));
    for obstacle in fixed {
        let nearest: Vec<crate::particles::Particle> =
            particles.iter().map(|p| crate::particles::Particle { x: [obstacle.0[0] + crate::mesh::periodic_dx(p.x[0] - obstacle.0[0], length), p.x[1]], ..*p }).collect();
        out.extend(constraints(&nearest, &[], std::slice::from_ref(obstacle), margin).into_iter().filter(|c| c.j.is_none()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::periodic_constraints;
    use crate::particles::Particle;

    #[test]
    fn a_fixed_obstacle_is_met_across_the_periodic_ends() {
        let disk = Particle { id: 0, x: [0.02, 0.5], theta: 0.0, v: [0.0; 2], omega: 0.0, radius: 0.05, density: 1.0 };
        // The obstacle at x = 0.9 is 0.12 away through x = 0 ≡ 1, 0.88 the other way.
        let cs = periodic_constraints(&[disk], &[], &[([0.9, 0.5], 0.05)], 0.05, 1.0);
        assert_eq!(cs.len(), 1, "{cs:?}");
        assert!((cs[0].gap - (0.12 - 0.1)).abs() < 1e-12 && cs[0].j.is_none(), "{:?}", cs[0]);
        assert!(cs[0].n[0] > 0.99, "the normal points from the obstacle through the ends: {:?}", cs[0].n);
    }

    #[test]
    fn pairs_across_the_periodic_ends_are_found_once() {
        let disk = |id, x: f64| Particle { id, x: [x, 0.5], theta: 0.0, v: [0.0; 2], omega: 0.0, radius: 0.1, density: 1.0 };
        // Disks 0 and 1 are 0.17 apart across x = 0 ≡ 1 (overlapping by 0.03); disk 2 is far.
        let ps = [disk(0, 0.05), disk(1, 0.88), disk(2, 0.5)];
        let cs = periodic_constraints(&ps, &[], &[], 0.05, 1.0);
        assert_eq!(cs.len(), 1, "{cs:?}");
        let c = cs[0];
        assert!((c.gap - (0.17 - 0.2)).abs() < 1e-12, "gap {}", c.gap);
        // The normal points from i to the nearest image of j.
        let (i, j) = (c.i, c.j.unwrap());
        let dx = ps[j].x[0] - ps[i].x[0];
        let image = dx - dx.round();
        assert!(c.n[0] * image > 0.0 && (c.n[0].abs() - 1.0).abs() < 1e-12);
    }
}
