//! The compute pipelines of `shaders/`, one per entry point, and how they are bound and
//! dispatched: linear indices over a 2D grid of workgroups so no dimension exceeds the adapter's
//! limit.

use super::context::Gpu;
use anyhow::Result;
use std::collections::HashMap;

/// Each shader file (with the snippets it is compiled after) and its entry points.
pub const SHADERS: [(&str, &str, &[&str]); 18] = [
    ("spmv", include_str!("../../shaders/spmv.wgsl"), &["spmv", "spmv_add", "residual"]),
    ("blas", include_str!("../../shaders/blas.wgsl"), &["axpy_scalar", "xpay_scalar", "mul", "copy"]),
    ("reduce", include_str!("../../shaders/reduce.wgsl"), &["dot_partial", "reduce_partials", "max_partial", "reduce_max"]),
    ("scan", include_str!("../../shaders/scan.wgsl"), &["exclusive_scan", "scan_tile_sums", "scan_tiles"]),
    ("pcg", include_str!("../../shaders/pcg.wgsl"), &["cg_alpha", "cg_beta", "cg_open", "cg_check"]),
    ("characteristics", include_str!("../../shaders/characteristics.wgsl"), &["trace_feet"]),
    ("precond", include_str!("../../shaders/precond.wgsl"), &["block_jacobi"]),
    ("band_solve", include_str!("../../shaders/band_solve.wgsl"), &["block_band_solve"]),
    (
        "cluster_tables",
        concat!(include_str!("../../shaders/grid_common.wgsl"), include_str!("../../shaders/cluster_tables.wgsl")),
        &["tables_clear", "label_init", "label_spread", "label_roots", "node_clusters", "node_scatter", "cluster_order", "block_bands", "tables_summary", "vertex_marks", "vertex_owners"],
    ),
    ("dof_tables", concat!(include_str!("../../shaders/grid_common.wgsl"), include_str!("../../shaders/dof_tables.wgsl")), &["dof_clear", "dof_scatter", "group_rows"]),
    ("column_tables", concat!(include_str!("../../shaders/grid_common.wgsl"), include_str!("../../shaders/column_tables.wgsl")), &["column_count", "column_totals", "column_fill"]),
    ("multigrid", include_str!("../../shaders/multigrid.wgsl"), &["jacobi_sweep", "l1_inverse", "galerkin_product", "coarse_invert", "dense_matvec"]),
    (
        "schur",
        concat!(include_str!("../../shaders/grid_common.wgsl"), include_str!("../../shaders/schur.wgsl")),
        &["schur_jacobi", "schur_blocks", "schur_patch", "schur_pair_jacobi", "schur_pair_blocks", "schur_pair_mirror", "schur_pair_invert", "schur_pair_symmetrize", "column_norms", "column_pairs"],
    ),
    ("backflow", include_str!("../../shaders/backflow.wgsl"), &["outlet_backflow", "backflow_rebase"]),
    ("convection", include_str!("../../shaders/convection.wgsl"), &["convection_load"]),
    (
        "bodies",
        concat!(include_str!("../../shaders/grid_common.wgsl"), include_str!("../../shaders/moments_common.wgsl"), include_str!("../../shaders/bodies.wgsl")),
        &["rigid_extract", "correct_velocity", "move_bodies", "reinject_bodies", "table_drift"],
    ),
    (
        "broad_phase",
        concat!(include_str!("../../shaders/grid_common.wgsl"), include_str!("../../shaders/contact_common.wgsl"), include_str!("../../shaders/broad_phase.wgsl")),
        &["grid_clear", "grid_count", "grid_fill", "grid_sort", "constraints_count", "constraints_fill"],
    ),
    (
        "contact",
        concat!(include_str!("../../shaders/grid_common.wgsl"), include_str!("../../shaders/contact_common.wgsl"), include_str!("../../shaders/contact.wgsl")),
        &[
            "adjacency_clear",
            "adjacency_count",
            "adjacency_fill",
            "adjacency_sort",
            "particle_speed",
            "contact_bound",
            "contact_setup",
            "contact_velocity",
            "contact_dual",
            "nesterov_momentum",
            "contact_extrapolate",
            "contact_residual",
        ],
    ),
];

