//! Preconditioned conjugate gradients on the device for an SPD CSR matrix, in f32. Every
//! iteration's scalars stay on the device (pcg.wgsl); `check_every` iterations are recorded into
//! one command buffer, and only then is the true residual ‖b − A x‖ computed and read back (in
//! f32 the recurrence residual keeps falling after the true one stalls, DESIGN.md §3).

use super::kernels::{Dispatch, Kernels};
use super::multigrid::DeviceHierarchy;
use super::ops::{run, run_repeated, Ops};
use super::twins::{slot, BlockTables};
use super::Gpu;
use anyhow::Result;

/// Uniform of spmv.wgsl: the item count.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Dims {
    pub n: u32,
    pub pad: [u32; 3],
}

/// Uniform of blas.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Op {
    pub n: u32,
    pub slot: u32,
    pub sign: f32,
    pub pad: u32,
}

/// Uniform of reduce.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Red {
    pub n: u32,
    pub per_group: u32,
    pub m: u32,
    pub slot: u32,
}

/// Slice length per workgroup of a reduction over n entries: at least 1024, and few enough
/// slices for one workgroup to sum the partials quickly.
pub fn reduction_slices(n: usize) -> (u32, u32) {
    let per = n.div_ceil(16_384).max(1024).next_multiple_of(256);
    (per as u32, n.div_ceil(per).max(1) as u32)
}

/// A CSR matrix on the device.
#[derive(Clone)]
pub struct DeviceCsr {
    pub n: usize,
    pub row_ptr: wgpu::Buffer,
    pub col_idx: wgpu::Buffer,
    pub values: wgpu::Buffer,
}

impl DeviceCsr {
    pub fn upload(gpu: &Gpu, row_ptr: &[u32], col_idx: &[u32], values: &[f32]) -> Result<DeviceCsr> {
        Ok(DeviceCsr { n: row_ptr.len() - 1, row_ptr: gpu.upload("row_ptr", row_ptr)?, col_idx: gpu.upload("col_idx", col_idx)?, values: gpu.upload("values", values)? })
    }
}

/// A group of block-Jacobi blocks on the device (BlockTables' layout); the inverses are
/// zeros where the device computes them (cluster::DeviceSchur), and absent where the blocks
/// are applied through their band factors (the setup then makes no inverses).
pub struct DeviceBlocks {
    pub rows: usize,
    pub row_block: wgpu::Buffer,
    pub row_local: wgpu::Buffer,
    pub block_start: wgpu::Buffer,
    pub block_entries: wgpu::Buffer,
    pub block_dofs: wgpu::Buffer,
    pub inverses: Option<wgpu::Buffer>,
    /// Where the blocks are applied through their band factors instead of the inverses.
    pub band: Option<DeviceBand>,
}

/// A group's f32 band factors on the device (cluster.wgsl's cluster_band writes them): with
/// them its blocks are applied by two triangular sweeps (band_solve.wgsl), which read the band
/// twice (pipe-100: 5.6M entries) where the dense inverses hold 19.1M.
pub struct DeviceBand {
    pub block_band: wgpu::Buffer,
    pub band_offset: wgpu::Buffer,
    pub by_column: wgpu::Buffer,
    pub by_row: wgpu::Buffer,
    pub n_blocks: u32,
}

/// A check whose recurrence residual lies below this fraction of the true residual finds the
/// f32 iterate at its floor: in exact arithmetic the two are equal, and once rounding parts
/// them the true residual stays where it was (a 20-disk step at ε = 1e-4: 430 inner
/// iterations with this rule, 720 when the floor needed three checks to be believed).
const FLOOR_GAP: f64 = 1e-2;

/// The most rows of a block band_solve.wgsl holds in workgroup memory (its ROWS): every block's
/// (cpu::MAX_BLOCK).
pub const BAND_ROWS: u32 = crate::cpu::MAX_BLOCK as u32;

/// Whether band_solve.wgsl applies a block of m rows and half band `band`: its rows fit the
/// workgroup's vector, and each lane's loops (1 + ⌈band / 128⌉ per row and sweep) stay within
/// llvmpipe's 65,535 iterations per invocation.
pub fn band_solve_fits(m: u32, band: u32) -> bool {
    m <= BAND_ROWS && 2 * m as u64 * (1 + band.div_ceil(128)) as u64 + 3 * m.div_ceil(128) as u64 <= 60_000
}

