//! The particles' share of the velocity block, exported for the device's assembly
//! (shaders/penalized.wgsl): the matrix is the particle-free one, and each element a particle
//! covers adds the local matrix of its particle terms (the excess mass χ(ρ_i − ρ) c/Δt, the
//! rigidity penalty η_in on D(u), or on a cut element of the mean form η_in/|B∩T| (∫D(u)):(∫D(v))),
//! from each body's χ-weighted moments (fem::moments).
//! The fluid's own terms are the same on any exact rule, so they cancel from the difference.

use super::fluid::CpuFluid;
use crate::fem::basis::bary_gradients;
use crate::fem::moments::MOMENTS;
use crate::problem::CutPenalty;

/// Marks an element no particle covers in `PenalizedElements::slot_of`.
pub const NO_SLOT: u32 = u32::MAX;

/// One body's part of a covered element: its χ-weighted moments ∫_T χ_b λ^β (fem::moments),
/// its excess mass coefficient (ρ_i − ρ) c/Δt, and its rigidity penalty η_in, on every point
/// (`excess`) or, on a cut element of the mean form, on the element's mean of D(u) (`eta`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PenalizedPart {
    pub moments: [f64; MOMENTS],
    pub mass: f64,
    pub excess: f64,
    pub eta: f64,
}

/// The covered elements (one slot each, in increasing element order) and their bodies' parts.
#[derive(Clone, Debug, Default)]
pub struct PenalizedElements {
    pub elements: Vec<u32>,
    /// Per mesh element: its slot, or NO_SLOT.
    pub slot_of: Vec<u32>,
    /// Per slot: ∂λ_k/∂x_c at [2k + c].
    pub gradients: Vec<[f64; 6]>,
    /// Per slot: ρ of the body the element lies inside, 0 on a cut element.
    pub density: Vec<f64>,
    /// Per slot: its parts at part_start[s]..part_start[s + 1], bodies in increasing order.
    pub part_start: Vec<u32>,
    pub parts: Vec<PenalizedPart>,
    /// Elements the particles cover: all of `elements`, or more where the device covers them
    /// itself and the export lists none.
    pub covered: usize,
}

impl CpuFluid {
    /// Whether the particles' share of the matrix can be assembled apart from the rest: the
    /// particle-free matrix must not depend on the cover (no fixed obstacles, whose cut
    /// elements the particles' cover would re-divide, and no variable viscosity).
    pub fn penalized_assembly_applies(&self) -> bool {
        !self.particles.is_empty() && self.problem.obstacles.is_empty() && self.problem.viscosity_field.is_none()
    }

    /// The particles' parts of every covered element, with `mass_factor` the BDF coefficient;
    /// none where the device covers the particles itself (only their count).
    pub(super) fn penalized_elements(&self, mass_factor: f64) -> PenalizedElements {
        let pb = &self.problem;
        let n_obstacles = pb.obstacles.len() as u32;
        let covered = self.cover.covered_elements();
        let mut out = PenalizedElements { slot_of: vec![NO_SLOT; self.space.mesh.triangles.len()], part_start: vec![0], covered: covered.len(), ..Default::default() };
        let mut by_body: Vec<(u32, [f64; MOMENTS])> = Vec::new();
        for &t in covered.iter().filter(|_| !self.device_cover) {
            let v = self.space.mesh.triangles[t].map(|i| self.space.mesh.points[i]);
            let (g, _) = bary_gradients(&v);
            let h = self.element_size[t];
            let cut = self.cover.is_cut(t);
            let mean_form = cut && pb.cut_penalty == CutPenalty::Mean;
            self.cover.body_moments(t, &mut by_body);
            by_body.retain(|e| e.0 >= n_obstacles);
            for (body, moments) in &by_body {
                let p = &self.particles[(body - n_obstacles) as usize];
                let eta = self.rigidity_penalty(p.density, h);
                let (excess, eta) = if mean_form { (0.0, eta) } else { (eta, 0.0) };
                out.parts.push(PenalizedPart { moments: *moments, mass: (p.density - pb.density) * mass_factor, excess, eta });
            }
            out.slot_of[t] = out.elements.len() as u32;
            out.elements.push(t as u32);
            out.gradients.push([g[0][0], g[0][1], g[1][0], g[1][1], g[2][0], g[2][1]]);
            out.density.push(match cut {
                true => 0.0,
                false => self.particles[(by_body[0].0 - n_obstacles) as usize].density,
            });
            out.part_start.push(out.parts.len() as u32);
        }
        out
    }

    /// Per velocity row (u_x of every node, then u_y) its boundary value at full inflow, 0 off
    /// the boundary: the columns whose particle share the device's assembly moves into the lift
    /// (the symmetric elimination moves −K_jr g_r of each boundary column r there).
    pub fn inflow_values(&self) -> Vec<f64> {
        let nn = self.space.n_velocity_nodes();
        let mut out = vec![0.0; 2 * nn];
        for (node, roles) in &self.boundary_nodes {
            if let Some(g) = self.problem.dirichlet(roles, self.space.nodes[*node], 1e30) {
                (out[*node], out[nn + *node]) = (g[0], g[1]);
            }
        }
        out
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
