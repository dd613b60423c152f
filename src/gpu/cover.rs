//! The particles' cover on the device (shaders/cover.wgsl): from the device's positions and the
//! contact's particle grid, which elements the disks cover and each covered element's parts
//! with their χ-weighted moments and coefficients, in the layout the device's assembly reads
//! (penalized.wgsl). The host's cover (fem::cover) is its reference: the same classification,
//! and the same moments to rounding (uniform finest leaves here, adaptive ones there; each
//! exact for the polynomial integrands).

use super::contact::ContactParams;
use super::kernels::{Dispatch, Kernels};
use super::ops::{run, scan};
use super::Gpu;
use crate::cpu::CpuFluid;
use crate::fem::moments::{monomials, MOMENTS};
use crate::fem::quadrature::RULE7;
use crate::particles::Particle;
use crate::problem::CutPenalty;
use anyhow::{bail, Result};

/// Uniform of cover.wgsl (`struct Cover`).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CoverParams {
    pub n_elements: u32,
    pub n_particles: u32,
    pub grid_nx: u32,
    pub grid_ny: u32,
    pub lo: [f32; 2],
    pub cell: f32,
    pub r_max: f32,
    pub n_leaves: u32,
    pub capacity: u32,
    pub mean_form: u32,
    pub inertia: u32,
}

/// Most subdivision levels the device's cover takes (4⁴ leaves per cut element in workgroup
/// memory); finer scenes keep the host's cover.
pub const MAX_LEVELS: usize = 4;

/// The finest leaves of `levels` subdivisions of the reference triangle, in the host's
/// recursion order: per leaf its corners' barycentric coordinates (9) and its moments
/// ∫_leaf λ^β / |T| (15) by the leaf's 7-point rule.
pub fn leaf_table(levels: usize) -> Vec<f64> {
    fn visit(sub: [[f64; 3]; 3], level: usize, scale: f64, out: &mut Vec<f64>) {
        if level == 0 {
            out.extend(sub.iter().flatten());
            let mut m = [0.0; MOMENTS];
            for (l, w) in RULE7 {
                let bary = [0, 1, 2].map(|k| l[0] * sub[0][k] + l[1] * sub[1][k] + l[2] * sub[2][k]);
                m.iter_mut().zip(monomials(bary)).for_each(|(a, x)| *a += w * scale * x);
            }
            out.extend(m);
            return;
        }
        let mid = |a: [f64; 3], b: [f64; 3]| [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2])];
        let (m01, m12, m20) = (mid(sub[0], sub[1]), mid(sub[1], sub[2]), mid(sub[2], sub[0]));
        for s in [[sub[0], m01, m20], [m01, sub[1], m12], [m20, m12, sub[2]], [m01, m12, m20]] {
            visit(s, level - 1, 0.25 * scale, out);
        }
    }
    let mut out = Vec::with_capacity(24 << (2 * levels));
    visit([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], levels, 1.0, &mut out);
    out
}

/// What the cover reads that the host knows: per element its corners, area and size; per
/// particle its radius and density in f64; the leaves; the physics; and the uniform.
pub struct CoverSetup {
    pub params: CoverParams,
    pub corners: Vec<f64>,
    pub areas: Vec<f64>,
    pub element_size: Vec<f64>,
    pub bodies: Vec<f64>,
    pub leaves: Vec<f64>,
    pub physics: Vec<f64>,
}

impl CoverSetup {
    /// For the host's mesh and physics, the particle of each device slot (its radius and
    /// density), on the contact's grid, with `mass_factor` the BDF coefficient and room for
    /// `capacity` parts.
    pub fn new(f: &CpuFluid, slots: &[Particle], grid: &ContactParams, mass_factor: f64, capacity: usize) -> Result<CoverSetup> {
        let pb = &f.problem;
        if pb.cut_levels > MAX_LEVELS {
            bail!("the device's cover takes at most {MAX_LEVELS} cut levels, the scene has {}", pb.cut_levels);
        }
        let m = &f.space.mesh;
        let params = CoverParams {
            n_elements: m.triangles.len() as u32,
            n_particles: slots.len() as u32,
            grid_nx: grid.grid_nx,
            grid_ny: grid.grid_ny,
            lo: grid.lo,
            cell: grid.cell,
            r_max: grid.r_max,
            n_leaves: 1 << (2 * pb.cut_levels),
            capacity: capacity as u32,
            mean_form: u32::from(pb.cut_penalty == CutPenalty::Mean),
            inertia: u32::from(pb.inertia),
        };
        Ok(CoverSetup {
            params,
            corners: m.triangles.iter().flat_map(|t| t.iter().flat_map(|&i| m.points[i])).collect(),
            areas: (0..m.triangles.len()).map(|t| m.area(t)).collect(),
            element_size: f.element_sizes().to_vec(),
            bodies: slots.iter().flat_map(|p| [p.radius, p.density]).collect(),
            leaves: leaf_table(pb.cut_levels),
            physics: vec![m.period.unwrap_or(0.0), pb.density, mass_factor, pb.viscosity, pb.dt, pb.epsilon, 0.25f64.powi(pb.cut_levels as i32)],
        })
    }
}

