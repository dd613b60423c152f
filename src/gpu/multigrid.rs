//! The smoothed-aggregation V-cycle on the device (multigrid.wgsl, spmv.wgsl) that
//! preconditions the PCG on the Cahouet–Chabard pressure Laplacian, whose Jacobi-PCG count
//! grows with the grid's extent. The transfers and the coarse structures (aggregation.rs) are
//! uploaded once; each step `setup` recomputes every coarse level's values (R (A P) by rows),
//! the l1-Jacobi diagonals and the coarsest dense inverse from that step's matrix, all on the
//! device.

use super::aggregation::Hierarchy;
use super::kernels::{Dispatch, Kernels};
use super::pcg::{DeviceCsr, Dims};
use super::Gpu;
use anyhow::Result;

struct DeviceTransfer {
    prolong: DeviceCsr,
    restrict: DeviceCsr,
    /// A P (fine rows × coarse columns), the first half of each step's Pᵀ A P.
    left: DeviceCsr,
    coarse: DeviceCsr,
}

/// Per level: the l1 inverse diagonal and the cycle's vectors (x and t the smoother's
/// iterates, r the residual; b and y the level's right-hand side and result below the finest).
struct LevelVectors {
    dinv: wgpu::Buffer,
    x: wgpu::Buffer,
    t: wgpu::Buffer,
    r: wgpu::Buffer,
    b: wgpu::Buffer,
    y: wgpu::Buffer,
}

pub struct DeviceHierarchy {
    pub hierarchy: Hierarchy,
    transfers: Vec<DeviceTransfer>,
    levels: Vec<LevelVectors>,
    coarsest_inverse: wgpu::Buffer,
    zeros: wgpu::Buffer,
    /// Jacobi sweeps before and after each coarse correction.
    pub sweeps: usize,
}

