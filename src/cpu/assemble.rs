//! Assembly of the step matrix and right-hand side into the fixed CSR pattern.
//!
//! Bodies 0..n_obstacles of the cover are fixed obstacles (velocity penalty); the rest are
//! particles (density ρ_i, rigidity penalty η_in = max(μ, ρ_i h²/Δt)/ε on D(u), buoyancy
//! (ρ_i − ρ_f) g). With moving particles, only elements a particle covers now or covered at the
//! previous step are re-assembled; the rest of the matrix is the stored particle-free one.

use super::fluid::CpuFluid;
use crate::fem::basis::{bary_gradients, p2_gradients, p2_values, point};
use crate::fem::element::{element_system, Convection, LocalMatrix, PointCoefficients};
use crate::fem::Cover;
use crate::problem::CutPenalty;

/// Elements whose local systems are computed together across threads before they are summed
/// (1.8 KB each).
pub(super) const ASSEMBLY_BATCH: usize = 8192;

/// Per-body accumulators of the mean-form penalty on one cut element.
#[derive(Clone, Copy, Default)]
struct CutMoments {
    body: u32,
    area: f64,
    /// ∫_{B∩T} N_a (velocity penalty).
    values: [f64; 6],
    /// ∫_{B∩T} ∇N_a (rigidity penalty).
    gradients: [[f64; 2]; 6],
}

impl CpuFluid {
    /// Assembles the right-hand side, and the whole matrix when `with_matrix`. With
    /// `newton_about` the steady convection is linearized (Newton) about that field.
    pub(super) fn assemble_system(&mut self, with_matrix: bool, newton_about: Option<&[f64]>) {
        if with_matrix {
            self.assembled.iter_mut().for_each(|v| *v = 0.0);
        }
        self.assembled_rhs.iter_mut().for_each(|v| *v = 0.0);
        // Local systems of a batch of elements on all threads, then summed in element order:
        // the same values as one thread gives, on any machine.
        let nt = self.space.mesh.triangles.len();
        for first in (0..nt).step_by(ASSEMBLY_BATCH) {
            let batch: Vec<usize> = (first..(first + ASSEMBLY_BATCH).min(nt)).collect();
            let locals = self.local_systems(&batch, false, with_matrix, newton_about, true);
            for (&t, (k, f)) in batch.iter().zip(&locals) {
                let dofs = self.space.local_dofs(t);
                for r in 0..15 {
                    self.assembled_rhs[dofs[r]] += f[r];
                }
                if with_matrix {
                    self.scatter_add(t, k);
                }
            }
        }
    }