/// The cover's buffers on the device and its dispatches (classify, two scans, slots, moments).
pub struct DeviceCover {
    pub params: CoverParams,
    pub element_parts: wgpu::Buffer,
    pub element_inside: wgpu::Buffer,
    pub element_covered: wgpu::Buffer,
    pub slot_offset: wgpu::Buffer,
    pub part_offset: wgpu::Buffer,
    pub slot_of: wgpu::Buffer,
    pub slot_elements: wgpu::Buffer,
    pub part_start: wgpu::Buffer,
    pub parts: wgpu::Buffer,
    pub part_body: wgpu::Buffer,
    pub gradients: wgpu::Buffer,
    pub slot_density: wgpu::Buffer,
    pub slot_particle: wgpu::Buffer,
    pub overflow: wgpu::Buffer,
    pub part_element: wgpu::Buffer,
    /// Rigid extraction's lists (cover.wgsl's rigid_*), per particle in increasing part order.
    pub rigid_start: wgpu::Buffer,
    pub rigid_list: wgpu::Buffer,
    pub rigid_elem: wgpu::Buffer,
    pub rigid_moments: wgpu::Buffer,
    pub rigid_corners: wgpu::Buffer,
    rigid_count: wgpu::Buffer,
    rigid_fill: wgpu::Buffer,
    physics: wgpu::Buffer,
    physics_values: Vec<f64>,
    dispatches: Vec<Dispatch>,
    /// The overflow flag and the two totals, gathered on the device for one read-back.
    totals: wgpu::Buffer,
    staging: wgpu::Buffer,
}

/// The particles as the cover reads them: the contact's shape and grid.
pub struct CoverParticles<'a> {
    pub shape: &'a wgpu::Buffer,
    pub cell_start: &'a wgpu::Buffer,
    pub sorted: &'a wgpu::Buffer,
}

