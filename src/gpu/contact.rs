//! Maury's contact projection on the device (DESIGN.md §4, §5): the particle cell grid and the
//! candidate constraints (broad_phase.wgsl), each particle's constraint list and the dual
//! Uzawa or Nesterov iteration (contact.wgsl). Everything stays on the device; every
//! `check_every` iterations the largest violation and complementarity defect come back as three
//! scalars. Same stopping rule as the CPU reference: both below the tolerance.

use super::kernels::{Dispatch, Kernels};
use super::ops::{run, run_repeated, Ops};
use super::pcg::reduction_slices;
use super::Gpu;
use crate::particles::contact::{Method, ProjectionReport, WallSegment};
use crate::particles::Particle;
use anyhow::{bail, Result};

/// Second index of a constraint against a wall or obstacle: NO_PARTNER − the sector (1/64 turn)
/// of its normal, the key its multiplier is warm-started by (as on the CPU).
pub const NO_PARTNER: u32 = u32::MAX;
pub const FIRST_WALL_KEY: u32 = 0xFFFF_FF00;
/// Wall constraints one particle can have (distinct normals).
pub const MAX_WALLS: usize = 8;
/// Storage buffers the widest kernel (constraints_count) binds.
pub const STORAGE_BUFFERS_NEEDED: u32 = 16;

/// Slots of the contact scalar buffer.
pub mod cslot {
    pub const VMAX: usize = 0;
    pub const BOUND: usize = 1;
    pub const RHO: usize = 2;
    pub const T_K: usize = 3;
    pub const BETA: usize = 4;
    pub const UPHILL: usize = 5;
    pub const VIOL: usize = 6;
    pub const COMP: usize = 7;
    pub const ACTIVE: usize = 8;
    pub const TOTAL: usize = 9;
    pub const COUNT: usize = 12;
}

/// Uniform of broad_phase.wgsl and contact.wgsl (`struct Params`).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ContactParams {
    pub n_particles: u32,
    pub grid_nx: u32,
    pub grid_ny: u32,
    pub n_walls: u32,
    pub lo: [f32; 2],
    pub cell: f32,
    pub dt: f32,
    pub n_obstacles: u32,
    pub capacity: u32,
    pub safety_rmin: f32,
    pub r_max: f32,
    /// x-period of a periodic channel (0 without one): the grid's columns then tile [0, L)
    /// exactly, and pairs are found across the ends.
    pub period: f32,
    pub pad: [u32; 3],
}

/// What stays fixed through a run: the grid over the domain (cells of 2 R_max + safety R_min),
/// the wall segments binned into it, and the fixed obstacles.
#[derive(Clone, Debug)]
pub struct ContactLayout {
    pub prm: ContactParams,
    /// Wall segments (a, b), then obstacles (centre, radius, 0).
    pub solids: Vec<[f32; 4]>,
    /// Per cell the segments touching it: n_cells + 1 absolute starts, then the items.
    pub wall_cells: Vec<u32>,
}

/// Largest grid the layout builds (cells); wider domains get coarser cells.
const MAX_CELLS: f64 = 16.0e6;