    /// `local_system` of each element of `elements` (with the particle-free cover when
    /// `particle_free`), computed on all threads.
    pub(super) fn local_systems(&self, elements: &[usize], particle_free: bool, with_matrix: bool, newton_about: Option<&[f64]>, with_load: bool) -> Vec<(LocalMatrix, [f64; 15])> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let cover = if particle_free { &self.obstacle_cover } else { &self.cover };
        let mut out = vec![(LocalMatrix::default(), [0.0; 15]); elements.len()];
        let per_thread = elements.len().div_ceil(threads).max(1);
        std::thread::scope(|s| {
            for (slots, ts) in out.chunks_mut(per_thread).zip(elements.chunks(per_thread)) {
                s.spawn(move || {
                    for (slot, &t) in slots.iter_mut().zip(ts) {
                        *slot = self.local_system(t, cover, with_matrix, newton_about, with_load);
                    }
                });
            }
        });
        out
    }

    pub(super) fn scatter_add(&mut self, t: usize, k: &LocalMatrix) {
        let map = &self.pattern.scatter[225 * t..225 * (t + 1)];
        for r in 0..15 {
            for c in 0..15 {
                self.assembled[map[15 * r + c] as usize] += k[r][c];
            }
        }
    }

    /// The whole matrix with the fixed obstacles only, stored for partial re-assembly.
    pub(super) fn assemble_particle_free_matrix(&mut self) {
        self.assemble_particle_free();
        self.particle_free_values = Some(self.assembled.clone());
        self.previously_covered.clear();
        self.particle_free_local.clear();
        // What a full matrix re-assembly with the particles costs, measured once for the
        // summary; the partial re-assembly that follows gives the same values.
        let t0 = std::time::Instant::now();
        self.assembled.iter_mut().for_each(|v| *v = 0.0);
        for t in 0..self.space.mesh.triangles.len() {
            let (k, _) = self.local_system(t, &self.cover, true, None, false);
            self.scatter_add(t, &k);
        }
        self.full_assembly_seconds = t0.elapsed().as_secs_f64();
    }

    /// Re-assembles the matrix where particles are or were: `values` = stored particle-free
    /// matrix + Σ over covered elements of (local with particles − local without). Restoring
    /// every touched position first keeps the result a function of the current cover alone.
    pub(super) fn reassemble_particle_elements(&mut self, previously_covered: &[usize]) -> usize {
        let t0 = std::time::Instant::now();
        let base = self.particle_free_values.take().expect("particle-free matrix stored");
        let now: Vec<usize> = self.cover.covered_elements().to_vec();
        for &t in previously_covered.iter().chain(&now) {
            for &p in &self.pattern.scatter[225 * t..225 * (t + 1)] {
                self.assembled[p as usize] = base[p as usize];
            }
        }
        self.particle_free_values = Some(base);
        // The particle-free local matrix does not change while Δt does not: cached.
        let missing: Vec<usize> = now.iter().copied().filter(|t| !self.particle_free_local.contains_key(t)).collect();
        for (t, (m, _)) in missing.iter().zip(self.local_systems(&missing, true, true, None, false)) {
            self.particle_free_local.insert(*t, Box::new(m));
        }
        for batch in now.chunks(ASSEMBLY_BATCH) {
            for (&t, (with, _)) in batch.iter().zip(self.local_systems(batch, false, true, None, false)) {
                let without = &self.particle_free_local[&t];
                let mut delta = with;
                for r in 0..15 {
                    for c in 0..15 {
                        delta[r][c] -= without[r][c];
                    }
                }
                self.scatter_add(t, &delta);
            }
        }
        let mut touched: Vec<usize> = previously_covered.iter().chain(&now).copied().collect();
        touched.sort_unstable();
        touched.dedup();
        self.partial_assembly_seconds += t0.elapsed().as_secs_f64();
        self.partial_assemblies += 1;
        touched.len()
    }

    /// Right-hand side only (the matrix is current).
    pub(super) fn assemble_rhs(&mut self) {
        self.assemble_system(false, None);
    }

    /// The right-hand side from the loads of `elements` alone (in increasing order): the whole
    /// load where every other element's vanishes.
    pub(super) fn assemble_rhs_of(&mut self, elements: &[usize]) {
        self.assembled_rhs.iter_mut().for_each(|v| *v = 0.0);
        for batch in elements.chunks(ASSEMBLY_BATCH) {
            for (&t, (_, f)) in batch.iter().zip(self.local_systems(batch, false, false, None, true)) {
                let dofs = self.space.local_dofs(t);
                for r in 0..15 {
                    self.assembled_rhs[dofs[r]] += f[r];
                }
            }
        }
    }

    /// Local matrix and load of element `t` with the bodies of `cover`.
    fn local_system(&self, t: usize, cover: &Cover, with_matrix: bool, newton_about: Option<&[f64]>, with_load: bool) -> (LocalMatrix, [f64; 15]) {
        let pb = &self.problem;
        let n_obstacles = pb.obstacles.len() as u32;
        let mass_factor = self.mass_factor();
        let history_scale = if mass_factor > 0.0 { 1.0 / pb.dt } else { 0.0 };
        let nn = self.space.n_velocity_nodes();
        let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
        let h = self.element_size[t];
        let kappa = if cover.is_covered(t) { pb.penalty(h) } else { 0.0 };
        let el = self.space.elements[t];
        let (g, _) = bary_gradients(&v);
        let w_nodes = newton_about.map(|w| (el.map(|a| w[a]), el.map(|a| w[nn + a])));
        let mean_form = with_matrix && cover.is_cut(t) && pb.cut_penalty == CutPenalty::Mean;
        let mut moments: Vec<CutMoments> = Vec::new();
        let mut pts = Vec::with_capacity(64);
        let mut q = cover.offsets[t];
        cover.for_each_point(t, |qp| {
            let x = point(&v, qp.bary);
            let mut c = PointCoefficients { mass: pb.density * mass_factor, mu: pb.viscosity, ..Default::default() };
            let mut rho = pb.density;
            if qp.chi > 0.0 {
                if mean_form {
                    let m = match moments.iter().position(|m| m.body == qp.body) {
                        Some(k) => k,
                        None => {
                            moments.push(CutMoments { body: qp.body, ..Default::default() });
                            moments.len() - 1
                        }
                    };
                    let (n, d) = (p2_values(qp.bary), p2_gradients(qp.bary, &g));
                    let m = &mut moments[m];
                    m.area += qp.weight * qp.chi;
                    for a in 0..6 {
                        m.values[a] += qp.weight * qp.chi * n[a];
                        m.gradients[a][0] += qp.weight * qp.chi * d[a][0];
                        m.gradients[a][1] += qp.weight * qp.chi * d[a][1];
                    }
                }
                if qp.body < n_obstacles {
                    if !mean_form {
                        c.mass += kappa * qp.chi;
                    }
                } else {
                    let p = &self.particles[(qp.body - n_obstacles) as usize];
                    rho += qp.chi * (p.density - pb.density);
                    c.mass += qp.chi * (p.density - pb.density) * mass_factor;
                    if !mean_form {
                        c.excess += qp.chi * self.rigidity_penalty(p.density, h);
                    }
                    c.load[0] += qp.chi * (p.density - pb.density) * pb.gravity[0];
                    c.load[1] += qp.chi * (p.density - pb.density) * pb.gravity[1];
                    if let Some(dv) = self.contact_impulse.get(&p.id) {
                        c.load[0] += qp.chi * p.density * mass_factor * dv[0];
                        c.load[1] += qp.chi * p.density * mass_factor * dv[1];
                    }
                }
            }
            if let Some(eta) = &pb.viscosity_field {
                c.excess += eta(x) - pb.viscosity;
            }
            if with_load {
                if let Some(f) = &pb.body_force {
                    let fx = f(x, self.t);
                    c.load[0] += fx[0];
                    c.load[1] += fx[1];
                }
                if history_scale > 0.0 {
                    let hq = self.history[q];
                    c.load[0] += rho * history_scale * hq[0];
                    c.load[1] += rho * history_scale * hq[1];
                }
            } else {
                c.load = [0.0; 2];
            }
            if let Some((wx, wy)) = &w_nodes {
                let n = p2_values(qp.bary);
                let d = p2_gradients(qp.bary, &g);
                let w = [(0..6).map(|a| n[a] * wx[a]).sum::<f64>(), (0..6).map(|a| n[a] * wy[a]).sum::<f64>()];
                let gw = [
                    [(0..6).map(|a| d[a][0] * wx[a]).sum::<f64>(), (0..6).map(|a| d[a][1] * wx[a]).sum::<f64>()],
                    [(0..6).map(|a| d[a][0] * wy[a]).sum::<f64>(), (0..6).map(|a| d[a][1] * wy[a]).sum::<f64>()],
                ];
                c.convection = Some(Convection { rho, w, grad_w: gw, newton: true });
                // Newton's right-hand side ρ (w·∇)w.
                c.load[0] += rho * (w[0] * gw[0][0] + w[1] * gw[0][1]);
                c.load[1] += rho * (w[0] * gw[1][0] + w[1] * gw[1][1]);
            }
            pts.push((qp.bary, qp.weight, c));
            q += 1;
        });
        let (mut k, f) = element_system(&v, pts, with_matrix);
        for m in moments.iter().filter(|m| m.area > 0.0) {
            if m.body < n_obstacles {
                // κ/|B∩T| (∫u)·(∫v): only the mean velocity over the covered part vanishes.
                let s = kappa / m.area;
                for a in 0..6 {
                    for b in 0..6 {
                        k[a][b] += s * m.values[a] * m.values[b];
                        k[6 + a][6 + b] += s * m.values[a] * m.values[b];
                    }
                }
            } else {
                // 2η_in/|B∩T| (∫D(u)):(∫D(v)): only the mean strain over the covered part vanishes.
                let p = &self.particles[(m.body - n_obstacles) as usize];
                let s = self.rigidity_penalty(p.density, h) / m.area;
                let gm = &m.gradients;
                for a in 0..6 {
                    for b in 0..6 {
                        let dot = gm[a][0] * gm[b][0] + gm[a][1] * gm[b][1];
                        for i in 0..2 {
                            for j in 0..2 {
                                let mut e = gm[a][j] * gm[b][i];
                                if i == j {
                                    e += dot;
                                }
                                k[6 * i + a][6 * j + b] += s * e;
                            }
                        }
                    }
                }
            }
        }
        (k, f)
    }

    /// η_in = max(μ, ρ_p h²/Δt)/ε: the penalty scaled by the step operator (DESIGN.md §3).
    pub(super) fn rigidity_penalty(&self, density: f64, h: f64) -> f64 {
        let pb = &self.problem;
        let step = if pb.inertia { density * h * h / pb.dt } else { 0.0 };
        pb.viscosity.max(step) / pb.epsilon
    }
}