/// Whether band_solve.wgsl applies every block of group `t` (band_solve_fits).
pub fn group_sweeps(t: &BlockTables) -> bool {
    (0..t.block_band.len()).all(|b| band_solve_fits(t.block_start[b + 1] - t.block_start[b], t.block_band[b]))
}

/// Uniform of band_solve.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Sweep {
    blocks: u32,
    pad: [u32; 3],
}

impl DeviceBlocks {
    pub fn upload(gpu: &Gpu, t: &BlockTables) -> Result<DeviceBlocks> {
        Self::upload_with(gpu, t, Some(Self::inverses(gpu, t)?))
    }

    /// The inverses' buffer of `t`: its inverses, or zeros where the device computes them.
    pub fn inverses(gpu: &Gpu, t: &BlockTables) -> Result<wgpu::Buffer> {
        match t.inverses.is_empty() {
            true => gpu.zeros("inverses", 4 * t.entries() as u64),
            false => gpu.upload("inverses", &t.inverses),
        }
    }

    /// The tables with `inverses` as their inverses' buffer (None: the blocks are applied
    /// through band factors, which the caller adds).
    pub fn upload_with(gpu: &Gpu, t: &BlockTables, inverses: Option<wgpu::Buffer>) -> Result<DeviceBlocks> {
        Ok(DeviceBlocks {
            rows: t.rows(),
            row_block: gpu.upload("row_block", &t.row_block)?,
            row_local: gpu.upload("row_local", &t.row_local)?,
            block_start: gpu.upload("block_start", &t.block_start)?,
            block_entries: gpu.upload("block_entries", &t.block_entries)?,
            block_dofs: gpu.upload("block_dofs", &t.block_dofs)?,
            inverses,
            band: None,
        })
    }

    /// z at the blocks' rows = the blocks' inverses of A times r: by the dense inverses
    /// (precond.wgsl's block_jacobi), or by the band factors' two sweeps where the group has
    /// them (band_solve.wgsl's block_band_solve).
    pub fn apply(&self, gpu: &Gpu, k: &Kernels, r: &wgpu::Buffer, z: &wgpu::Buffer) -> Dispatch {
        match (&self.band, &self.inverses) {
            (Some(band), _) => self.band_sweeps(gpu, k, band, r, z),
            (None, Some(inverses)) => self.inverse_product(gpu, k, inverses, r, z),
            (None, None) => unreachable!("a group without inverses has band factors"),
        }
    }

    /// z at the blocks' rows = their dense inverses times r (precond.wgsl's block_jacobi).
    pub fn inverse_product(&self, gpu: &Gpu, k: &Kernels, inverses: &wgpu::Buffer, r: &wgpu::Buffer, z: &wgpu::Buffer) -> Dispatch {
        let u = gpu.uniform("blocks", &Dims { n: self.rows as u32, pad: [0; 3] });
        let binds = [(0, &u), (1, &self.row_block), (2, &self.row_local), (3, &self.block_start), (4, &self.block_entries), (5, &self.block_dofs), (6, inverses), (7, r), (8, z)];
        Dispatch { entry: "block_jacobi", bind: k.bind(gpu, "block_jacobi", &binds), groups: k.groups(self.rows as u32, 64) }
    }

    /// z at the blocks' rows = L⁻ᵀ L⁻¹ r by `band`'s factors (band_solve.wgsl's block_band_solve).
    pub fn band_sweeps(&self, gpu: &Gpu, k: &Kernels, band: &DeviceBand, r: &wgpu::Buffer, z: &wgpu::Buffer) -> Dispatch {
        let u = gpu.uniform("band sweep", &Sweep { blocks: band.n_blocks, pad: [0; 3] });
        let binds = [(0, &u), (1, &self.block_start), (2, &self.block_dofs), (3, &band.block_band), (4, &band.band_offset), (5, &band.by_column), (6, &band.by_row), (7, r), (8, z)];
        Dispatch { entry: "block_band_solve", bind: k.bind(gpu, "block_band_solve", &binds), groups: k.groups(band.n_blocks, 1) }
    }
}

/// What a solve reached.
#[derive(Clone, Copy, Debug)]
pub struct PcgReport {
    pub iterations: usize,
    /// ‖b − A x‖ / ‖b‖, computed from x (not the recurrence).
    pub true_relative_residual: f64,
    pub converged: bool,
}