impl DeviceHierarchy {
    pub fn new(gpu: &Gpu, hierarchy: Hierarchy, sweeps: usize) -> Result<DeviceHierarchy> {
        anyhow::ensure!(sweeps >= 1, "the V-cycle needs at least one smoothing sweep");
        let transfers = hierarchy
            .transfers
            .iter()
            .map(|t| {
                let nnz = t.coarse_col_idx.len();
                Ok(DeviceTransfer {
                    prolong: DeviceCsr::upload(gpu, &t.prolong.row_ptr, &t.prolong.col_idx, &t.prolong.values)?,
                    restrict: DeviceCsr::upload(gpu, &t.restrict.row_ptr, &t.restrict.col_idx, &t.restrict.values)?,
                    left: DeviceCsr {
                        n: t.fine_rows(),
                        row_ptr: gpu.upload("A P row_ptr", &t.left_row_ptr)?,
                        col_idx: gpu.upload("A P col_idx", &t.left_col_idx)?,
                        values: gpu.zeros("A P values", 4 * t.left_col_idx.len().max(1) as u64)?,
                    },
                    coarse: DeviceCsr {
                        n: t.coarse_rows(),
                        row_ptr: gpu.upload("coarse row_ptr", &t.coarse_row_ptr)?,
                        col_idx: gpu.upload("coarse col_idx", &t.coarse_col_idx)?,
                        values: gpu.zeros("coarse values", 4 * nnz.max(1) as u64)?,
                    },
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let levels = (0..hierarchy.depth())
            .map(|l| {
                let bytes = 4 * hierarchy.rows(l).max(1) as u64;
                let v = |name| gpu.zeros(name, bytes);
                Ok(LevelVectors { dinv: v("multigrid dinv")?, x: v("multigrid x")?, t: v("multigrid t")?, r: v("multigrid r")?, b: v("multigrid b")?, y: v("multigrid y")? })
            })
            .collect::<Result<Vec<_>>>()?;
        let last = hierarchy.rows(hierarchy.depth() - 1);
        let coarsest_inverse = gpu.zeros("coarsest inverse", 4 * (last * last).max(1) as u64)?;
        let zeros = gpu.zeros("multigrid zeros", 4 * hierarchy.rows(0).max(1) as u64)?;
        Ok(DeviceHierarchy { hierarchy, transfers, levels, coarsest_inverse, zeros, sweeps })
    }

    /// Level `l`'s values (l ≥ 1; the finest are the matrix's own), its l1 inverse diagonal and
    /// the coarsest dense inverse, for tests against the twins.
    pub fn coarse_values(&self, l: usize) -> &wgpu::Buffer {
        &self.transfers[l - 1].coarse.values
    }

    pub fn l1_diagonal(&self, l: usize) -> &wgpu::Buffer {
        &self.levels[l].dinv
    }

    pub fn coarsest_inverse(&self) -> &wgpu::Buffer {
        &self.coarsest_inverse
    }

    /// Compulsory bytes of one cycle (f32 values, u32 indices): per level above the coarsest
    /// 2·sweeps Jacobi sweeps and a residual over A (values, columns, four vectors), R and P
    /// once each; the coarsest inverse read twice (D and Dᵀ).
    pub fn cycle_bytes(&self) -> f64 {
        let h = &self.hierarchy;
        let mut bytes = 0.0;
        for (l, t) in h.transfers.iter().enumerate() {
            let (n, nnz) = (h.rows(l) as f64, h.col_idx(l).len() as f64);
            let passes = (2 * self.sweeps + 1) as f64;
            bytes += passes * (8.0 * nnz + 4.0 * n + 16.0 * n);
            bytes += 2.0 * 8.0 * t.prolong.col_idx.len() as f64 + 12.0 * (n + t.coarse_rows() as f64);
        }
        let last = h.rows(h.depth() - 1) as f64;
        bytes + 8.0 * last * last + 8.0 * last
    }

    /// Compulsory bytes of the step's setup: A P (the finer level's rows, index and value, the
    /// P rows they name, A P written), R (A P) (R's rows and the A P rows they name, the
    /// coarse values written); the l1 rows; and the coarsest inversion's n² reads and writes
    /// per pivot (on one workgroup it is latency- rather than bandwidth-bound).
    pub fn setup_bytes(&self) -> f64 {
        let h = &self.hierarchy;
        let maps: usize = h
            .transfers
            .iter()
            .enumerate()
            .map(|(l, t)| {
                let (rp, ci) = (h.row_ptr(l), h.col_idx(l));
                let p_row = |j: u32| (t.prolong.row_ptr[j as usize + 1] - t.prolong.row_ptr[j as usize]) as usize;
                let left: usize = (0..t.fine_rows()).map(|i| (rp[i]..rp[i + 1]).map(|k| 8 + 8 * p_row(ci[k as usize])).sum::<usize>()).sum::<usize>() + 8 * t.left_col_idx.len();
                let right: usize = t.restrict.col_idx.len() * 8 + t.restrict.col_idx.iter().map(|&i| 8 * (t.left_row_ptr[i as usize + 1] - t.left_row_ptr[i as usize]) as usize).sum::<usize>();
                left + right + 4 * t.coarse_col_idx.len()
            })
            .sum();
        let l1: usize = (0..h.depth()).map(|l| 8 * h.col_idx(l).len() + 8 * h.rows(l)).sum();
        let last = h.rows(h.depth() - 1) as f64;
        maps as f64 + l1 as f64 + 8.0 * last * last * last
    }

    fn matrix<'a>(&'a self, fine: &'a DeviceCsr, l: usize) -> &'a DeviceCsr {
        match l {
            0 => fine,
            _ => &self.transfers[l - 1].coarse,
        }
    }

    /// The step's levels from the finest matrix `fine` (this hierarchy's structure): coarse
    /// values, l1 diagonals, coarsest inverse.
    pub fn setup(&self, gpu: &Gpu, k: &Kernels, fine: &DeviceCsr) -> Vec<Dispatch> {
        let mut list = vec![l1_inverse(gpu, k, fine, &self.levels[0].dinv)];
        for (l, t) in self.transfers.iter().enumerate() {
            list.extend(galerkin(gpu, k, self.matrix(fine, l), t));
            list.push(l1_inverse(gpu, k, &t.coarse, &self.levels[l + 1].dinv));
        }
        let last = self.matrix(fine, self.hierarchy.depth() - 1);
        let dims = gpu.uniform("coarse invert", &Dims { n: last.n as u32, pad: [0; 3] });
        let bind = k.bind(gpu, "coarse_invert", &[(0, &dims), (1, &last.row_ptr), (2, &last.col_idx), (3, &last.values), (5, &self.coarsest_inverse)]);
        list.push(Dispatch { entry: "coarse_invert", bind, groups: (1, 1) });
        list
    }

    /// z = M⁻¹ r: one V-cycle from zero with `sweeps` l1-Jacobi sweeps on each side.
    pub fn cycle(&self, gpu: &Gpu, k: &Kernels, fine: &DeviceCsr, r: &wgpu::Buffer, z: &wgpu::Buffer) -> Vec<Dispatch> {
        let mut list = Vec::new();
        self.level(gpu, k, fine, 0, r, z, &mut list);
        list
    }

    #[allow(clippy::too_many_arguments)]
    fn level(&self, gpu: &Gpu, k: &Kernels, fine: &DeviceCsr, l: usize, b: &wgpu::Buffer, y: &wgpu::Buffer, list: &mut Vec<Dispatch>) {
        let a = self.matrix(fine, l);
        if l + 1 == self.hierarchy.depth() {
            let dims = gpu.uniform("dense", &Dims { n: a.n as u32, pad: [0; 3] });
            let bind = k.bind(gpu, "dense_matvec", &[(0, &dims), (9, &self.coarsest_inverse), (6, b), (5, y)]);
            list.push(Dispatch { entry: "dense_matvec", bind, groups: k.groups(a.n as u32, 256) });
            return;
        }
        let v = &self.levels[l];
        let mut from = &self.zeros;
        let mut to = &v.x;
        for _ in 0..self.sweeps {
            list.push(jacobi_sweep(gpu, k, a, from, b, &v.dinv, to));
            from = to;
            to = if std::ptr::eq(to, &v.x) { &v.t } else { &v.x };
        }
        let below = &self.levels[l + 1];
        let t = &self.transfers[l];
        list.push(csr_product(gpu, k, "residual", a, from, Some(b), &v.r));
        list.push(csr_product(gpu, k, "spmv", &t.restrict, &v.r, None, &below.b));
        self.level(gpu, k, fine, l + 1, &below.b, &below.y, list);
        list.push(csr_product(gpu, k, "spmv_add", &t.prolong, &below.y, None, from));
        for s in 0..self.sweeps {
            let out = if s + 1 == self.sweeps { y } else { to };
            list.push(jacobi_sweep(gpu, k, a, from, b, &v.dinv, out));
            (from, to) = (out, from);
        }
    }
}

/// The coarse level's values Pᵀ A P from the finer level's matrix `a`: A P, then R (A P).
fn galerkin(gpu: &Gpu, k: &Kernels, a: &DeviceCsr, t: &DeviceTransfer) -> [Dispatch; 2] {
    let product = |name: &str, left: &DeviceCsr, right: &DeviceCsr, out: &DeviceCsr| {
        let dims = gpu.uniform(name, &Dims { n: left.n as u32, pad: [0; 3] });
        let binds = [
            (0, &dims),
            (1, &left.row_ptr),
            (2, &left.col_idx),
            (3, &left.values),
            (5, &out.values),
            (13, &right.row_ptr),
            (14, &right.col_idx),
            (15, &right.values),
            (16, &out.row_ptr),
            (17, &out.col_idx),
        ];
        Dispatch { entry: "galerkin_product", bind: k.bind(gpu, "galerkin_product", &binds), groups: k.groups(left.n as u32, 256) }
    };
    [product("galerkin A P", a, &t.prolong, &t.left), product("galerkin R (A P)", &t.restrict, &t.left, &t.coarse)]
}

fn l1_inverse(gpu: &Gpu, k: &Kernels, a: &DeviceCsr, dinv: &wgpu::Buffer) -> Dispatch {
    let dims = gpu.uniform("l1", &Dims { n: a.n as u32, pad: [0; 3] });
    Dispatch { entry: "l1_inverse", bind: k.bind(gpu, "l1_inverse", &[(0, &dims), (1, &a.row_ptr), (3, &a.values), (5, dinv)]), groups: k.groups(a.n as u32, 256) }
}

fn jacobi_sweep(gpu: &Gpu, k: &Kernels, a: &DeviceCsr, x: &wgpu::Buffer, b: &wgpu::Buffer, dinv: &wgpu::Buffer, y: &wgpu::Buffer) -> Dispatch {
    let dims = gpu.uniform("jacobi", &Dims { n: a.n as u32, pad: [0; 3] });
    let bind = k.bind(gpu, "jacobi_sweep", &[(0, &dims), (1, &a.row_ptr), (2, &a.col_idx), (3, &a.values), (4, x), (5, y), (6, b), (7, dinv)]);
    Dispatch { entry: "jacobi_sweep", bind, groups: k.groups(a.n as u32, 256) }
}

/// spmv.wgsl's `entry` (spmv, spmv_add or residual with `b`) of `a` on x into y.
fn csr_product(gpu: &Gpu, k: &Kernels, entry: &'static str, a: &DeviceCsr, x: &wgpu::Buffer, b: Option<&wgpu::Buffer>, y: &wgpu::Buffer) -> Dispatch {
    let dims = gpu.uniform(entry, &Dims { n: a.n as u32, pad: [0; 3] });
    let mut binds = vec![(0, &dims), (1, &a.row_ptr), (2, &a.col_idx), (3, &a.values), (4, x), (5, y)];
    binds.extend(b.map(|b| (6, b)));
    Dispatch { entry, bind: k.bind(gpu, entry, &binds), groups: k.groups(a.n as u32, 256) }
}