/// Shaders that use f64 (refine.wgsl, cluster.wgsl, penalized.wgsl, cover.wgsl, laplacian.wgsl,
/// history.wgsl):
/// compiled only on a device with SHADER_F64.
pub const F64_SHADERS: [(&str, &str, &[&str]); 6] = [
    ("refine", include_str!("../../shaders/refine.wgsl"), &["refine_widen", "refine_residual", "refine_update", "refine_narrow", "refine_patch", "refine_rebase"]),
    (
        "penalized",
        concat!(include_str!("../../shaders/p2_common.wgsl"), include_str!("../../shaders/moments_common.wgsl"), include_str!("../../shaders/penalized.wgsl")),
        &["penalized_local", "penalized_gather"],
    ),
    (
        "cover",
        concat!(include_str!("../../shaders/grid_common.wgsl"), include_str!("../../shaders/cover.wgsl")),
        &["cover_classify", "cover_slots", "cover_moments", "rigid_clear", "rigid_count_parts", "rigid_fill_parts", "rigid_sort", "rigid_gather"],
    ),
    ("laplacian", concat!(include_str!("../../shaders/grid_common.wgsl"), include_str!("../../shaders/laplacian.wgsl")), &["laplacian_inverse_mass", "laplacian_rows"]),
    ("history", concat!(include_str!("../../shaders/p2_common.wgsl"), include_str!("../../shaders/history.wgsl")), &["history_points", "history_load"]),
    (
        "cluster",
        concat!(include_str!("../../shaders/grid_common.wgsl"), include_str!("../../shaders/cluster.wgsl")),
        &[
            "cluster_gather",
            "cluster_factor",
            "cluster_forward",
            "cluster_back",
            "cluster_mirror",
            "cluster_fallback",
            "cluster_band",
            "column_scatter",
            "column_solve",
            "cluster_advance",
            "cluster_reset",
        ],
    ),
];

pub struct Kernels {
    pipelines: HashMap<&'static str, wgpu::ComputePipeline>,
    max_groups: u32,
}

impl Kernels {
    pub fn new(gpu: &Gpu) -> Result<Kernels> {
        let mut pipelines = HashMap::new();
        let scope = gpu.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let f64_shaders: &[_] = if gpu.has_f64() { &F64_SHADERS } else { &[] };
        for &(file, source, entries) in SHADERS.iter().chain(f64_shaders) {
            let module = gpu.device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some(file), source: wgpu::ShaderSource::Wgsl(source.into()) });
            for &entry in entries {
                let p = gpu.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(entry),
                    layout: None,
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    cache: None,
                });
                pipelines.insert(entry, p);
            }
        }
        // Native wgpu answers an error scope at once; bounded all the same, as every wait is.
        // The scope belongs to this thread: it is popped here and only its answer awaited there.
        let answer = scope.pop();
        if let Some(e) = super::context::bounded("checking the compiled kernels", move || pollster::block_on(answer))? {
            anyhow::bail!("GPU `{}`: a kernel failed to compile: {e}", gpu.adapter.name);
        }
        Ok(Kernels { pipelines, max_groups: gpu.limits.max_compute_workgroups_per_dimension })
    }

    /// Whether `entry` was compiled (the f64 kernels only with SHADER_F64).
    pub fn has(&self, entry: &str) -> bool {
        self.pipelines.contains_key(entry)
    }

    pub fn pipeline(&self, entry: &str) -> &wgpu::ComputePipeline {
        &self.pipelines[entry]
    }

    /// A bind group for `entry` with (binding, buffer) pairs.
    pub fn bind(&self, gpu: &Gpu, entry: &str, buffers: &[(u32, &wgpu::Buffer)]) -> wgpu::BindGroup {
        let layout = self.pipelines[entry].get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry> = buffers.iter().map(|(b, buf)| wgpu::BindGroupEntry { binding: *b, resource: buf.as_entire_binding() }).collect();
        gpu.device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(entry), layout: &layout, entries: &entries })
    }

    /// Workgroup counts (x, y) covering `items` invocations of `size` each.
    pub fn groups(&self, items: u32, size: u32) -> (u32, u32) {
        let n = items.div_ceil(size).max(1);
        if n <= self.max_groups {
            (n, 1)
        } else {
            let y = n.div_ceil(self.max_groups);
            (n.div_ceil(y), y)
        }
    }
}

/// One recorded dispatch: a pipeline, its bind group and its workgroup counts.
#[derive(Clone)]
pub struct Dispatch {
    pub entry: &'static str,
    pub bind: wgpu::BindGroup,
    pub groups: (u32, u32),
}

impl Dispatch {
    pub fn record(&self, kernels: &Kernels, pass: &mut wgpu::ComputePass) {
        pass.set_pipeline(kernels.pipeline(self.entry));
        pass.set_bind_group(0, &self.bind, &[]);
        pass.dispatch_workgroups(self.groups.0, self.groups.1, 1);
    }

    /// The same with its workgroup counts read by the device from `args` at byte `offset`.
    pub fn record_indirect(&self, kernels: &Kernels, pass: &mut wgpu::ComputePass, args: &wgpu::Buffer, offset: u64) {
        pass.set_pipeline(kernels.pipeline(self.entry));
        pass.set_bind_group(0, &self.bind, &[]);
        pass.dispatch_workgroups_indirect(args, offset);
    }
}
