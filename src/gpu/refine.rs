//! Mixed-precision iterative refinement of the step's saddle point (DESIGN.md §3): f32 CG's
//! true residual stalls far above f64 round-off on penalized matrices, so the iterate
//! x = [u; p] is kept in f64, its residual is computed with the f64 matrix, and only the
//! correction K δ = r / s is solved in f32 (by the Uzawa-CG of fluid/uzawa.rs).
//!
//! Where the device has SHADER_F64, x, the f64 matrix and the four kernels of refine.wgsl live
//! on the device and each refinement step reads back nothing. Elsewhere the same steps run on
//! the host with the kernels' twins: each refinement step then uploads the residual and reads
//! the correction back (between f32 solves, never inside one).

use super::buffers::SplitValues;
use super::kernels::{Dispatch, Kernels};
use super::ops::run;
use super::refine_twins::{refine_narrow, refine_patch, refine_residual, refine_update, refine_widen};
use super::Gpu;
use anyhow::Result;

/// Uniform of refine.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RefineParams {
    pub n: u32,
    pub nv: u32,
    pub scale: f32,
    pub split: u32,
}

/// K on the device: its structure and its f64 values (split over two bindings where large).
#[derive(Clone)]
pub struct DeviceSystem {
    pub row_ptr: wgpu::Buffer,
    pub col_idx: wgpu::Buffer,
    pub values: SplitValues,
}

impl DeviceSystem {
    /// At most `per_binding` values in each of the values' two buffers.
    pub fn upload(gpu: &Gpu, row_ptr: &[u32], col_idx: &[u32], values: &[f64], per_binding: usize) -> Result<DeviceSystem> {
        Ok(DeviceSystem { row_ptr: gpu.upload("system row_ptr", row_ptr)?, col_idx: gpu.upload("system col_idx", col_idx)?, values: SplitValues::upload(gpu, "system f64", values, per_binding)? })
    }

    /// The same structure with a device copy of the values.
    pub fn duplicate(&self, gpu: &Gpu) -> Result<DeviceSystem> {
        Ok(DeviceSystem { row_ptr: self.row_ptr.clone(), col_idx: self.col_idx.clone(), values: self.values.duplicate(gpu, "system f64")? })
    }
}

/// The f32 device vectors the refinement reads and writes.
pub struct RefineBuffers<'a> {
    /// The step's state, read at the start and written at the end.
    pub u: &'a wgpu::Buffer,
    pub p: &'a wgpu::Buffer,
    pub rhs_v: &'a wgpu::Buffer,
    pub rhs_p: &'a wgpu::Buffer,
    /// The scaled residual handed to the f32 solve, and the correction it returns.
    pub corr_v: &'a wgpu::Buffer,
    pub corr_p: &'a wgpu::Buffer,
    pub du: &'a wgpu::Buffer,
    pub dp: &'a wgpu::Buffer,
}

/// The device vectors the host place reads and writes.
struct Linked {
    u: wgpu::Buffer,
    p: wgpu::Buffer,
    rhs_v: wgpu::Buffer,
    rhs_p: wgpu::Buffer,
    corr_v: wgpu::Buffer,
    corr_p: wgpu::Buffer,
    du: wgpu::Buffer,
    dp: wgpu::Buffer,
}

/// An f32 term added to the f64 system before each solve (the outlet's backflow).
struct HostPatch {
    index: Vec<u32>,
    base: Vec<f64>,
    term: wgpu::Buffer,
}

/// Uniform of refine_patch.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PatchParams {
    pub n_entries: u32,
    pub split: u32,
    pub pad: [u32; 2],
}

enum Place {
    Device { params: wgpu::Buffer, system: DeviceSystem, widen: Dispatch, residual: Dispatch, update: Dispatch, narrow: Dispatch, patch: Option<Dispatch> },
    Host { row_ptr: Vec<u32>, col_idx: Vec<u32>, values: Vec<f64>, x: Vec<f64>, rhs_v: Vec<f32>, rhs_p: Vec<f32>, dev: Linked, patch: Option<HostPatch> },
}

