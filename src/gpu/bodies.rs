//! The particle stages on the device (DESIGN.md §4, §5): rigid extraction, the contact
//! projection (contact.rs), the correction of u inside the particles and the move, on particle
//! state that lives on the device. Particles keep their slot for the whole run; a removed one
//! keeps its slot with radius 0 and the step it left in `removed`.

use super::contact::{shape_of, ContactLayout, DeviceContact, DeviceProjection};
use super::kernels::{Dispatch, Kernels};
use super::Gpu;
use crate::cpu::CpuFluid;
use crate::particles::contact::ProjectionReport;
use crate::particles::Particle;
use crate::problem::OutletRule;
use anyhow::Result;

/// Uniform of bodies.wgsl (`struct Bodies`).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BodyParams {
    pub n_particles: u32,
    pub n_nodes: u32,
    pub grid_nx: u32,
    pub grid_ny: u32,
    pub lo: [f32; 2],
    pub cell: f32,
    pub dt: f32,
    pub outlet_x: f32,
    pub step: u32,
    pub r_max: f32,
    /// Where particles past the outlet come back (x = inlet_x + 1.05 R); -3e38: removed.
    pub inlet_x: f32,
    /// x-period of a periodic channel (0 without one).
    pub period: f32,
    pub pad: [u32; 3],
}

/// What rigid extraction integrates, grouped by particle slot: one part per element a particle
/// covers, with its moments ∫_T χ λ^β (fem::moments, padded to 16) and its corners relative to
/// the particle's centre (a periodic image beside the centre).
#[derive(Clone, Debug, Default)]
pub struct RigidParts {
    pub start: Vec<u32>,
    pub elem: Vec<u32>,
    pub moments: Vec<[f32; 16]>,
    pub corners: Vec<[f32; 6]>,
}

impl RigidParts {
    /// From the host's cover; `slots[k]` is the device slot of host particle k.
    pub fn from_host(f: &CpuFluid, slots: &[usize], n_slots: usize) -> RigidParts {
        let mut by_slot = vec![Vec::new(); n_slots];
        for (k, list) in f.rigid_parts().into_iter().enumerate() {
            by_slot[slots[k]] = list;
        }
        let mut r = RigidParts { start: vec![0], ..Default::default() };
        for list in by_slot {
            for (t, m, corners) in list {
                let mut padded = [0.0f32; 16];
                padded.iter_mut().zip(m).for_each(|(p, v)| *p = v as f32);
                r.elem.push(t as u32);
                r.moments.push(padded);
                r.corners.push([0, 1, 2, 3, 4, 5].map(|c| corners[c / 2][c % 2] as f32));
            }
            r.start.push(r.elem.len() as u32);
        }
        r
    }
}

pub struct DeviceBodies {
    pub contact: DeviceContact,
    pub params: BodyParams,
    uniform: wgpu::Buffer,
    pub omega: wgpu::Buffer,
    pub theta: wgpu::Buffer,
    pub removed: wgpu::Buffer,
    nodes: wgpu::Buffer,
    exits: wgpu::Buffer,
    /// The shapes the host's tables were made from, and the largest move since (f32 bits).
    table_shape: wgpu::Buffer,
    drift: wgpu::Buffer,
    rigid: Option<Dispatch>,
    correct: Option<Dispatch>,
    movement: Option<Dispatch>,
    reinjection: Option<Dispatch>,
    drift_check: Option<Dispatch>,
}