pub struct Pcg {
    n: usize,
    pub b: wgpu::Buffer,
    pub x: wgpu::Buffer,
    /// 1 / diag(A), the point-Jacobi part of the preconditioner.
    pub inv_diag: wgpu::Buffer,
    scalars: wgpu::Buffer,
    /// Where the convergence scalars come back, reused by every check.
    staging: wgpu::Buffer,
    setup: Vec<Dispatch>,
    iteration: Vec<Dispatch>,
    check: Vec<Dispatch>,
    /// Iterations of the last converged solve: the next one runs nearly that many before its
    /// first check (the Uzawa iteration's solves of one matrix take about the same count each,
    /// and a check is a read-back that drains the queue).
    expected: std::cell::Cell<usize>,
}

impl Pcg {
    /// A Jacobi-preconditioned CG for `a`, with `inv_diag` = 1 / diag(A).
    pub fn new(gpu: &Gpu, k: &Kernels, a: &DeviceCsr, inv_diag: &[f32]) -> Result<Pcg> {
        Pcg::with_blocks(gpu, k, a, inv_diag, &[])
    }

    /// The same with dense blocks overriding Jacobi on their rows (block Jacobi), in groups of
    /// one storage binding each (BlockTables::groups).
    pub fn with_blocks(gpu: &Gpu, k: &Kernels, a: &DeviceCsr, inv_diag: &[f32], groups: &[BlockTables]) -> Result<Pcg> {
        let blocks = groups.iter().map(|t| DeviceBlocks::upload(gpu, t)).collect::<Result<Vec<_>>>()?;
        Pcg::with_device_blocks(gpu, k, a, gpu.upload("inv_diag", inv_diag)?, &blocks)
    }

    /// The same with the groups and A's inverse diagonal `d` already on the device.
    pub fn with_device_blocks(gpu: &Gpu, k: &Kernels, a: &DeviceCsr, d: wgpu::Buffer, groups: &[DeviceBlocks]) -> Result<Pcg> {
        Pcg::build(gpu, k, a, d, &|o, d, r, z| {
            let mut list = vec![o.mul(a.n, r, d, z)];
            list.extend(groups.iter().filter(|t| t.rows > 0).map(|t| t.apply(gpu, k, r, z)));
            list
        })
    }

    /// A CG for `a` preconditioned by one V-cycle of `mg` (its structure); `d` = 1 / diag(A)
    /// is kept for the tables that patch it but does not precondition.
    pub fn with_multigrid(gpu: &Gpu, k: &Kernels, a: &DeviceCsr, d: wgpu::Buffer, mg: &DeviceHierarchy) -> Result<Pcg> {
        Pcg::build(gpu, k, a, d, &|_, _, r, z| mg.cycle(gpu, k, a, r, z))
    }

    /// The solver around `precondition(ops, d, r, z)`, the dispatches that write z = M⁻¹ r.
    fn build(gpu: &Gpu, k: &Kernels, a: &DeviceCsr, d: wgpu::Buffer, precondition: &dyn Fn(&Ops, &wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer) -> Vec<Dispatch>) -> Result<Pcg> {
        let n = a.n;
        let bytes = 4 * n as u64;
        let vec = |name: &str| gpu.zeros(name, bytes);
        let (b, x, r, z, p, ap, t) = (vec("b")?, vec("x")?, vec("r")?, vec("z")?, vec("p")?, vec("ap")?, vec("true residual")?);
        let scalars = gpu.zeros("cg scalars", 4 * slot::COUNT as u64)?;
        let (_, m) = reduction_slices(n);
        let partials = gpu.zeros("partials", 4 * m as u64)?;
        let o = Ops { gpu, k, scalars: &scalars, partials: &partials };
        let mut setup = vec![o.residual(a, &x, &b, &r)];
        setup.extend(precondition(&o, &d, &r, &z));
        setup.push(o.copy(n, &z, &p));
        setup.extend(o.dot(n, &r, &z, slot::RZ));
        setup.extend(o.dot(n, &b, &b, slot::BB));
        let mut iteration = vec![o.spmv(a, &p, &ap)];
        iteration.extend(o.dot(n, &p, &ap, slot::PAP));
        iteration.push(o.scalar("cg_alpha"));
        iteration.push(o.axpy(n, slot::ALPHA, 1.0, &p, &x));
        iteration.push(o.axpy(n, slot::ALPHA, -1.0, &ap, &r));
        iteration.extend(precondition(&o, &d, &r, &z));
        iteration.extend(o.dot(n, &r, &z, slot::RZ_NEW));
        iteration.push(o.scalar("cg_beta"));
        iteration.push(o.xpay(n, slot::BETA, &z, &p));
        let mut check = vec![o.residual(a, &x, &b, &t)];
        check.extend(o.dot(n, &t, &t, slot::TRUE_RR));
        check.extend(o.dot(n, &r, &r, slot::RECURRENCE_RR));
        let staging = gpu.staging(4 * slot::COUNT as u64);
        Ok(Pcg { n, b, x, inv_diag: d, scalars, staging, setup, iteration, check, expected: Default::default() })
    }