pub struct Refinement {
    n: usize,
    nv: usize,
    place: Place,
}

impl Refinement {
    /// For the whole system K in CSR with f64 values (the first `nv` rows are velocity rows),
    /// on the device when `on_device`, the device has the f64 kernels and the f64 matrix fits
    /// two storage bindings of `per_binding` values.
    #[allow(clippy::too_many_arguments)]
    pub fn new(gpu: &Gpu, k: &Kernels, row_ptr: &[u32], col_idx: &[u32], values: &[f64], nv: usize, b: RefineBuffers, on_device: bool, per_binding: usize) -> Result<Refinement> {
        let n = row_ptr.len() - 1;
        // Beyond two bindings the host refines.
        if on_device && k.has("refine_residual") && SplitValues::fits(values.len(), per_binding) {
            return Refinement::with_device_system(gpu, k, n, nv, DeviceSystem::upload(gpu, row_ptr, col_idx, values, per_binding)?, b);
        }
        let dev = Linked { u: b.u.clone(), p: b.p.clone(), rhs_v: b.rhs_v.clone(), rhs_p: b.rhs_p.clone(), corr_v: b.corr_v.clone(), corr_p: b.corr_p.clone(), du: b.du.clone(), dp: b.dp.clone() };
        let place = Place::Host { row_ptr: row_ptr.to_vec(), col_idx: col_idx.to_vec(), values: values.to_vec(), x: Vec::new(), rhs_v: Vec::new(), rhs_p: Vec::new(), dev, patch: None };
        Ok(Refinement { n, nv, place })
    }