impl ContactLayout {
    pub fn new(bounds: ([f64; 2], [f64; 2]), walls: &[WallSegment], obstacles: &[([f64; 2], f64)], particles: &[Particle], dt: f64, safety: f64, period: Option<f64>) -> ContactLayout {
        let r_max = particles.iter().map(|p| p.radius).fold(0.0, f64::max);
        let r_min = particles.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
        let (lo, hi) = bounds;
        let (w, h) = ((hi[0] - lo[0]).max(1e-12), (hi[1] - lo[1]).max(1e-12));
        let mut cell = (2.0 * r_max + safety * r_min).max((w * h / MAX_CELLS).sqrt());
        if let Some(l) = period {
            cell = l / (l / cell).floor().max(1.0);
        }
        let (nx, ny) = match period {
            Some(l) => ((l / cell).round().max(1.0) as u32, (h / cell).ceil().max(1.0) as u32),
            None => ((w / cell).ceil().max(1.0) as u32, (h / cell).ceil().max(1.0) as u32),
        };
        let prm = ContactParams {
            n_particles: particles.len() as u32,
            grid_nx: nx,
            grid_ny: ny,
            n_walls: walls.len() as u32,
            lo: [lo[0] as f32, lo[1] as f32],
            cell: cell as f32,
            dt: dt as f32,
            n_obstacles: obstacles.len() as u32,
            capacity: 8 * particles.len() as u32 + 64,
            safety_rmin: (safety * r_min) as f32,
            r_max: r_max as f32,
            period: period.unwrap_or(0.0) as f32,
            pad: [0; 3],
        };
        let mut solids: Vec<[f32; 4]> = walls.iter().map(|w| [w.a[0], w.a[1], w.b[0], w.b[1]].map(|v| v as f32)).collect();
        solids.extend(obstacles.iter().map(|(c, r)| [c[0] as f32, c[1] as f32, *r as f32, 0.0]));
        let n_cells = (nx * ny) as usize;
        let cell_range = |a: f64, b: f64, o: f64, n: u32| -> std::ops::RangeInclusive<u32> {
            let f = |x: f64| (((x - o) / cell).floor().max(0.0) as u32).min(n - 1);
            f(a.min(b))..=f(a.max(b))
        };
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); n_cells];
        for (s, wseg) in walls.iter().enumerate() {
            for y in cell_range(wseg.a[1], wseg.b[1], lo[1], ny) {
                for x in cell_range(wseg.a[0], wseg.b[0], lo[0], nx) {
                    lists[(y * nx + x) as usize].push(s as u32);
                }
            }
        }
        let mut wall_cells = Vec::with_capacity(n_cells + 1 + walls.len());
        let mut at = n_cells as u32 + 1;
        for l in &lists {
            wall_cells.push(at);
            at += l.len() as u32;
        }
        wall_cells.push(at);
        wall_cells.extend(lists.into_iter().flatten());
        ContactLayout { prm, solids, wall_cells }
    }

    pub fn n_cells(&self) -> usize {
        (self.prm.grid_nx * self.prm.grid_ny) as usize
    }
}

/// Particles as the kernels read them: (x, y, radius, 1/mass).
pub fn shape_of(particles: &[Particle]) -> Vec<[f32; 4]> {
    particles.iter().map(|p| [p.x[0] as f32, p.x[1] as f32, p.radius as f32, (1.0 / p.mass()) as f32]).collect()
}

/// How the device projection iterates and stops.
#[derive(Clone, Copy, Debug)]
pub struct DeviceProjection {
    pub method: Method,
    /// Largest violation and complementarity defect allowed (m).
    pub tolerance: f64,
    pub max_iter: usize,
    pub check_every: usize,
}

/// Every buffer of the projection; those indexed by constraint are sized by the capacity.
pub struct ContactBuffers {
    pub prm: ContactParams,
    uniform: wgpu::Buffer,
    pub shape: wgpu::Buffer,
    pub v_hat: wgpu::Buffer,
    /// The projected velocities.
    pub v: wgpu::Buffer,
    vy: wgpu::Buffer,
    pub cell_of: wgpu::Buffer,
    cell_count: wgpu::Buffer,
    cell_fill: wgpu::Buffer,
    pub cell_start: wgpu::Buffer,
    pub sorted: wgpu::Buffer,
    solids: wgpu::Buffer,
    wall_cells: wgpu::Buffer,
    pub scalars: wgpu::Buffer,
    owned_count: wgpu::Buffer,
    pub owned_start: wgpu::Buffer,
    pub pairs: wgpu::Buffer,
    pub geometry: wgpu::Buffer,
    pub lambda: wgpu::Buffer,
    prev_start: wgpu::Buffer,
    prev_pairs: wgpu::Buffer,
    prev_lambda: wgpu::Buffer,
    degree: wgpu::Buffer,
    adj_fill: wgpu::Buffer,
    pub adj_start: wgpu::Buffer,
    pub adj: wgpu::Buffer,
    lam_prev: wgpu::Buffer,
    y: wgpu::Buffer,
    work: wgpu::Buffer,
    work2: wgpu::Buffer,
    active: wgpu::Buffer,
    ones: wgpu::Buffer,
    partials: wgpu::Buffer,
}