impl DeviceCover {
    pub fn new(gpu: &Gpu, k: &Kernels, setup: &CoverSetup, particles: CoverParticles) -> Result<DeviceCover> {
        let p = setup.params;
        let (n, cap) = (p.n_elements as u64, p.capacity.max(1) as u64);
        let uniform = gpu.uniform("cover", &p);
        let corners = gpu.upload("cover corners", &setup.corners)?;
        let areas = gpu.upload("cover areas", &setup.areas)?;
        let sizes = gpu.upload("cover element sizes", &setup.element_size)?;
        let bodies = gpu.upload("cover bodies", &setup.bodies)?;
        let leaves = gpu.upload("cover leaves", &setup.leaves)?;
        let physics = gpu.upload("cover physics", &setup.physics)?;
        let c = DeviceCover {
            params: p,
            element_parts: gpu.zeros("element parts", 4 * n)?,
            element_inside: gpu.zeros("element inside", 4 * n)?,
            element_covered: gpu.zeros("element covered", 4 * n)?,
            slot_offset: gpu.zeros("slot offsets", 4 * (n + 1))?,
            part_offset: gpu.zeros("part offsets", 4 * (n + 1))?,
            slot_of: gpu.zeros("slot_of", 4 * n)?,
            slot_elements: gpu.zeros("slot elements", 4 * n)?,
            part_start: gpu.zeros("part_start", 4 * (n + 1))?,
            parts: gpu.zeros("parts", 8 * 18 * cap)?,
            part_body: gpu.zeros("part bodies", 4 * cap)?,
            gradients: gpu.zeros("slot gradients", 8 * 6 * n)?,
            slot_density: gpu.zeros("slot density", 8 * n)?,
            slot_particle: gpu.zeros("slot held by a particle", 4 * n)?,
            overflow: gpu.zeros("cover overflow", 4)?,
            totals: gpu.zeros("cover totals", 12)?,
            staging: gpu.staging(12),
            part_element: gpu.zeros("part elements", 4 * cap)?,
            rigid_start: gpu.zeros("rigid starts", 4 * (p.n_particles as u64 + 1))?,
            rigid_list: gpu.zeros("rigid lists", 4 * cap)?,
            rigid_elem: gpu.zeros("rigid elements", 4 * cap)?,
            rigid_moments: gpu.zeros("rigid moments", 4 * 16 * cap)?,
            rigid_corners: gpu.zeros("rigid corners", 4 * 6 * cap)?,
            rigid_count: gpu.zeros("rigid counts", 4 * p.n_particles.max(1) as u64)?,
            rigid_fill: gpu.zeros("rigid fill", 4 * p.n_particles.max(1) as u64)?,
            physics,
            physics_values: setup.physics.clone(),
            dispatches: Vec::new(),
        };
        let classify = [
            (0, &uniform),
            (1, &corners),
            (4, particles.shape),
            (5, &bodies),
            (6, particles.cell_start),
            (7, particles.sorted),
            (9, &c.physics),
            (10, &c.element_parts),
            (11, &c.element_inside),
            (12, &c.element_covered),
            (22, &c.overflow),
        ];
        let slots = [(0, &uniform), (12, &c.element_covered), (13, &c.slot_offset), (14, &c.part_offset), (15, &c.slot_of), (16, &c.slot_elements), (17, &c.part_start), (22, &c.overflow)];
        let moments = [
            (0, &uniform),
            (1, &corners),
            (2, &areas),
            (3, &sizes),
            (4, particles.shape),
            (5, &bodies),
            (6, particles.cell_start),
            (7, particles.sorted),
            (8, &leaves),
            (9, &c.physics),
            (11, &c.element_inside),
            (14, &c.part_offset),
            (15, &c.slot_of),
            (18, &c.parts),
            (19, &c.part_body),
            (20, &c.gradients),
            (21, &c.slot_density),
            (22, &c.overflow),
            (23, &c.part_element),
            (31, &c.slot_particle),
        ];
        let nt = p.n_elements;
        let (np, cap32) = (p.n_particles, p.capacity.max(1));
        let rigid = |entry: &'static str, items: u32, binds: &[(u32, &wgpu::Buffer)]| {
            let mut all = vec![(0, &uniform)];
            all.extend_from_slice(binds);
            Dispatch { entry, bind: k.bind(gpu, entry, &all), groups: k.groups(items, 64) }
        };
        let mut grouping =
            vec![rigid("rigid_clear", np, &[(24, &c.rigid_count), (25, &c.rigid_fill)]), rigid("rigid_count_parts", cap32, &[(14, &c.part_offset), (19, &c.part_body), (24, &c.rigid_count)])];
        grouping.extend(scan(gpu, k, np as usize, &c.rigid_count, &c.rigid_start)?);
        grouping.extend([
            rigid("rigid_fill_parts", cap32, &[(14, &c.part_offset), (19, &c.part_body), (25, &c.rigid_fill), (26, &c.rigid_start), (27, &c.rigid_list)]),
            rigid("rigid_sort", np, &[(26, &c.rigid_start), (27, &c.rigid_list)]),
            rigid(
                "rigid_gather",
                cap32,
                &[
                    (1, &corners),
                    (4, particles.shape),
                    (9, &c.physics),
                    (14, &c.part_offset),
                    (18, &c.parts),
                    (19, &c.part_body),
                    (23, &c.part_element),
                    (27, &c.rigid_list),
                    (28, &c.rigid_elem),
                    (29, &c.rigid_moments),
                    (30, &c.rigid_corners),
                ],
            ),
        ]);
        let mut dispatches = vec![Dispatch { entry: "cover_classify", bind: k.bind(gpu, "cover_classify", &classify), groups: k.groups(nt, 64) }];
        dispatches.extend(scan(gpu, k, nt as usize, &c.element_covered, &c.slot_offset)?);
        dispatches.extend(scan(gpu, k, nt as usize, &c.element_parts, &c.part_offset)?);
        dispatches.extend([
            Dispatch { entry: "cover_slots", bind: k.bind(gpu, "cover_slots", &slots), groups: k.groups(nt, 64) },
            Dispatch { entry: "cover_moments", bind: k.bind(gpu, "cover_moments", &moments), groups: k.groups(nt, 1) },
        ]);
        let dispatches = dispatches.into_iter().chain(grouping).collect();
        Ok(DeviceCover { dispatches, ..c })
    }

    /// Covers the particles where they are now (the grid must be current), with `mass_factor`
    /// the BDF coefficient of the parts' excess mass.
    pub fn run(&mut self, gpu: &Gpu, k: &Kernels, mass_factor: f64) {
        self.physics_values[2] = mass_factor;
        gpu.queue.write_buffer(&self.physics, 0, bytemuck::cast_slice(&self.physics_values));
        gpu.queue.write_buffer(&self.overflow, 0, bytemuck::bytes_of(&0u32));
        run(gpu, k, &[&self.dispatches]);
    }

    /// After `run`: the covered elements and the parts, or why the buffers did not hold them.
    pub fn totals(&self, gpu: &Gpu) -> Result<(usize, usize)> {
        let end = 4 * self.params.n_elements as u64;
        gpu.submit(|enc| {
            enc.copy_buffer_to_buffer(&self.overflow, 0, &self.totals, 0, 4);
            enc.copy_buffer_to_buffer(&self.slot_offset, end, &self.totals, 4, 4);
            enc.copy_buffer_to_buffer(&self.part_offset, end, &self.totals, 8, 4);
        });
        let [overflow, slots, parts]: [u32; 3] = gpu.read_via(&self.staging, &self.totals, 3)?.try_into().expect("three totals");
        if overflow & 1 != 0 {
            bail!("more than 8 disks touch one element: the device's cover cannot hold them (use --backend cpu)");
        }
        Ok((slots as usize, parts as usize))
    }

    pub fn dispatches(&self) -> &[Dispatch] {
        &self.dispatches
    }
}