    /// On the device, with K (`n` rows) already there.
    pub fn with_device_system(gpu: &Gpu, k: &Kernels, n: usize, nv: usize, system: DeviceSystem, b: RefineBuffers) -> Result<Refinement> {
        let params = gpu.uniform("refine", &RefineParams { n: n as u32, nv: nv as u32, scale: 1.0, split: system.values.split });
        let x = gpu.zeros("x f64", 8 * n as u64)?;
        let groups = k.groups(n as u32, 256);
        let bind = |entry: &'static str, extra: &[(u32, &wgpu::Buffer)]| {
            let mut binds = vec![(0, &params), (4, &x)];
            binds.extend_from_slice(extra);
            Dispatch { entry, bind: k.bind(gpu, entry, &binds), groups }
        };
        let widen = bind("refine_widen", &[(5, b.u), (6, b.p)]);
        let residual =
            bind("refine_residual", &[(1, &system.row_ptr), (2, &system.col_idx), (3, &system.values.lo), (14, &system.values.hi), (5, b.rhs_v), (6, b.rhs_p), (7, b.corr_v), (8, b.corr_p)]);
        let update = bind("refine_update", &[(5, b.du), (6, b.dp)]);
        let narrow = bind("refine_narrow", &[(7, b.u), (8, b.p)]);
        let place = Place::Device { params, system, widen, residual, update, narrow, patch: None };
        Ok(Refinement { n, nv, place })
    }

    pub fn on_device(&self) -> bool {
        matches!(self.place, Place::Device { .. })
    }

    /// The device's copy of K, where it refines on the device.
    pub fn device_system(&self) -> Option<&DeviceSystem> {
        match &self.place {
            Place::Device { system, .. } => Some(system),
            Place::Host { .. } => None,
        }
    }

    fn set_scale(gpu: &Gpu, params: &wgpu::Buffer, scale: f32) {
        gpu.queue.write_buffer(params, 8, bytemuck::bytes_of(&scale));
    }

    /// From each solve on, K's values at `index` are `base` plus the device's f32 `term`; with
    /// `rebase`, the base is K's device values there now (where the device assembled them).
    pub fn set_patch(&mut self, gpu: &Gpu, k: &Kernels, index: &[u32], base: Vec<f64>, term: &wgpu::Buffer, rebase: bool) -> Result<()> {
        match &mut self.place {
            Place::Device { system, patch, .. } => {
                let values = &system.values;
                let params = gpu.uniform("refine patch", &PatchParams { n_entries: index.len() as u32, split: values.split, pad: [0; 2] });
                let (index_buf, base_buf) = (gpu.upload("patch index", index)?, gpu.upload("patch base", &base)?);
                let groups = k.groups(index.len() as u32, 64);
                if rebase {
                    let bind = k.bind(gpu, "refine_rebase", &[(9, &params), (10, &index_buf), (11, &base_buf), (13, &values.lo), (15, &values.hi)]);
                    run(gpu, k, &[&[Dispatch { entry: "refine_rebase", bind, groups }]]);
                }
                let bind = k.bind(gpu, "refine_patch", &[(9, &params), (10, &index_buf), (11, &base_buf), (12, term), (13, &values.lo), (15, &values.hi)]);
                *patch = Some(Dispatch { entry: "refine_patch", bind, groups });
            }
            Place::Host { patch, .. } => {
                anyhow::ensure!(!rebase, "the host's refinement has no device values to rebase on");
                *patch = Some(HostPatch { index: index.to_vec(), base, term: term.clone() });
            }
        }
        Ok(())
    }

    /// x = [u; p] (and, on the host, the step's right-hand side), after the patch.
    pub fn begin(&mut self, gpu: &Gpu, k: &Kernels) -> Result<()> {
        let np = self.n - self.nv;
        match &mut self.place {
            Place::Device { widen, patch, .. } => match patch {
                Some(patch) => run(gpu, k, &[std::slice::from_ref(patch), std::slice::from_ref(widen)]),
                None => run(gpu, k, &[std::slice::from_ref(widen)]),
            },
            Place::Host { x, rhs_v, rhs_p, dev, values, patch, .. } => {
                if let Some(p) = patch {
                    refine_patch(values, &p.index, &p.base, &gpu.read(&p.term, p.index.len())?);
                }
                *x = refine_widen(&gpu.read(&dev.u, self.nv)?, &gpu.read(&dev.p, np)?);
                *rhs_v = gpu.read(&dev.rhs_v, self.nv)?;
                *rhs_p = gpu.read(&dev.rhs_p, np)?;
            }
        }
        Ok(())
    }

    /// corr = (rhs − K x) / s
    pub fn residual(&mut self, gpu: &Gpu, k: &Kernels, scale: f32) {
        match &mut self.place {
            Place::Device { params, residual, .. } => {
                Self::set_scale(gpu, params, scale);
                run(gpu, k, &[std::slice::from_ref(residual)]);
            }
            Place::Host { row_ptr, col_idx, values, x, rhs_v, rhs_p, dev, .. } => {
                let (cv, cp) = refine_residual(row_ptr, col_idx, values, x, rhs_v, rhs_p, scale);
                gpu.queue.write_buffer(&dev.corr_v, 0, bytemuck::cast_slice(&cv));
                gpu.queue.write_buffer(&dev.corr_p, 0, bytemuck::cast_slice(&cp));
            }
        }
    }

    /// x += s · [δu; δp]
    pub fn update(&mut self, gpu: &Gpu, k: &Kernels, scale: f32) -> Result<()> {
        match &mut self.place {
            Place::Device { params, update, .. } => {
                Self::set_scale(gpu, params, scale);
                run(gpu, k, &[std::slice::from_ref(update)]);
            }
            Place::Host { x, dev, .. } => {
                let (du, dp) = (gpu.read(&dev.du, self.nv)?, gpu.read(&dev.dp, self.n - self.nv)?);
                refine_update(x, &du, &dp, scale);
            }
        }
        Ok(())
    }

    /// (u, p) = x in f32.
    pub fn finish(&mut self, gpu: &Gpu, k: &Kernels) {
        match &mut self.place {
            Place::Device { narrow, .. } => run(gpu, k, &[std::slice::from_ref(narrow)]),
            Place::Host { x, dev, .. } => {
                let (u, p) = refine_narrow(x, self.nv);
                gpu.queue.write_buffer(&dev.u, 0, bytemuck::cast_slice(&u));
                gpu.queue.write_buffer(&dev.p, 0, bytemuck::cast_slice(&p));
            }
        }
    }
}
