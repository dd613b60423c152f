//! The particles' share of the velocity block, exported for the device's assembly
//! (shaders/penalized.wgsl): the matrix is the particle-free one, and each element a particle
//! covers adds the local matrix of its particle terms (the excess mass χ(ρ_i − ρ) c/Δt, the
//! rigidity penalty η_in on D(u), or on a cut element of the mean form η_in/|B∩T| (∫D(u)):(∫D(v))).
//! The fluid's own terms are the same on any exact rule, so they cancel from the difference.

use super::fluid::CpuFluid;
use crate::fem::basis::bary_gradients;
use crate::problem::CutPenalty;

/// Marks an element no particle covers in `PenalizedElements::slot_of`.
pub const NO_SLOT: u32 = u32::MAX;

/// A quadrature point of a covered element where χ > 0: barycentric coordinates, weight, the
/// excess mass and rigidity coefficients, and its weight w χ in its body's mean-form moments.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PenalizedPoint {
    pub bary: [f64; 3],
    pub weight: f64,
    pub mass: f64,
    pub excess: f64,
    pub moment: f64,
}

/// The points `start..end` of one body in a cut element of the mean form, and its η_in.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PenalizedRun {
    pub start: u32,
    pub end: u32,
    pub eta: f64,
}

/// The covered elements (one slot each, in increasing element order) and their points.
#[derive(Clone, Debug, Default)]
pub struct PenalizedElements {
    pub elements: Vec<u32>,
    /// Per mesh element: its slot, or NO_SLOT.
    pub slot_of: Vec<u32>,
    /// Per slot: ∂λ_k/∂x_c at [2k + c].
    pub gradients: Vec<[f64; 6]>,
    /// Per slot: ρ of the body the element lies inside, 0 on a cut element.
    pub density: Vec<f64>,
    pub point_start: Vec<u32>,
    pub points: Vec<PenalizedPoint>,
    pub run_start: Vec<u32>,
    pub runs: Vec<PenalizedRun>,
}

impl CpuFluid {
    /// Whether the particles' share of the matrix can be assembled apart from the rest: the
    /// particle-free matrix must not depend on the cover (no fixed obstacles, whose cut
    /// elements the particles' cover would re-divide, and no variable viscosity).
    pub fn penalized_assembly_applies(&self) -> bool {
        !self.particles.is_empty() && self.problem.obstacles.is_empty() && self.problem.viscosity_field.is_none()
    }

    /// The particles' points of every covered element, with `mass_factor` the BDF coefficient.
    pub(super) fn penalized_elements(&self, mass_factor: f64) -> PenalizedElements {
        let pb = &self.problem;
        let n_obstacles = pb.obstacles.len() as u32;
        let mut out = PenalizedElements { slot_of: vec![NO_SLOT; self.space.mesh.triangles.len()], point_start: vec![0], run_start: vec![0], ..Default::default() };
        let mut body_of = Vec::new();
        for &t in self.cover.covered_elements() {
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let (g, _) = bary_gradients(&v);
            let h = self.element_size[t];
            let mean_form = self.cover.is_cut(t) && pb.cut_penalty == CutPenalty::Mean;
            let first = out.points.len();
            body_of.clear();
            self.cover.for_each_point(t, |qp| {
                if qp.chi <= 0.0 || qp.body < n_obstacles {
                    return;
                }
                let p = &self.particles[(qp.body - n_obstacles) as usize];
                out.points.push(PenalizedPoint {
                    bary: qp.bary,
                    weight: qp.weight,
                    mass: qp.chi * (p.density - pb.density) * mass_factor,
                    excess: if mean_form { 0.0 } else { qp.chi * self.rigidity_penalty(p.density, h) },
                    moment: if mean_form { qp.weight * qp.chi } else { 0.0 },
                });
                body_of.push(qp.body);
            });
            if mean_form {
                // Each body's points together, in their order: one run per body.
                let mut order: Vec<usize> = (0..body_of.len()).collect();
                order.sort_by_key(|&k| body_of[k]);
                let sorted: Vec<PenalizedPoint> = order.iter().map(|&k| out.points[first + k]).collect();
                out.points.truncate(first);
                out.points.extend(sorted);
                let mut k = 0;
                while k < order.len() {
                    let body = body_of[order[k]];
                    let end = k + order[k..].iter().take_while(|&&o| body_of[o] == body).count();
                    let p = &self.particles[(body - n_obstacles) as usize];
                    out.runs.push(PenalizedRun { start: (first + k) as u32, end: (first + end) as u32, eta: self.rigidity_penalty(p.density, h) });
                    k = end;
                }
            }
            out.slot_of[t] = out.elements.len() as u32;
            out.elements.push(t as u32);
            out.gradients.push([g[0][0], g[0][1], g[1][0], g[1][1], g[2][0], g[2][1]]);
            out.density.push(match self.cover.is_cut(t) {
                true => 0.0,
                false => self.particles[(body_of[0] - n_obstacles) as usize].density,
            });
            out.point_start.push(out.points.len() as u32);
            out.run_start.push(out.runs.len() as u32);
        }
        out
    }

    /// Adds the particles' share to the inflow `lift`: the symmetric elimination moves
    /// −K_jr g_r of each boundary column r into the right-hand side, and the particle-free
    /// columns lack the particles' part. The few covered elements with a nonzero boundary
    /// value take their local matrices from the kernel's twin.
    pub(super) fn add_penalized_lift(&self, pen: &PenalizedElements, dirichlet: &[bool], late: f64, lift: &mut [f32]) {
        let nn = self.space.n_velocity_nodes();
        let given: std::collections::HashMap<usize, [f64; 2]> = self.boundary_nodes.iter().filter_map(|(node, roles)| self.problem.dirichlet(roles, self.space.nodes[*node], late).filter(|g| *g != [0.0; 2]).map(|g| (*node, g))).collect();
        for (s, &t) in pen.elements.iter().enumerate() {
            let el = self.space.elements[t as usize];
            if !el.iter().any(|n| given.contains_key(n)) {
                continue;
            }
            let local = crate::gpu::penalized_twins::penalized_local(pen, s);
            for (i, a) in (0..2).flat_map(|i| (0..6).map(move |a| (i, a))) {
                let row = i * nn + el[a];
                if dirichlet[row] {
                    continue;
                }
                let moved: f64 = (0..2).flat_map(|j| (0..6).map(move |b| (j, b))).filter_map(|(j, b)| given.get(&el[b]).map(|g| local[(6 * i + a) * 12 + 6 * j + b] * g[j])).sum();
                lift[row] = (lift[row] as f64 - moved) as f32;
            }
        }
    }

    /// The assembled matrix without the particles (`assembled`), for the device to add them.
    pub(super) fn assemble_particle_free(&mut self) {
        self.assembled.iter_mut().for_each(|v| *v = 0.0);
        let nt = self.space.mesh.triangles.len();
        let elements: Vec<usize> = (0..nt).collect();
        for batch in elements.chunks(super::assemble::ASSEMBLY_BATCH) {
            for (&t, (k, _)) in batch.iter().zip(self.local_systems(batch, true, true, None, false)) {
                self.scatter_add(t, &k);
            }
        }
    }
}