impl DeviceBodies {
    /// The particles of `f` in slots 0..n, their contact layout, and the P2 nodes.
    pub fn new(gpu: &Gpu, k: &Kernels, f: &CpuFluid, projection: DeviceProjection) -> Result<DeviceBodies> {
        let ps = &f.particles;
        let (walls, fixed) = f.contact_geometry();
        let layout = ContactLayout::new(f.space.mesh.bounds(), &walls, &fixed, ps, f.problem.dt, f.problem.contact.safety, f.space.mesh.period);
        let contact = DeviceContact::new(gpu, k, layout, projection)?;
        let v_hat: Vec<[f32; 2]> = ps.iter().map(|p| [p.v[0] as f32, p.v[1] as f32]).collect();
        contact.upload(gpu, &shape_of(ps), &v_hat);
        gpu.queue.write_buffer(&contact.buffers.v, 0, bytemuck::cast_slice(&v_hat));
        let prm = contact.layout.prm;
        let params = BodyParams {
            n_particles: ps.len() as u32,
            n_nodes: f.space.n_velocity_nodes() as u32,
            grid_nx: prm.grid_nx,
            grid_ny: prm.grid_ny,
            lo: prm.lo,
            cell: prm.cell,
            dt: prm.dt,
            outlet_x: f.outlet_x().map_or(3.0e38, |x| x as f32),
            step: 0,
            r_max: prm.r_max,
            inlet_x: if f.problem.outlet == OutletRule::Reinject { f.inlet_x() as f32 } else { -3.0e38 },
            period: prm.period,
            pad: [0; 3],
        };
        let nodes: Vec<[f32; 2]> = f.space.nodes.iter().map(|p| [p[0] as f32, p[1] as f32]).collect();
        Ok(DeviceBodies {
            uniform: gpu.uniform("bodies", &params),
            omega: gpu.upload("omega", &ps.iter().map(|p| p.omega as f32).collect::<Vec<f32>>())?,
            theta: gpu.upload("theta", &ps.iter().map(|p| p.theta as f32).collect::<Vec<f32>>())?,
            removed: gpu.zeros("removed", 4 * ps.len() as u64)?,
            nodes: gpu.upload("nodes", &nodes)?,
            exits: gpu.zeros("exits", 4 * ps.len() as u64)?,
            table_shape: gpu.upload("table shape", &shape_of(ps))?,
            drift: gpu.zeros("drift", 4)?,
            contact,
            params,
            rigid: None,
            correct: None,
            movement: None,
            reinjection: None,
            drift_check: None,
        })
    }

    pub fn n(&self) -> usize {
        self.params.n_particles as usize
    }

    /// Records the correction and the move on the fluid velocity `u`.
    pub fn bind_fluid(&mut self, gpu: &Gpu, k: &Kernels, u: &wgpu::Buffer) {
        let b = &self.contact.buffers;
        let correct = [(0, &self.uniform), (1, &b.shape), (2, &b.cell_start), (3, &b.sorted), (9, u), (11, &self.omega), (12, &b.v), (15, &self.nodes)];
        self.correct = Some(Dispatch { entry: "correct_velocity", bind: k.bind(gpu, "correct_velocity", &correct), groups: k.groups(self.params.n_nodes, 64) });
        let movement = [(0, &self.uniform), (1, &b.shape), (11, &self.omega), (12, &b.v), (13, &self.theta), (14, &self.removed)];
        self.movement = Some(Dispatch { entry: "move_bodies", bind: k.bind(gpu, "move_bodies", &movement), groups: k.groups(self.params.n_particles, 64) });
        let drift = [(0, &self.uniform), (1, &b.shape), (19, &self.table_shape), (20, &self.drift)];
        self.drift_check = Some(Dispatch { entry: "table_drift", bind: k.bind(gpu, "table_drift", &drift), groups: k.groups(self.params.n_particles, 64) });
        if self.params.inlet_x > -1.0e38 {
            let reinjection = [(0, &self.uniform), (1, &b.shape), (2, &b.cell_start), (3, &b.sorted), (11, &self.omega), (16, &self.exits), (17, &b.v), (18, &b.scalars)];
            self.reinjection = Some(Dispatch { entry: "reinject_bodies", bind: k.bind(gpu, "reinject_bodies", &reinjection), groups: (1, 1) });
        }
    }

    /// Uploads this step's rigid-extraction parts and records the extraction from `u`.
    pub fn set_parts(&mut self, gpu: &Gpu, k: &Kernels, parts: &RigidParts, u: &wgpu::Buffer, tri_nodes: &wgpu::Buffer) -> Result<()> {
        let (start, elem, moments, corners) =
            (gpu.upload("part_start", &parts.start)?, gpu.upload("part_elem", &parts.elem)?, gpu.upload("part_moments", &parts.moments)?, gpu.upload("part_corners", &parts.corners)?);
        self.bind_parts(gpu, k, [&start, &elem, &moments, &corners], u, tri_nodes);
        Ok(())
    }

    /// Records the extraction from `u` over parts already on the device (the device's cover):
    /// per slot the start, then per part its element, moments and corners (RigidParts' layout).
    pub fn bind_parts(&mut self, gpu: &Gpu, k: &Kernels, [start, elem, moments, corners]: [&wgpu::Buffer; 4], u: &wgpu::Buffer, tri_nodes: &wgpu::Buffer) {
        let b = &self.contact.buffers;
        let binds = [(0, &self.uniform), (4, start), (5, elem), (6, moments), (7, corners), (8, tri_nodes), (9, u), (10, &b.v_hat), (11, &self.omega)];
        self.rigid = Some(Dispatch { entry: "rigid_extract", bind: k.bind(gpu, "rigid_extract", &binds), groups: k.groups(self.params.n_particles, 1) });
    }

