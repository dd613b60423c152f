//! Recording helpers: each returns the dispatch of one kernel on given device buffers, with its
//! uniform, so solvers are written as lists of named vector operations built once.

use super::kernels::{Dispatch, Kernels};
use super::pcg::{reduction_slices, DeviceCsr, Dims, Op, Red};
use super::Gpu;
use anyhow::Result;

pub struct Ops<'a> {
    pub gpu: &'a Gpu,
    pub k: &'a Kernels,
    /// Device scalars the BLAS kernels read and the reductions write.
    pub scalars: &'a wgpu::Buffer,
    /// Scratch for reduction partials, sized for the longest vector.
    pub partials: &'a wgpu::Buffer,
}

impl Ops<'_> {
    pub fn spmv(&self, a: &DeviceCsr, x: &wgpu::Buffer, y: &wgpu::Buffer) -> Dispatch {
        let dims = self.gpu.uniform("dims", &Dims { n: a.n as u32, pad: [0; 3] });
        Dispatch { entry: "spmv", bind: self.k.bind(self.gpu, "spmv", &[(0, &dims), (1, &a.row_ptr), (2, &a.col_idx), (3, &a.values), (4, x), (5, y)]), groups: self.k.groups(a.n as u32, 256) }
    }

    /// y = b − A x
    pub fn residual(&self, a: &DeviceCsr, x: &wgpu::Buffer, b: &wgpu::Buffer, y: &wgpu::Buffer) -> Dispatch {
        let dims = self.gpu.uniform("dims", &Dims { n: a.n as u32, pad: [0; 3] });
        Dispatch {
            entry: "residual",
            bind: self.k.bind(self.gpu, "residual", &[(0, &dims), (1, &a.row_ptr), (2, &a.col_idx), (3, &a.values), (4, x), (5, y), (6, b)]),
            groups: self.k.groups(a.n as u32, 256),
        }
    }

    #[allow(clippy::too_many_arguments)] // one argument per binding or setting, as the kernels take them
    fn blas(&self, entry: &'static str, n: usize, slot: usize, sign: f32, x: &wgpu::Buffer, y: &wgpu::Buffer, d: Option<&wgpu::Buffer>) -> Dispatch {
        let u = self.gpu.uniform(entry, &Op { n: n as u32, slot: slot as u32, sign, pad: 0 });
        let mut binds = vec![(0, &u), (2, x), (3, y)];
        match (entry, d) {
            ("mul", Some(d)) => binds.push((4, d)),
            ("copy", _) => {}
            _ => binds.push((1, self.scalars)),
        }
        Dispatch { entry, bind: self.k.bind(self.gpu, entry, &binds), groups: self.k.groups(n as u32, 256) }
    }

    /// y += sign · s[slot] · x
    pub fn axpy(&self, n: usize, slot: usize, sign: f32, x: &wgpu::Buffer, y: &wgpu::Buffer) -> Dispatch {
        self.blas("axpy_scalar", n, slot, sign, x, y, None)
    }

    /// y = x + s[slot] · y
    pub fn xpay(&self, n: usize, slot: usize, x: &wgpu::Buffer, y: &wgpu::Buffer) -> Dispatch {
        self.blas("xpay_scalar", n, slot, 1.0, x, y, None)
    }

    /// y = x ⊙ d
    pub fn mul(&self, n: usize, x: &wgpu::Buffer, d: &wgpu::Buffer, y: &wgpu::Buffer) -> Dispatch {
        self.blas("mul", n, 0, 1.0, x, y, Some(d))
    }

    pub fn copy(&self, n: usize, x: &wgpu::Buffer, y: &wgpu::Buffer) -> Dispatch {
        self.blas("copy", n, 0, 1.0, x, y, None)
    }

    /// s[slot] = a · b
    pub fn dot(&self, n: usize, a: &wgpu::Buffer, b: &wgpu::Buffer, slot: usize) -> [Dispatch; 2] {
        let (per, m) = reduction_slices(n);
        let u = self.gpu.uniform("reduction", &Red { n: n as u32, per_group: per, m, slot: slot as u32 });
        [
            Dispatch { entry: "dot_partial", bind: self.k.bind(self.gpu, "dot_partial", &[(0, &u), (1, a), (2, b), (3, self.partials)]), groups: self.k.groups(m * 256, 256) },
            Dispatch { entry: "reduce_partials", bind: self.k.bind(self.gpu, "reduce_partials", &[(0, &u), (3, self.partials), (4, self.scalars)]), groups: (1, 1) },
        ]
    }

    /// s[slot] = max of a (entries ≥ 0)
    pub fn max(&self, n: usize, a: &wgpu::Buffer, slot: usize) -> [Dispatch; 2] {
        let (per, m) = reduction_slices(n);
        let u = self.gpu.uniform("reduction", &Red { n: n as u32, per_group: per, m, slot: slot as u32 });
        [
            Dispatch { entry: "max_partial", bind: self.k.bind(self.gpu, "max_partial", &[(0, &u), (1, a), (3, self.partials)]), groups: self.k.groups(m * 256, 256) },
            Dispatch { entry: "reduce_max", bind: self.k.bind(self.gpu, "reduce_max", &[(0, &u), (3, self.partials), (4, self.scalars)]), groups: (1, 1) },
        ]
    }

    /// offsets[0..=n] = exclusive prefix sum of counts[0..n] (scan.wgsl).
    pub fn scan(&self, n: usize, counts: &wgpu::Buffer, offsets: &wgpu::Buffer) -> Result<Vec<Dispatch>> {
        scan(self.gpu, self.k, n, counts, offsets)
    }

    /// One of pcg.wgsl's scalar kernels on this scalar buffer.
    pub fn scalar(&self, entry: &'static str) -> Dispatch {
        Dispatch { entry, bind: self.k.bind(self.gpu, entry, &[(0, self.scalars)]), groups: (1, 1) }
    }
}