#[cfg(test)]
mod tests {
    use crate::backend::{step, StageTimes};
    use crate::cpu::CpuFluid;
    use crate::scene::Scene;

    /// After particles moved, the partially re-assembled matrix equals a fresh full assembly.
    #[test]
    fn partial_reassembly_equals_full_assembly() {
        let text = r#"
[mesh]
kind = "box"
length = 0.1
height = 0.05
nx = 20
ny = 10
[fluid]
density = 1000.0
viscosity = 1.0e-3
[[particles]]
center = [0.03, 0.025]
radius = 0.008
density = 3000.0
velocity = [0.5, 0.0]
[[particles]]
center = [0.07, 0.02]
radius = 0.006
density = 500.0
[time]
mode = "transient"
dt = 0.01
steps = 4
"#;
        let scene = Scene::from_str(text, std::path::Path::new("t.toml")).unwrap();
        let mut f = CpuFluid::new(scene.problem).unwrap();
        let mut times = StageTimes::default();
        for _ in 0..4 {
            step(&mut f, &mut times).unwrap();
        }
        let partial = f.assembled.clone();
        f.assemble_system(true, None);
        let scale = partial.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let worst = partial.iter().zip(&f.assembled).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst <= 1e-13 * scale, "partial and full assembly differ by {worst} (scale {scale})");
        assert!(f.last_reassembled_fraction < 0.5);
    }
}
