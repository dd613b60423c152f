//! Preconditioned conjugate gradients on the device for an SPD CSR matrix, in f32. Every
//! iteration's scalars stay on the device (pcg.wgsl), and so does the stop: every
//! CHECK_INTERVAL iterations the true residual ‖b − A x‖ is computed (in f32 the recurrence
//! residual keeps falling after the true one stalls, DESIGN.md §3), and once the solve has
//! converged or stalled `cg_check` gives every later dispatch of the solve zero workgroups.
//! Batches of iterations are recorded into one command buffer each, and only the gate's state
//! is read back after a batch.

use super::kernels::{Dispatch, Kernels};
use super::multigrid::DeviceHierarchy;
use super::ops::Ops;
use super::twins::{slot, BlockTables};
use super::Gpu;
use anyhow::Result;

/// Iterations between two device checks of the true residual. A check every 2 iterations cut
/// the inner count by a quarter to a half (pipe-100's step 350 → 264), but the solves then
/// stopped at their 1e-3 where every 10 ran past it, and the f64 refinement of the stability
/// bench's box stalled at 8.7e-7 for the weaker corrections; at 10 its histories are the old
/// ones to the last digit.
pub const CHECK_INTERVAL: usize = 10;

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
    /// Where the gate's state comes back, reused by every read-back.
    staging: wgpu::Buffer,
    /// The gate's opening, the initial residual and direction, and the check at 0 iterations.
    setup: Vec<Dispatch>,
    iteration: Vec<Dispatch>,
    check: Vec<Dispatch>,
    /// cg_check after CHECK_INTERVAL iterations (never gated: it closes the gate).
    close: Dispatch,
    /// The workgroup counts of `iteration` and then `check`, three words each, which the
    /// device reads for every gated dispatch (STORAGE | INDIRECT).
    args: wgpu::Buffer,
    /// Iterations of the last converged solve: the next one records that many before its
    /// first read-back (the Uzawa iteration's solves of one matrix take about the
    /// same count each, and a read-back drains the queue).
    expected: std::cell::Cell<usize>,
}