impl ContactBuffers {
    fn new(gpu: &Gpu, layout: &ContactLayout, capacity: u32) -> Result<ContactBuffers> {
        let mut prm = layout.prm;
        prm.capacity = capacity;
        let (n, cap, cells) = (prm.n_particles as u64, capacity as u64, layout.n_cells() as u64);
        let z = |name: &str, bytes: u64| gpu.zeros(name, bytes);
        let mut scalars = [0.0f32; cslot::COUNT];
        scalars[cslot::T_K] = 1.0;
        Ok(ContactBuffers {
            prm,
            uniform: gpu.uniform("contact params", &prm),
            shape: z("particle shape", 16 * n)?,
            v_hat: z("v_hat", 8 * n)?,
            v: z("v projected", 8 * n)?,
            vy: z("v extrapolated", 8 * n)?,
            cell_of: z("cell_of", 4 * n)?,
            cell_count: z("cell_count", 4 * cells)?,
            cell_fill: z("cell_fill", 4 * cells)?,
            cell_start: z("cell_start", 4 * (cells + 1))?,
            sorted: z("sorted", 4 * n)?,
            solids: gpu.upload("solids", &layout.solids)?,
            wall_cells: gpu.upload("wall_cells", &layout.wall_cells)?,
            scalars: gpu.upload("contact scalars", &scalars)?,
            owned_count: z("owned_count", 4 * n)?,
            owned_start: z("owned_start", 4 * (n + 1))?,
            pairs: z("pairs", 8 * cap)?,
            geometry: z("geometry", 16 * cap)?,
            lambda: z("lambda", 4 * cap)?,
            prev_start: z("prev_start", 4 * (n + 1))?,
            prev_pairs: z("prev_pairs", 8 * cap)?,
            prev_lambda: z("prev_lambda", 4 * cap)?,
            degree: z("degree", 4 * n)?,
            adj_fill: z("adj_fill", 4 * n)?,
            adj_start: z("adj_start", 4 * (n + 1))?,
            adj: z("adj", 8 * cap)?,
            lam_prev: z("lam_prev", 4 * cap)?,
            y: z("y", 4 * cap)?,
            work: z("work", 4 * cap.max(n))?,
            work2: z("work2", 4 * cap)?,
            active: z("active", 4 * cap)?,
            ones: gpu.upload("ones", &vec![1.0f32; cap as usize])?,
            partials: z("partials", 4 * reduction_slices(cap.max(n) as usize).1 as u64)?,
        })
    }

    pub fn capacity(&self) -> usize {
        self.prm.capacity as usize
    }
}

/// The recorded dispatch lists of one set of buffers.
struct Lists {
    /// The particle grid alone (the first dispatches of `build`), for the cover.
    grid: Vec<Dispatch>,
    build: Vec<Dispatch>,
    iterate: Vec<Dispatch>,
    check: Vec<Dispatch>,
}