    fn run_one(gpu: &Gpu, k: &Kernels, d: &Option<Dispatch>) {
        let d = d.as_ref().expect("recorded");
        gpu.submit(|enc| {
            let mut pass = enc.begin_compute_pass(&Default::default());
            d.record(k, &mut pass);
        });
    }

    /// The recorded rigid extraction (set_parts), for the bench.
    pub fn rigid_dispatch(&self) -> &Dispatch {
        self.rigid.as_ref().expect("set_parts recorded it")
    }

    pub fn rigid(&self, gpu: &Gpu, k: &Kernels) {
        Self::run_one(gpu, k, &self.rigid);
    }

    pub fn project(&mut self, gpu: &Gpu, k: &Kernels) -> Result<ProjectionReport> {
        self.contact.project(gpu, k)
    }

    pub fn correct(&self, gpu: &Gpu, k: &Kernels) {
        Self::run_one(gpu, k, &self.correct);
    }

    /// Moves the particles; those past the outlet are marked removed at `step`, and re-injected
    /// at the inlet where the scene asks for it and there is room.
    pub fn advance(&mut self, gpu: &Gpu, k: &Kernels, step: usize) {
        self.params.step = step as u32;
        gpu.queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&self.params));
        Self::run_one(gpu, k, &self.movement);
        if self.reinjection.is_some() {
            Self::run_one(gpu, k, &self.reinjection);
        }
    }

    /// Takes the shapes now as those the host's tables are made from (gpu::fluid).
    pub fn mark_tables(&self, gpu: &Gpu) {
        let n = 16 * self.n() as u64;
        gpu.submit(|enc| enc.copy_buffer_to_buffer(&self.contact.buffers.shape, 0, &self.table_shape, 0, n));
        gpu.queue.write_buffer(&self.drift, 0, bytemuck::bytes_of(&0u32));
    }

    /// The largest move of a particle (m) since `mark_tables`, infinite where one
    /// was removed or re-injected: one scalar read back.
    pub fn drift(&self, gpu: &Gpu, k: &Kernels) -> Result<f64> {
        Self::run_one(gpu, k, &self.drift_check);
        let bits: Vec<u32> = gpu.read(&self.drift, 1)?;
        Ok(f32::from_bits(bits[0]) as f64)
    }

    /// The particle state: (shape, projected V, ω, θ, removal step) per slot.
    pub fn read(&self, gpu: &Gpu) -> Result<DeviceParticles> {
        let n = self.n();
        let b = &self.contact.buffers;
        Ok(DeviceParticles { shape: gpu.read(&b.shape, n)?, v: gpu.read(&b.v, n)?, omega: gpu.read(&self.omega, n)?, theta: gpu.read(&self.theta, n)?, removed: gpu.read(&self.removed, n)? })
    }

    /// Writes a saved particle state into the slots (`slots[k]` for saved particle k; the other
    /// slots are marked removed).
    pub fn restore(&self, gpu: &Gpu, particles: &[Particle], slots: &[usize], removed_step: u32) {
        let n = self.n();
        let mut shape = vec![[0.0f32; 4]; n];
        let (mut v, mut omega, mut theta, mut removed) = (vec![[0.0f32; 2]; n], vec![0.0f32; n], vec![0.0f32; n], vec![removed_step; n]);
        for (p, &s) in particles.iter().zip(slots) {
            shape[s] = shape_of(std::slice::from_ref(p))[0];
            v[s] = [p.v[0] as f32, p.v[1] as f32];
            omega[s] = p.omega as f32;
            theta[s] = p.theta as f32;
            removed[s] = 0;
        }
        let b = &self.contact.buffers;
        gpu.queue.write_buffer(&b.shape, 0, bytemuck::cast_slice(&shape));
        gpu.queue.write_buffer(&b.v, 0, bytemuck::cast_slice(&v));
        gpu.queue.write_buffer(&b.v_hat, 0, bytemuck::cast_slice(&v));
        gpu.queue.write_buffer(&self.omega, 0, bytemuck::cast_slice(&omega));
        gpu.queue.write_buffer(&self.theta, 0, bytemuck::cast_slice(&theta));
        gpu.queue.write_buffer(&self.removed, 0, bytemuck::cast_slice(&removed));
    }
}

/// The particle state read back from the device.
pub struct DeviceParticles {
    pub shape: Vec<[f32; 4]>,
    pub v: Vec<[f32; 2]>,
    pub omega: Vec<f32>,
    pub theta: Vec<f32>,
    pub removed: Vec<u32>,
}