/// Records dispatch lists into one command buffer, one compute pass.
pub fn run(gpu: &Gpu, k: &Kernels, lists: &[&[Dispatch]]) {
    run_repeated(gpu, k, lists, 1);
}

/// Records the lists `times` times over into one command buffer (a batch of iterations).
pub fn run_repeated(gpu: &Gpu, k: &Kernels, lists: &[&[Dispatch]], times: usize) {
    gpu.submit(|enc| {
        let mut pass = enc.begin_compute_pass(&Default::default());
        for _ in 0..times {
            for list in lists {
                list.iter().for_each(|d| d.record(k, &mut pass));
            }
        }
    });
}

/// Counts per tile of the scan (scan.wgsl's TILE): up to one tile one workgroup scans them all.
pub const SCAN_TILE: usize = 8192;

/// Uniform of scan.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ScanDims {
    n: u32,
    tiles: u32,
    pad: [u32; 2],
}

/// offsets[0..=n] = exclusive prefix sum of counts[0..n] (scan.wgsl): `exclusive_scan` alone
/// up to one tile, else each tile summed (`scan_tile_sums`, one workgroup per tile), those sums
/// scanned, and each tile scanned from its offset (`scan_tiles`), with two small buffers of
/// per-tile sums and offsets.
pub fn scan(gpu: &Gpu, k: &Kernels, n: usize, counts: &wgpu::Buffer, offsets: &wgpu::Buffer) -> Result<Vec<Dispatch>> {
    let tiles = n.div_ceil(SCAN_TILE);
    let dims = |n: usize| gpu.uniform("scan", &ScanDims { n: n as u32, tiles: tiles as u32, pad: [0; 2] });
    let whole = |dims: &wgpu::Buffer, counts: &wgpu::Buffer, offsets: &wgpu::Buffer| Dispatch {
        entry: "exclusive_scan",
        bind: k.bind(gpu, "exclusive_scan", &[(0, dims), (1, counts), (2, offsets)]),
        groups: (1, 1),
    };
    let all = dims(n);
    if tiles <= 1 {
        return Ok(vec![whole(&all, counts, offsets)]);
    }
    let (sums, tile_offsets) = (gpu.zeros("scan tile sums", 4 * tiles as u64)?, gpu.zeros("scan tile offsets", 4 * (tiles as u64 + 1))?);
    let per_tile = k.groups(tiles as u32, 1);
    Ok(vec![
        Dispatch { entry: "scan_tile_sums", bind: k.bind(gpu, "scan_tile_sums", &[(0, &all), (1, counts), (3, &sums)]), groups: per_tile },
        whole(&dims(tiles), &sums, &tile_offsets),
        Dispatch { entry: "scan_tiles", bind: k.bind(gpu, "scan_tiles", &[(0, &all), (1, counts), (2, offsets), (4, &tile_offsets)]), groups: per_tile },
    ])
}