fn lists(gpu: &Gpu, k: &Kernels, b: &ContactBuffers, cells: usize, method: Method) -> Result<Lists> {
    let (n, cap) = (b.prm.n_particles as usize, b.capacity());
    let o = Ops { gpu, k, scalars: &b.scalars, partials: &b.partials };
    let d = |entry: &'static str, items: usize, binds: &[(u32, &wgpu::Buffer)]| -> Dispatch {
        let mut all = vec![(0, &b.uniform)];
        all.extend_from_slice(binds);
        Dispatch { entry, bind: k.bind(gpu, entry, &all), groups: k.groups(items as u32, 64) }
    };
    let one = |entry: &'static str, binds: &[(u32, &wgpu::Buffer)]| -> Dispatch { Dispatch { entry, bind: k.bind(gpu, entry, binds), groups: (1, 1) } };
    let visit = [
        (1, &b.shape),
        (2, &b.cell_of),
        (5, &b.cell_start),
        (6, &b.sorted),
        (7, &b.solids),
        (8, &b.wall_cells),
        (9, &b.scalars),
        (11, &b.owned_start),
        (12, &b.pairs),
        (13, &b.geometry),
        (14, &b.lambda),
        (15, &b.prev_start),
        (16, &b.prev_pairs),
        (17, &b.prev_lambda),
    ];
    let mut count_binds = visit.to_vec();
    count_binds.push((10, &b.owned_count));
    let mut grid = vec![d("grid_clear", cells, &[(3, &b.cell_count), (4, &b.cell_fill)]), d("grid_count", n, &[(1, &b.shape), (2, &b.cell_of), (3, &b.cell_count)])];
    grid.extend(o.scan(cells, &b.cell_count, &b.cell_start)?);
    grid.extend([d("grid_fill", n, &[(2, &b.cell_of), (4, &b.cell_fill), (5, &b.cell_start), (6, &b.sorted)]), d("grid_sort", cells, &[(5, &b.cell_start), (6, &b.sorted)])]);
    let mut build = grid.clone();
    build.push(d("particle_speed", n, &[(1, &b.shape), (10, &b.v_hat), (17, &b.work)]));
    build.extend(o.max(n, &b.work, cslot::VMAX));
    build.push(d("constraints_count", n, &count_binds));
    build.extend(o.scan(n, &b.owned_count, &b.owned_start)?);
    build.extend([d("constraints_fill", n, &visit), d("adjacency_clear", n, &[(5, &b.degree), (6, &b.adj_fill)]), d("adjacency_count", cap, &[(2, &b.owned_start), (3, &b.pairs), (5, &b.degree)])]);
    build.extend(o.scan(n, &b.degree, &b.adj_start)?);
    build.extend([
        d("adjacency_fill", cap, &[(2, &b.owned_start), (3, &b.pairs), (6, &b.adj_fill), (7, &b.adj_start), (8, &b.adj)]),
        d("adjacency_sort", n, &[(7, &b.adj_start), (8, &b.adj)]),
        d("contact_bound", cap, &[(1, &b.shape), (2, &b.owned_start), (3, &b.pairs), (7, &b.adj_start), (17, &b.work)]),
    ]);
    build.extend(o.max(cap, &b.work, cslot::BOUND));
    build.extend([d("contact_setup", 1, &[(2, &b.owned_start), (9, &b.scalars)]), o.copy(cap, &b.lambda, &b.y)]);
    let velocity =
        |lam: &wgpu::Buffer, out: &wgpu::Buffer| d("contact_velocity", n, &[(1, &b.shape), (3, &b.pairs), (4, &b.geometry), (7, &b.adj_start), (8, &b.adj), (10, &b.v_hat), (11, lam), (12, out)]);
    let mut iterate = vec![
        velocity(&b.y, &b.vy),
        d("contact_dual", cap, &[(2, &b.owned_start), (3, &b.pairs), (4, &b.geometry), (9, &b.scalars), (13, &b.vy), (14, &b.lambda), (15, &b.lam_prev), (16, &b.y), (17, &b.work)]),
    ];
    if method == Method::Nesterov {
        iterate.extend(o.dot(cap, &b.work, &b.ones, cslot::UPHILL));
        iterate.push(one("nesterov_momentum", &[(9, &b.scalars)]));
    }
    iterate.push(d("contact_extrapolate", cap, &[(2, &b.owned_start), (9, &b.scalars), (14, &b.lambda), (15, &b.lam_prev), (16, &b.y)]));
    let mut check = vec![
        velocity(&b.lambda, &b.v),
        d("contact_residual", cap, &[(2, &b.owned_start), (3, &b.pairs), (4, &b.geometry), (13, &b.v), (14, &b.lambda), (17, &b.work), (18, &b.work2), (19, &b.active)]),
    ];
    check.extend(o.max(cap, &b.work, cslot::VIOL));
    check.extend(o.max(cap, &b.work2, cslot::COMP));
    check.extend(o.dot(cap, &b.active, &b.ones, cslot::ACTIVE));
    Ok(Lists { grid, build, iterate, check })
}

/// The projection on the device for one set of particles (indices stay fixed through a run;
/// a removed particle keeps its slot with radius 0).
pub struct DeviceContact {
    pub layout: ContactLayout,
    pub buffers: ContactBuffers,
    pub settings: DeviceProjection,
    lists: Lists,
    staging: wgpu::Buffer,
}

impl DeviceContact {
    pub fn new(gpu: &Gpu, k: &Kernels, layout: ContactLayout, settings: DeviceProjection) -> Result<DeviceContact> {
        let have = gpu.limits.max_storage_buffers_per_shader_stage;
        if have < STORAGE_BUFFERS_NEEDED {
            bail!("GPU `{}`: the contact kernels bind {STORAGE_BUFFERS_NEEDED} storage buffers, the adapter allows {have} per stage; use --backend cpu", gpu.adapter.name);
        }
        let buffers = ContactBuffers::new(gpu, &layout, layout.prm.capacity)?;
        let lists = lists(gpu, k, &buffers, layout.n_cells(), settings.method)?;
        Ok(DeviceContact { layout, buffers, settings, lists, staging: gpu.staging(4 * cslot::COUNT as u64) })
    }

    /// Writes positions, radii, masses and the a-priori velocities V̂ of the particles.
    pub fn upload(&self, gpu: &Gpu, shape: &[[f32; 4]], v_hat: &[[f32; 2]]) {
        gpu.queue.write_buffer(&self.buffers.shape, 0, bytemuck::cast_slice(shape));
        gpu.queue.write_buffer(&self.buffers.v_hat, 0, bytemuck::cast_slice(v_hat));
    }