    /// Solves A x = b from x0, checking the true residual every `check_every` iterations.
    pub fn solve(&self, gpu: &Gpu, k: &Kernels, b: &[f32], x0: &[f32], tol: f64, max_iter: usize, check_every: usize) -> Result<(Vec<f32>, PcgReport)> {
        gpu.queue.write_buffer(&self.b, 0, bytemuck::cast_slice(b));
        gpu.queue.write_buffer(&self.x, 0, bytemuck::cast_slice(x0));
        let report = self.solve_device(gpu, k, tol, max_iter, check_every)?;
        Ok((gpu.read(&self.x, self.n)?, report))
    }

    /// The same on the device: `b` and the initial `x` are already in `self.b` and `self.x`
    /// (filled by earlier commands); only the residual scalars are read back.
    pub fn solve_device(&self, gpu: &Gpu, k: &Kernels, tol: f64, max_iter: usize, check_every: usize) -> Result<PcgReport> {
        let mut iterations = 0;
        // After a converged solve the first batch follows the setup unchecked: the initial
        // residual's read-back would only say it is not yet small (a zero right-hand side stays
        // zero, CG's scalars guard their divisions).
        let (mut rel, mut recurrence) = match self.expected.get() {
            0 => {
                run(gpu, k, &[&self.setup, &self.check]);
                self.relative_residuals(gpu)?
            }
            _ => {
                run(gpu, k, &[&self.setup]);
                (f64::INFINITY, f64::INFINITY)
            }
        };
        // f32 stalls: stop at the first check where the true residual lies 100× above the
        // recurrence residual (the iterate's own f32 rounding, its floor: on a penalized A above
        // 1e-2, and the checks after it find the same true residual; exact CG's plateaus keep
        // the two together), or when the true residual has not fallen by 1% over three checks
        // and is below 1e-2; else after a hundred.
        let stalled = |rel: f64, best: f64, since: usize, recurrence: f64| recurrence < FLOOR_GAP * rel || (since >= 3 && best < 1e-2) || since >= 100;
        let (mut best, mut since_best) = (rel, 0);
        let mut first = self.expected.get().saturating_sub(check_every).max(check_every);
        while rel > tol && iterations < max_iter && !stalled(rel, best, since_best, recurrence) {
            let batch = std::mem::replace(&mut first, check_every).min(max_iter - iterations).max(1);
            run_repeated(gpu, k, &[&self.iteration], batch);
            run(gpu, k, &[&self.check]);
            iterations += batch;
            (rel, recurrence) = self.relative_residuals(gpu)?;
            if !rel.is_finite() {
                break;
            }
            if rel < 0.99 * best {
                (best, since_best) = (rel, 0);
            } else {
                since_best += 1;
            }
        }
        if rel <= tol {
            self.expected.set(iterations);
        }
        Ok(PcgReport { iterations, true_relative_residual: rel, converged: rel <= tol })
    }

    /// One iteration's dispatches (for `bench`; the iterate is whatever b and x hold).
    pub fn iteration(&self) -> &[Dispatch] {
        &self.iteration
    }

    /// The true and the recurrence residual at the last check, relative to ‖b‖.
    fn relative_residuals(&self, gpu: &Gpu) -> Result<(f64, f64)> {
        let s: Vec<f32> = gpu.read_via(&self.staging, &self.scalars, slot::COUNT)?;
        let bb = if s[slot::BB] > 0.0 { s[slot::BB] as f64 } else { 1.0 };
        Ok(((s[slot::TRUE_RR] as f64 / bb).sqrt(), (s[slot::RECURRENCE_RR] as f64 / bb).sqrt()))
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn band_rows_is_the_kernels_vector_length() {
        let source = include_str!("../../shaders/band_solve.wgsl");
        assert!(source.contains(&format!("const ROWS: u32 = {}u;", super::BAND_ROWS)));
        assert!(super::band_solve_fits(super::BAND_ROWS, 127) && !super::band_solve_fits(super::BAND_ROWS + 1, 1) && !super::band_solve_fits(4000, 1200));
    }
}