/// Uniform of pcg.wgsl's gate kernels.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Gate {
    /// Iterations since the last check (0 at the check before the first).
    pub every: u32,
    /// Words of the indirect counts, three per gated dispatch.
    pub words: u32,
    pub pad: [u32; 2],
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
        let scalars = gpu.zeros("cg scalars", 4 * slot::PCG_COUNT as u64)?;
        let (_, m) = reduction_slices(n);
        let partials = gpu.zeros("partials", 4 * m as u64)?;
        let o = Ops { gpu, k, scalars: &scalars, partials: &partials };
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
        let counts: Vec<u32> = iteration.iter().chain(&check).flat_map(|d| [d.groups.0, d.groups.1, 1]).collect();
        let args = gpu.upload_indirect("pcg gate", &counts)?;
        let full = gpu.upload("pcg gate counts", &counts)?;
        let gate = |every: usize, entry: &'static str, with_counts: bool| {
            let u = gpu.uniform("pcg gate", &Gate { every: every as u32, words: counts.len() as u32, pad: [0; 2] });
            let mut binds = vec![(0, &scalars), (1, &u), (2, &args)];
            if with_counts {
                binds.push((3, &full));
            }
            Dispatch { entry, bind: k.bind(gpu, entry, &binds), groups: (1, 1) }
        };
        let mut setup = vec![gate(0, "cg_open", true), o.residual(a, &x, &b, &r)];
        setup.extend(precondition(&o, &d, &r, &z));
        setup.push(o.copy(n, &z, &p));
        setup.extend(o.dot(n, &r, &z, slot::RZ));
        setup.extend(o.dot(n, &b, &b, slot::BB));
        // The check at 0 iterations: r is b − A x there, as the check's own product would give.
        setup.extend(o.dot(n, &r, &r, slot::TRUE_RR));
        setup.extend(o.dot(n, &r, &r, slot::RECURRENCE_RR));
        setup.push(gate(0, "cg_check", false));
        let close = gate(CHECK_INTERVAL, "cg_check", false);
        let staging = gpu.staging(4 * slot::PCG_COUNT as u64);
        Ok(Pcg { n, b, x, inv_diag: d, scalars, staging, setup, iteration, check, close, args, expected: Default::default() })
    }

    /// Solves A x = b from x0, reading the gate back every `check_every` iterations.
    #[allow(clippy::too_many_arguments)] // one argument per binding or setting, as the kernels take them
    pub fn solve(&self, gpu: &Gpu, k: &Kernels, b: &[f32], x0: &[f32], tol: f64, max_iter: usize, check_every: usize) -> Result<(Vec<f32>, PcgReport)> {
        gpu.queue.write_buffer(&self.b, 0, bytemuck::cast_slice(b));
        gpu.queue.write_buffer(&self.x, 0, bytemuck::cast_slice(x0));
        let report = self.solve_device(gpu, k, tol, max_iter, check_every)?;
        Ok((gpu.read(&self.x, self.n)?, report))
    }

    /// The same on the device: `b` and the initial `x` are already in `self.b` and `self.x`
    /// (filled by earlier commands). The device stops the solve (pcg.wgsl's cg_check) at the
    /// first check, every CHECK_INTERVAL iterations, where the true residual is below `tol`;
    /// where, from 10 iterations on (as when the host checked every 10), it lies 100× above the
    /// recurrence residual (the f32 rounding of the iterate and of b − A x, their floor: on a
    /// penalized A above 1e-2, and later checks find the same true residual; exact CG's
    /// plateaus keep the two together); where it lies 10× above it and has not fallen by 1% in
    /// 30 iterations below 1e-2; where it has not fallen in 1,000 at all; or where it is not
    /// finite. The host records batches of iterations (the first as long as the last converged
    /// solve, then `check_every`), up to `max_iter` (at least one block), and reads the gate's
    /// state after each.
    pub fn solve_device(&self, gpu: &Gpu, k: &Kernels, tol: f64, max_iter: usize, check_every: usize) -> Result<PcgReport> {
        let tol_rr = (tol * tol) as f32;
        gpu.queue.write_buffer(&self.scalars, (4 * slot::TOL_RR) as u64, bytemuck::bytes_of(&tol_rr));
        let max_blocks = (max_iter / CHECK_INTERVAL).max(1);
        let blocks_of = |iterations: usize| iterations.div_ceil(CHECK_INTERVAL).max(1);
        let expected = self.expected.get();
        let mut batch = blocks_of(if expected > 0 { expected } else { check_every }).min(max_blocks);
        let mut blocks = 0;
        let mut first = true;
        let s = loop {
            self.record(gpu, k, std::mem::take(&mut first), batch);
            blocks += batch;
            let s: Vec<f32> = gpu.read_via(&self.staging, &self.scalars, slot::PCG_COUNT)?;
            if s[slot::DONE] != 0.0 || blocks >= max_blocks {
                break s;
            }
            batch = blocks_of(check_every).min(max_blocks - blocks);
        };
        let bb = if s[slot::BB] > 0.0 { s[slot::BB] as f64 } else { 1.0 };
        let report = PcgReport { iterations: s[slot::ITERATIONS] as usize, true_relative_residual: (s[slot::TRUE_RR] as f64 / bb).sqrt(), converged: s[slot::CONVERGED] != 0.0 };
        if report.converged {
            self.expected.set(report.iterations);
        }
        Ok(report)
    }

    /// One command buffer: the setup where `opening`, then `blocks` gated blocks of
    /// CHECK_INTERVAL iterations and a check each.
    fn record(&self, gpu: &Gpu, k: &Kernels, opening: bool, blocks: usize) {
        gpu.submit(|enc| {
            let mut pass = enc.begin_compute_pass(&Default::default());
            if opening {
                self.setup.iter().for_each(|d| d.record(k, &mut pass));
            }
            let checked = self.iteration.len();
            for _ in 0..blocks {
                for _ in 0..CHECK_INTERVAL {
                    self.iteration.iter().enumerate().for_each(|(j, d)| d.record_indirect(k, &mut pass, &self.args, 12 * j as u64));
                }
                self.check.iter().enumerate().for_each(|(j, d)| d.record_indirect(k, &mut pass, &self.args, 12 * (checked + j) as u64));
                self.close.record(k, &mut pass);
            }
        });
    }

    /// One iteration's dispatches (for `bench`; the iterate is whatever b and x hold).
    pub fn iteration(&self) -> &[Dispatch] {
        &self.iteration
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_gates_stall_rule_is_its_twins() {
        let source = include_str!("../../shaders/pcg.wgsl");
        use crate::gpu::twins::{FLOOR_AFTER, FLOOR_GAP2, GIVE_UP_ITERATIONS, STALL_GAP2, STALL_ITERATIONS};
        for (name, value) in [("FLOOR_GAP2", FLOOR_GAP2), ("FLOOR_AFTER", FLOOR_AFTER), ("STALL_GAP2", STALL_GAP2), ("STALL", STALL_ITERATIONS), ("GIVE_UP", GIVE_UP_ITERATIONS)] {
            let line = source.lines().find(|l| l.starts_with(&format!("const {name}: f32 = "))).unwrap_or_else(|| panic!("pcg.wgsl has no {name}"));
            let wgsl: f32 = line.trim_end_matches(';').rsplit(' ').next().unwrap().parse().unwrap();
            assert_eq!(wgsl, value, "{name}");
        }
    }

    #[test]
    fn band_rows_is_the_kernels_vector_length() {
        let source = include_str!("../../shaders/band_solve.wgsl");
        assert!(source.contains(&format!("const ROWS: u32 = {}u;", super::BAND_ROWS)));
        assert!(super::band_solve_fits(super::BAND_ROWS, 127) && !super::band_solve_fits(super::BAND_ROWS + 1, 1) && !super::band_solve_fits(4000, 1200));
    }
}