    /// Doubles the capacity past `needed`, keeping the previous step's multipliers. The
    /// per-particle buffers move over unchanged, so kernels bound to them elsewhere (the body
    /// stages) stay valid.
    fn grow(&mut self, gpu: &Gpu, k: &Kernels, needed: usize) -> Result<()> {
        let mut new = ContactBuffers::new(gpu, &self.layout, (2 * needed) as u32)?;
        let old = &mut self.buffers;
        std::mem::swap(&mut new.shape, &mut old.shape);
        std::mem::swap(&mut new.v_hat, &mut old.v_hat);
        std::mem::swap(&mut new.v, &mut old.v);
        std::mem::swap(&mut new.prev_start, &mut old.prev_start);
        // The grid and the scalars do not depend on the capacity, and correct_velocity and
        // reinject_bodies are bound to them.
        std::mem::swap(&mut new.scalars, &mut old.scalars);
        std::mem::swap(&mut new.cell_of, &mut old.cell_of);
        std::mem::swap(&mut new.cell_start, &mut old.cell_start);
        std::mem::swap(&mut new.sorted, &mut old.sorted);
        let cap = old.capacity() as u64;
        gpu.submit(|enc| {
            enc.copy_buffer_to_buffer(&old.prev_pairs, 0, &new.prev_pairs, 0, 8 * cap);
            enc.copy_buffer_to_buffer(&old.prev_lambda, 0, &new.prev_lambda, 0, 4 * cap);
        });
        self.lists = lists(gpu, k, &new, self.layout.n_cells(), self.settings.method)?;
        self.buffers = new;
        Ok(())
    }

    fn scalars(&self, gpu: &Gpu) -> Result<Vec<f32>> {
        gpu.read_via(&self.staging, &self.buffers.scalars, cslot::COUNT)
    }

    /// Builds the constraints from the uploaded state and projects V̂; the result is in
    /// `buffers.v`, the multipliers in `buffers.lambda` (the next call's warm start).
    pub fn project(&mut self, gpu: &Gpu, k: &Kernels) -> Result<ProjectionReport> {
        let (b, n) = (&self.buffers, self.layout.prm.n_particles as u64);
        let cap = b.capacity() as u64;
        gpu.submit(|enc| {
            enc.copy_buffer_to_buffer(&b.owned_start, 0, &b.prev_start, 0, 4 * (n + 1));
            enc.copy_buffer_to_buffer(&b.pairs, 0, &b.prev_pairs, 0, 8 * cap);
            enc.copy_buffer_to_buffer(&b.lambda, 0, &b.prev_lambda, 0, 4 * cap);
        });
        run(gpu, k, &[&self.lists.build, &self.lists.check]);
        let mut s = self.scalars(gpu)?;
        let total = s[cslot::TOTAL] as usize;
        if total > self.buffers.capacity() {
            self.grow(gpu, k, total)?;
            run(gpu, k, &[&self.lists.build, &self.lists.check]);
            s = self.scalars(gpu)?;
        }
        let tol = self.settings.tolerance as f32;
        let mut iterations = 0;
        while !(s[cslot::VIOL] <= tol && s[cslot::COMP] <= tol) && iterations < self.settings.max_iter {
            let batch = self.settings.check_every.min(self.settings.max_iter - iterations);
            run_repeated(gpu, k, &[&self.lists.iterate], batch);
            run(gpu, k, &[&self.lists.check]);
            iterations += batch;
            s = self.scalars(gpu)?;
            if !s[cslot::VIOL].is_finite() || !s[cslot::COMP].is_finite() {
                bail!("the device contact projection produced a non-finite residual after {iterations} iterations (largest violation {:e}, complementarity {:e})", s[cslot::VIOL], s[cslot::COMP]);
            }
        }
        Ok(ProjectionReport {
            iterations,
            max_violation: s[cslot::VIOL] as f64,
            active: s[cslot::ACTIVE].round() as usize,
            constraints: s[cslot::TOTAL] as usize,
            converged: s[cslot::VIOL] <= tol && s[cslot::COMP] <= tol,
        })
    }

    /// Sorts the uploaded positions into the particle grid (cell_start, sorted).
    pub fn build_grid(&self, gpu: &Gpu, k: &Kernels) {
        run(gpu, k, &[&self.lists.grid]);
    }

    pub fn velocities(&self, gpu: &Gpu) -> Result<Vec<[f32; 2]>> {
        gpu.read(&self.buffers.v, self.layout.prm.n_particles as usize)
    }
}
