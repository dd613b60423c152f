//! `pipeflow bench kernels`: each kernel at three problem sizes, median time over repeated runs,
//! the bytes it moves (a model of its compulsory traffic, stated per kernel), GB/s, and that as a
//! fraction of the same device's copy bandwidth measured in the same run.

use crate::backend::{step, StageTimes, Stages};
use crate::cpu::CpuFluid;
use crate::gpu::kernels::Dispatch;
use crate::gpu::ops::Ops;
use crate::gpu::pcg::{reduction_slices, DeviceCsr, Pcg};
use crate::gpu::timer::Timer;
use crate::gpu::{Gpu, Kernels};
use crate::particles::contact::{constraints, project, Method};
use crate::scene::Scene;
use crate::validate::contact::dense_configuration;
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

#[derive(Debug, Serialize)]
pub struct KernelTiming {
    pub name: String,
    /// Items the kernel works on (rows, nonzeros, points or particles: see `unit`).
    pub size: usize,
    pub unit: String,
    pub median_s: f64,
    pub bytes: f64,
    pub gbps: f64,
    pub fraction_of_copy: f64,
}

#[derive(Debug, Serialize)]
pub struct KernelReport {
    pub device: String,
    pub backend: String,
    pub timing: String,
    pub copy_gbps: f64,
    pub kernels: Vec<KernelTiming>,
    /// Kernels of the issue list this backend does not have, with the reason.
    pub not_measured: Vec<String>,
}

/// The pipe-100 channel without particles, one penalized cylinder, at nx × ny cells.
fn scene(nx: usize, ny: usize) -> Result<Scene> {
    let text = format!(
        "[mesh]\nkind = \"channel\"\nlength = 1.4\nheight = 0.24\nnx = {nx}\nny = {ny}\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.04\n[[obstacles]]\ncenter = [0.3, 0.12]\nradius = 0.05\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 3\n"
    );
    Ok(Scene::from_str(&text, Path::new("bench-kernels.toml"))?)
}

/// Median of `reps` timings of `f`, each running it `batch` times, per call.
fn median(reps: usize, batch: usize, mut f: impl FnMut() -> Result<f64>) -> Result<f64> {
    let mut t: Vec<f64> = (0..reps).map(|_| f().map(|s| s / batch as f64)).collect::<Result<_>>()?;
    t.sort_by(|a, b| a.total_cmp(b));
    Ok(t[t.len() / 2])
}

fn wall(batch: usize, mut f: impl FnMut()) -> f64 {
    let t0 = Instant::now();
    for _ in 0..batch {
        f();
    }
    t0.elapsed().as_secs_f64()
}

fn batch_for(bytes: f64) -> usize {
    ((2e8 / bytes.max(1.0)) as usize).clamp(1, 2000)
}

fn push(out: &mut Vec<KernelTiming>, copy_gbps: f64, name: &str, size: usize, unit: &str, median_s: f64, bytes: f64) {
    let gbps = bytes / median_s / 1e9;
    out.push(KernelTiming { name: name.into(), size, unit: unit.into(), median_s, bytes, gbps, fraction_of_copy: gbps / copy_gbps });
}

/// Host memory-copy bandwidth (read + write) over 64 MiB.
fn cpu_copy_gbps() -> f64 {
    let n = 8 << 20;
    let src = vec![1.0f64; n];
    let mut dst = vec![0.0f64; n];
    let t = (0..5)
        .map(|_| {
            let t0 = Instant::now();
            dst.copy_from_slice(&src);
            std::hint::black_box(&dst);
            t0.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    2.0 * 8.0 * n as f64 / t / 1e9
}

pub fn bench_cpu(sizes: &[(usize, usize)], reps: usize) -> Result<KernelReport> {
    let copy = cpu_copy_gbps();
    let mut out = Vec::new();
    for &(nx, ny) in sizes {
        let mut f = CpuFluid::new(scene(nx, ny)?.problem)?;
        step(&mut f, &mut StageTimes::default())?;
        let (pattern, values, rhs) = f.step_system();
        let (values, rhs) = (values.to_vec(), rhs.to_vec());
        let (n, nnz) = (pattern.n(), pattern.nnz());
        let mut y = vec![0.0; n];
        let spmv_bytes = (nnz * 16 + (n + 1) * 8 + 2 * n * 8) as f64;
        let b = batch_for(spmv_bytes);
        push(&mut out, copy, "spmv", nnz, "nonzeros", median(reps, b, || Ok(wall(b, || pattern.spmv(&values, &rhs, &mut y))))?, spmv_bytes);
        let (x, mut z) = (rhs.clone(), rhs.clone());
        let b = batch_for(16.0 * n as f64);
        push(
            &mut out,
            copy,
            "dot",
            n,
            "entries",
            median(reps, b, || {
                Ok(wall(b, || {
                    std::hint::black_box(x.iter().zip(&z).map(|(a, c)| a * c).sum::<f64>());
                }))
            })?,
            16.0 * n as f64,
        );
        push(&mut out, copy, "axpy", n, "entries", median(reps, b, || Ok(wall(b, || z.iter_mut().zip(&x).for_each(|(zi, xi)| *zi += 0.5 * xi))))?, 24.0 * n as f64);
        let ne = f.space.mesh.triangles.len();
        let assembly_bytes = (225 * ne * 8 + nnz * 8) as f64;
        push(&mut out, copy, "assembly", ne, "elements", median(reps, 1, || Ok(wall(1, || f.assemble_everything())))?, assembly_bytes);
        let points = f.cover.total_points();
        push(&mut out, copy, "characteristics", points, "points", median(reps, 1, || Ok(wall(1, || f.advect().expect("advect"))))?, 400.0 * points as f64);
        // Rigid extraction over the points inside pipe-100's disks in this channel length.
        let mut p = CpuFluid::new(crate::bench::scale::pipe_scene(disks_for(nx))?.problem)?;
        p.cover_particles();
        let mut covered = 0;
        p.cover.covered_elements().iter().for_each(|&t| p.cover.for_each_point(t, |q| covered += usize::from(q.chi > 0.0)));
        push(&mut out, copy, "rigid_extraction", covered, "points", median(reps, 1, || Ok(wall(1, || p.rigid().expect("rigid"))))?, (32 + 6 * 24) as f64 * covered as f64);
    }
    for count in [100usize, 1000, 10_000] {
        let side = (count as f64).sqrt().ceil() as usize;
        let (ps, v_hat) = dense_configuration(side, count.div_ceil(side), 3);
        let margin = 0.1;
        let bytes = 56.0 * ps.len() as f64;
        push(
            &mut out,
            copy,
            "broad_phase",
            ps.len(),
            "particles",
            median(reps, 1, || {
                Ok(wall(1, || {
                    std::hint::black_box(constraints(&ps, &[], &[], margin));
                }))
            })?,
            bytes,
        );
        let cs = constraints(&ps, &[], &[], margin);
        let masses: Vec<f64> = ps.iter().map(|p| p.mass()).collect();
        let t = median(reps, 1, || {
            let (mut v, mut l) = (v_hat.clone(), vec![0.0; cs.len()]);
            Ok(wall(1, || {
                project(&cs, &masses, 0.1, &mut v, &mut l, 0.0, 1, Method::Uzawa);
            }))
        })?;
        push(&mut out, copy, "contact_iteration", ps.len(), "particles", t, 48.0 * cs.len() as f64 + 32.0 * ps.len() as f64);
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    Ok(KernelReport {
        device: format!("CPU, {threads} threads"),
        backend: "cpu".into(),
        timing: "wall time; bytes are each kernel's compulsory traffic (f64 values, 8-byte indices)".into(),
        copy_gbps: copy,
        kernels: out,
        not_measured: vec!["pcg_iteration, pressure_uzawa_iteration: the CPU reference solves each step directly (LDLT), it has no iterations".into()],
    })
}

/// Device copy bandwidth (read + write) with copy_buffer_to_buffer.
fn gpu_copy_gbps(gpu: &Gpu) -> Result<f64> {
    let bytes = (64u64 << 20).min(gpu.limits.max_buffer_size / 2).min(gpu.limits.max_storage_buffer_binding_size);
    let (a, b) = (gpu.zeros("copy a", bytes)?, gpu.zeros("copy b", bytes)?);
    let t = median(5, 4, || {
        gpu.wait()?;
        let t0 = Instant::now();
        gpu.submit(|enc| (0..4).for_each(|_| enc.copy_buffer_to_buffer(&a, 0, &b, 0, bytes)));
        gpu.wait()?;
        Ok(t0.elapsed().as_secs_f64())
    })?;
    Ok(2.0 * bytes as f64 / t / 1e9)
}

pub fn bench_gpu(gpu: &Gpu, sizes: &[(usize, usize)], reps: usize) -> Result<KernelReport> {
    let k = Kernels::new(gpu)?;
    let timer = Timer::new(gpu);
    let time_list = |gpu: &Gpu, k: &Kernels, list: &[Dispatch], batch: usize| timer.seconds(gpu, k, &[list], batch);
    let copy = gpu_copy_gbps(gpu)?;
    let mut out = Vec::new();
    for &(nx, ny) in sizes {
        let mut host = CpuFluid::new(scene(nx, ny)?.problem)?;
        let ops = host.step_operators(2)?;
        let sys = DeviceCsr::upload(gpu, &ops.system.row_ptr, &ops.system.col_idx, &ops.system.values)?;
        let (n, nnz) = (ops.system.n_rows(), ops.system.values.len());
        let x = gpu.upload("x", &vec![1.0f32; n])?;
        let y = gpu.zeros("y", 4 * n as u64)?;
        let scalars = gpu.upload("scalars", &[0.5f32; 8])?;
        let (_, m) = reduction_slices(n);
        let partials = gpu.zeros("partials", 4 * m as u64)?;
        let o = Ops { gpu, k: &k, scalars: &scalars, partials: &partials };
        let spmv_bytes = (nnz * 8 + (n + 1) * 4 + 2 * n * 4) as f64;
        let b = batch_for(spmv_bytes);
        let list = [o.spmv(&sys, &x, &y)];
        push(&mut out, copy, "spmv", nnz, "nonzeros", median(reps, b, || time_list(gpu, &k, &list, b))?, spmv_bytes);
        let b = batch_for(8.0 * n as f64);
        let list = o.dot(n, &x, &y, 0);
        push(&mut out, copy, "dot", n, "entries", median(reps, b, || time_list(gpu, &k, &list, b))?, 8.0 * n as f64);
        let list = [o.axpy(n, 0, 1.0, &x, &y)];
        push(&mut out, copy, "axpy", n, "entries", median(reps, b, || time_list(gpu, &k, &list, b))?, 12.0 * n as f64);
        // The counting sorts' exclusive scan (the cover's over all elements each step), over
        // one count per row: the counts read twice, the offsets written once.
        let (counts, offsets) = (gpu.upload("scan counts", &vec![1u32; n])?, gpu.zeros("scan offsets", 4 * (n as u64 + 1))?);
        let list = o.scan(n, &counts, &offsets)?;
        push(&mut out, copy, "scan", n, "entries", median(reps, b, || time_list(gpu, &k, &list, b))?, 12.0 * n as f64);
        // The step's assembly on the device: the particles' share and the history load, on
        // pipe-100's physics with the disks this channel length holds.
        if k.has("penalized_local") {
            let (assembly, history) = assembly_lists(gpu, &k, disks_for(nx))?;
            let b = batch_for(assembly.2);
            push(&mut out, copy, "penalized_assembly (f64)", assembly.1, "covered elements", median(reps, b, || time_list(gpu, &k, &assembly.0, b))?, assembly.2);
            let b = batch_for(history.2);
            push(&mut out, copy, "history_load (f64)", history.1, "velocity rows", median(reps, b, || time_list(gpu, &k, &history.0, b))?, history.2);
            let cover = cover_list(gpu, &k, disks_for(nx))?;
            let b = batch_for(cover.2);
            push(&mut out, copy, "cover (f64)", cover.1, "elements", median(reps, b, || time_list(gpu, &k, &cover.0, b))?, cover.2);
        }
        let rigid = rigid_list(gpu, &k, disks_for(nx))?;
        let b = batch_for(rigid.2);
        push(&mut out, copy, "rigid_extraction", rigid.1, "covered elements", median(reps, b, || time_list(gpu, &k, &rigid.0, b))?, rigid.2);
        // The Cahouet–Chabard Laplacian's V-cycle and its per-step setup.
        if let Some(l) = &ops.pressure_laplacian {
            let hierarchy = crate::gpu::aggregation::Hierarchy::new(&l.row_ptr, &l.col_idx, &l.values).context("the pressure Laplacian does not coarsen")?;
            let mg = crate::gpu::multigrid::DeviceHierarchy::new(gpu, hierarchy, crate::gpu::fluid::GpuSolverSettings::default().laplacian_sweeps)?;
            let fine = DeviceCsr::upload(gpu, &l.row_ptr, &l.col_idx, &l.values)?;
            let setup = mg.setup(gpu, &k, &fine);
            crate::gpu::ops::run(gpu, &k, &[&setup]);
            let rows = l.n_rows();
            let (r, z) = (gpu.upload("r", &vec![1.0f32; rows])?, gpu.zeros("z", 4 * rows as u64)?);
            let cycle = mg.cycle(gpu, &k, &fine, &r, &z);
            let b = batch_for(mg.cycle_bytes());
            push(&mut out, copy, "laplacian_vcycle", rows, "pressure unknowns", median(reps, b, || time_list(gpu, &k, &cycle, b))?, mg.cycle_bytes());
            let b = batch_for(mg.setup_bytes());
            push(&mut out, copy, "laplacian_setup", rows, "pressure unknowns", median(reps, b, || time_list(gpu, &k, &setup, b))?, mg.setup_bytes());
        }
        // One Jacobi-PCG iteration on the velocity block.
        let a = DeviceCsr::upload(gpu, &ops.a.row_ptr, &ops.a.col_idx, &ops.a.values)?;
        let pcg = Pcg::new(gpu, &k, &a, &ops.a.inverse_diagonal())?;
        let (nv, annz) = (ops.a.n_rows(), ops.a.values.len());
        let bytes = (annz * 8 + (nv + 1) * 4 + 13 * nv * 4) as f64;
        let b = batch_for(bytes);
        push(&mut out, copy, "pcg_iteration", nv, "velocity unknowns", median(reps, b, || time_list(gpu, &k, pcg.iteration(), b))?, bytes);
        // Characteristics at every trace point.
        let tables = crate::gpu::locate::MeshTables::new(&host.space, host.locator());
        let np = ops.trace_points.len();
        let tp = tables.params(np, 0.005, true);
        let u = gpu.upload("u", &vec![0.01f32; ops.n_velocity])?;
        let (points, hist) = (gpu.upload("points", &ops.trace_points)?, gpu.zeros("history", 8 * np as u64)?);
        let list = [tables.upload(gpu)?.trace_dispatch(gpu, &k, &tp, &points, &u, &u, &hist)];
        let bytes = 400.0 * np as f64;
        let b = batch_for(bytes);
        push(&mut out, copy, "characteristics", np, "points", median(reps, b, || time_list(gpu, &k, &list, b))?, bytes);
        if k.has("refine_residual") {
            let list = [refine_residual_dispatch(gpu, &k, &ops)?];
            let bytes = (ops.system_f64.len() * 12 + (n + 1) * 4 + n * 8 + 2 * n * 4) as f64;
            let b = batch_for(bytes);
            push(&mut out, copy, "refine_residual (f64)", n, "unknowns", median(reps, b, || time_list(gpu, &k, &list, b))?, bytes);
        }
    }
    // The particle kernels, as `bench scale --gpu` times them (wall time around a projection).
    for count in [100usize, 1000, 10_000] {
        let p = crate::bench::scale::gpu_contact_point(gpu, &k, count)?;
        push(&mut out, copy, "broad_phase", p.particles, "particles", p.seconds["broad_phase"], 56.0 * p.particles as f64);
        push(&mut out, copy, "contact_iteration", p.particles, "particles", p.seconds["contact_iteration"], 48.0 * p.seconds["constraints"] + 32.0 * p.particles as f64);
    }
    if k.has("cluster_factor") {
        // pipe-100's physics in the largest size's channel length (pipe-100 itself at full size).
        let count = ((sizes.iter().map(|s| s.0).max().unwrap_or(280) as f64 / 2.8).round() as usize).max(4);
        // At full size on a hardware GPU also ten times the disks (about 830 blocks): whether
        // the band sweeps, m dependent rows per block, beat the dense read depends on how many
        // blocks run at once (on lavapipe that setup alone would take minutes).
        let counts = if count >= 100 && gpu.adapter.hardware { vec![count, 10 * count] } else { vec![count] };
        for count in counts {
            let point = cluster_setup_point(gpu, &k, &timer, count, reps)?;
            push(&mut out, copy, "cluster_setup (f64)", point.unknowns, "block unknowns", point.setup_s, point.inverse_bytes);
            push(&mut out, copy, "cluster_setup_band (f64)", point.unknowns, "block unknowns", point.band_setup_s, point.band_setup_bytes);
            push(&mut out, copy, "column_tables", point.read_rows, "read pressure rows", point.tables_s, point.tables_bytes);
            push(&mut out, copy, "block_jacobi", point.unknowns, "block unknowns", point.apply_s, point.apply_bytes);
            push(&mut out, copy, "block_band_sweeps", point.unknowns, "block unknowns", point.sweeps_s, point.sweeps_bytes);
        }
    }
    let timing = format!("{}; batches in one compute pass; broad_phase and contact_iteration by wall time around a device projection; cluster_setup by wall time around its dispatches and read-back, bytes = the f32 inverses it writes (cluster_setup_band: the f32 band factors, columns and Schur blocks); column_tables by wall time around the band columns' table (its buffers, two submissions and the totals' read-back), bytes = B's structure at the read rows and the unknowns' tables there twice, four scans and the table{}", timer.method(), if gpu.adapter.hardware { "" } else { "; a SOFTWARE adapter: correctness only, never a speed reference" });
    Ok(KernelReport {
        device: format!("{} ({}, {})", gpu.adapter.name, gpu.adapter.backend, gpu.adapter.device_type),
        backend: "gpu".into(),
        timing,
        copy_gbps: copy,
        kernels: out,
        not_measured: vec!["pressure_uzawa_iteration: one outer iteration contains a full inner solve; see `compare` for its counts and stage times".into()],
    })
}

/// What `cluster_setup_point` measured: the unknowns in blocks, the median wall seconds of one
/// setup with the dense inverses and the bytes it writes, the same for the setup of the band
/// factors and their columns ([solver] gpu_band_factors, no inverses), and one block-Jacobi
/// application of the inner PCG (the velocity groups) by the dense inverses and by the band
/// factors' two sweeps, each with its compulsory bytes.
struct ClusterPoint {
    unknowns: usize,
    setup_s: f64,
    inverse_bytes: f64,
    band_setup_s: f64,
    band_setup_bytes: f64,
    apply_s: f64,
    apply_bytes: f64,
    sweeps_s: f64,
    sweeps_bytes: f64,
    /// The band columns' table made on the device (DeviceColumns::make) for this many read
    /// pressure rows.
    read_rows: usize,
    tables_s: f64,
    tables_bytes: f64,
}

/// The device factorization of the block-Jacobi blocks and the Schur diagonal and Schur blocks
/// (cluster.wgsl, schur.wgsl) on the first step of `count` disks at pipe-100's h = R/3, from
/// the dense inverses and from the band factors' columns, and the inner PCG's block-Jacobi
/// application through each.
fn cluster_setup_point(gpu: &Gpu, k: &Kernels, timer: &Timer, count: usize, reps: usize) -> Result<ClusterPoint> {
    use crate::gpu::cluster::{BandColumns, ClusterLayout, DeviceSchur};
    let mut host = CpuFluid::new(crate::bench::scale::pipe_scene(count)?.problem)?;
    host.device_blocks = true;
    let ops = host.step_operators(1)?;
    let patch = ops.schur_patch.as_ref().expect("exported for the device");
    let csr = |m: &crate::cpu::Csr32| DeviceCsr::upload(gpu, &m.row_ptr, &m.col_idx, &m.values);
    let (a, b) = (csr(&ops.a)?, csr(&ops.b)?);
    let a_diag = gpu.upload("a inverse diagonal", &ops.a.inverse_diagonal())?;
    let minv = gpu.upload("pressure mass inverse", &ops.pressure_mass_inverse)?;
    let timed_setup = |layout: &ClusterLayout| -> Result<f64> {
        let setup = DeviceSchur::new(gpu, k, (&a, &a_diag), &b, layout, &minv)?;
        median(reps, 1, || {
            let t0 = Instant::now();
            setup.run(gpu, k)?;
            Ok(t0.elapsed().as_secs_f64())
        })
    };
    let dense = ClusterLayout::new(gpu, &ops.blocks, &ops.b, Some(patch), true, &[], None, None)?;
    let setup_s = timed_setup(&dense)?;
    let band = ClusterLayout::new(gpu, &ops.blocks, &ops.b, Some(patch), true, &[], None, Some(BandColumns { kernels: k, b: &b }))?;
    let band_setup_s = timed_setup(&band)?;
    let (read_rows, tables_s, tables_bytes) = column_tables_timing(gpu, k, &b, &ops, &band, reps)?;
    let unknowns = dense.groups.iter().map(|t| t.rows()).sum();
    let entries: usize = dense.groups.iter().map(|t| t.entries()).sum();
    let schur_entries = dense.pressure.as_ref().map_or(0, |(t, _)| t.entries());
    let band_entries: usize = band.groups.iter().zip(&band.blocks).filter(|(_, g)| g.band.is_some()).map(|(t, _)| crate::gpu::twins::band_offsets(t).1).sum();
    let nv = ops.a.n_rows();
    let (r, z) = (gpu.upload("r", &vec![1.0f32; nv])?, gpu.zeros("z", 4 * nv as u64)?);
    let sweeps: Vec<Dispatch> = band.blocks.iter().filter_map(|g| g.band.as_ref().map(|bf| g.band_sweeps(gpu, k, bf, &r, &z))).collect();
    let apply: Vec<Dispatch> = dense.blocks.iter().map(|g| g.apply(gpu, k, &r, &z)).collect();
    // Each inverse entry once; per row its block, place, unknown, r and z.
    let apply_bytes = 4.0 * (entries + 5 * unknowns) as f64;
    let batch = batch_for(apply_bytes);
    let apply_s = median(reps, batch, || timer.seconds(gpu, k, &[&apply], batch))?;
    // Each band entry once per sweep; per row its unknown twice, r and z.
    let sweeps_bytes = 4.0 * (2 * band_entries + 4 * unknowns) as f64;
    let batch = batch_for(sweeps_bytes);
    let sweeps_s = median(reps, batch, || timer.seconds(gpu, k, &[&sweeps], batch))?;
    // The band setup writes both f32 copies of the factors, the columns and the Schur blocks.
    let band_setup_bytes = 4.0 * (2 * band_entries + band.column_entries() + schur_entries) as f64;
    Ok(ClusterPoint {
        unknowns,
        setup_s,
        inverse_bytes: 4.0 * (entries + schur_entries) as f64,
        band_setup_s,
        band_setup_bytes,
        apply_s,
        apply_bytes,
        sweeps_s,
        sweeps_bytes,
        read_rows,
        tables_s,
        tables_bytes,
    })
}

/// The median wall seconds of making the swept groups' column tables of `band` on the device
/// again, with the read rows and the compulsory bytes.
fn column_tables_timing(gpu: &Gpu, k: &Kernels, b: &DeviceCsr, ops: &crate::cpu::StepOperators, band: &crate::gpu::cluster::ClusterLayout, reps: usize) -> Result<(usize, f64, f64)> {
    use crate::gpu::schur_columns::{read_rows, DeviceColumns};
    let patch = ops.schur_patch.as_ref().expect("exported for the device");
    let rows = read_rows(patch, band.pressure.as_ref().map(|(t, _)| t));
    let swept: Vec<bool> = band.blocks.iter().map(|d| d.band.is_some()).collect();
    let (dof_group, dof_row) = crate::gpu::cluster::dof_tables(&band.groups, &patch.dirichlet);
    let dofs = (gpu.upload("dof group", &dof_group)?, gpu.upload("dof row", &dof_row)?);
    let mut columns = 0;
    let seconds = median(reps, 1, || {
        let t0 = Instant::now();
        let (made, _) = DeviceColumns::make(gpu, k, (&b.row_ptr, &b.col_idx, b.n), &rows, &band.blocks, &swept, (&dofs.0, &dofs.1))?;
        columns = made.iter().flatten().map(|c| c.count as usize).sum();
        Ok(t0.elapsed().as_secs_f64())
    })?;
    // Per swept group: the rows' pointers and, per B entry, its column, group, row and block,
    // in the count and in the fill; the scans read and write n + 1 entries twice each.
    let entries: usize = rows.iter().map(|&r| (ops.b.row_ptr[r as usize + 1] - ops.b.row_ptr[r as usize]) as usize).sum();
    let groups = swept.iter().filter(|&&s| s).count();
    let bytes = groups * (2 * (8 * rows.len() + 16 * entries) + 4 * 8 * (b.n + 1)) + 16 * columns;
    Ok((rows.len(), seconds, bytes as f64))
}

/// pipe-100's disks in a channel of `nx` cells at its resolution (pipe-100 itself at 280).
fn disks_for(nx: usize) -> usize {
    ((nx as f64 / 2.8).round() as usize).max(4)
}

/// Rigid extraction on the device (rigid_extract) over the covered elements of `count` disks at
/// pipe-100's h = R/3, with its compulsory bytes (each part's element, moments and corners, its
/// six nodes and their velocities, and each particle's result).
fn rigid_list(gpu: &Gpu, k: &Kernels, count: usize) -> Result<Timed> {
    use crate::gpu::bodies::{DeviceBodies, RigidParts};
    use crate::gpu::contact::DeviceProjection;
    let mut host = CpuFluid::new(crate::bench::scale::pipe_scene(count)?.problem)?;
    host.cover_particles();
    let n = host.particles.len();
    let tri: Vec<u32> = host.space.elements.iter().flat_map(|e| e.map(|n| n as u32)).collect();
    let tri_nodes = gpu.upload("tri_nodes", &tri)?;
    let u = gpu.upload("u", &vec![0.01f32; 2 * host.space.n_velocity_nodes()])?;
    let mut bodies = DeviceBodies::new(gpu, k, &host, DeviceProjection { method: Method::Nesterov, tolerance: 1e-6, max_iter: 100, check_every: 20 })?;
    bodies.bind_fluid(gpu, k, &u);
    let parts = RigidParts::from_host(&host, &(0..n).collect::<Vec<_>>(), n);
    bodies.set_parts(gpu, k, &parts, &u, &tri_nodes)?;
    let m = parts.elem.len();
    Ok((vec![bodies.rigid_dispatch().clone()], m, ((4 + 64 + 24 + 6 * 4 + 6 * 8) * m + 12 * n) as f64))
}

/// The device's cover of `count` disks at pipe-100's h = R/3 (cover.wgsl: classification
/// through the particle grid, the scans, the parts' moments and rigid extraction's lists), with
/// its compulsory bytes (each element's corners, area, size and tables; each part's moments,
/// coefficients and rigid entry).
fn cover_list(gpu: &Gpu, k: &Kernels, count: usize) -> Result<Timed> {
    use crate::gpu::bodies::DeviceBodies;
    use crate::gpu::contact::DeviceProjection;
    use crate::gpu::cover::{CoverParticles, CoverSetup, DeviceCover};
    let mut host = CpuFluid::new(crate::bench::scale::pipe_scene(count)?.problem)?;
    host.cover_particles();
    let bodies = DeviceBodies::new(gpu, k, &host, DeviceProjection { method: Method::Nesterov, tolerance: 1e-6, max_iter: 100, check_every: 20 })?;
    bodies.contact.build_grid(gpu, k);
    let covered = host.cover.covered_elements().len();
    let setup = CoverSetup::new(&host, &host.particles, &bodies.contact.layout.prm, 1.0 / host.problem.dt, 2 * covered + 64)?;
    let b = &bodies.contact.buffers;
    let mut cover = DeviceCover::new(gpu, k, &setup, CoverParticles { shape: &b.shape, cell_start: &b.cell_start, sorted: &b.sorted })?;
    cover.run(gpu, k, 1.0 / host.problem.dt);
    let (slots, parts) = cover.totals(gpu)?;
    anyhow::ensure!(slots == covered, "the device's cover found {slots} covered elements, the host's {covered}");
    let nt = host.space.mesh.triangles.len();
    Ok((cover.dispatches().to_vec(), nt, (100 * nt + 250 * parts) as f64))
}

/// The dispatches of the device's assembly (penalized_local, penalized_gather) and of its
/// history load on the second step of `count` disks at pipe-100's h = R/3, each with its size
/// and compulsory bytes (points, local matrices written and read, the touched rows' values
/// read and written in f64 and f32; the history at seven points per element, the connectivity
/// and the load).
type Timed = (Vec<Dispatch>, usize, f64);
fn assembly_lists(gpu: &Gpu, k: &Kernels, count: usize) -> Result<(Timed, Timed)> {
    use crate::gpu::history::{DeviceHistory, HistoryMesh, HistoryScales};
    use crate::gpu::penalized::{DevicePenalized, PenalizedMesh, PenalizedTargets};
    let mut host = CpuFluid::new(crate::bench::scale::pipe_scene(count)?.problem)?;
    (host.device_blocks, host.device_assembly) = (true, true);
    let ops = host.step_operators(2)?;
    let pen = ops.penalized.as_ref().expect("a particle scene exports its covered elements");
    let dirichlet = &ops.schur_patch.as_ref().expect("exported with the device's blocks").dirichlet;
    let (nv, nn) = (ops.n_velocity, ops.n_velocity / 2);
    let tri: Vec<u32> = host.space.elements.iter().flat_map(|e| e.map(|n| n as u32)).collect();
    let a = DeviceCsr::upload(gpu, &ops.a.row_ptr, &ops.a.col_idx, &ops.a.values)?;
    let system = crate::gpu::refine::DeviceSystem::upload(gpu, &ops.system.row_ptr, &ops.system.col_idx, &ops.system_f64, crate::gpu::buffers::f64_per_binding(gpu, None))?;
    let inv = gpu.upload("inverse diagonal", &ops.a.inverse_diagonal())?;
    let tri_nodes = gpu.upload("tri_nodes", &tri)?;
    let mesh = PenalizedMesh::new(gpu, &tri, nn, dirichlet, &host.inflow_values())?;
    let lift = gpu.upload("lift v", &ops.inflow_lift[..nv])?;
    let targets = PenalizedTargets { system_row_ptr: &system.row_ptr, system_col_idx: &system.col_idx, system_values: &system.values, a: &a, inv_diag: &inv, lift: &lift };
    let assembly = DevicePenalized::new(gpu, k, pen, &mesh, &tri_nodes, targets)?;
    let mut touched = vec![false; nv];
    for &t in &pen.elements {
        for n in host.space.elements[t as usize] {
            touched[n] = !dirichlet[n];
            touched[nn + n] = !dirichlet[nn + n];
        }
    }
    let touched_entries: usize = (0..nv).filter(|&r| touched[r]).map(|r| (ops.a.row_ptr[r + 1] - ops.a.row_ptr[r]) as usize).sum();
    let slots = pen.elements.len();
    let assembly_bytes = (std::mem::size_of::<crate::cpu::PenalizedPart>() * pen.parts.len() + 48 * slots + 2 * 8 * 144 * slots + 20 * touched_entries) as f64;
    let pb = &host.problem;
    let rhs_v = gpu.zeros("rhs v", 4 * nv as u64)?;
    let scales = HistoryScales { rho: pb.density, dt: pb.dt, mass_factor: ops.mass_factor, gravity: pb.gravity };
    let history = DeviceHistory::new(gpu, k, &HistoryMesh::new(gpu, &host.space)?, &mesh, &assembly.slots, &tri_nodes, scales, &rhs_v)?;
    let nt = host.space.mesh.triangles.len();
    let history_bytes = (56 * nt + 24 * nt + 8 * nt + 4 * nv + 4 * (nn + 6 * nt)) as f64;
    Ok(((assembly.dispatches().to_vec(), slots, assembly_bytes), (vec![history.load], nv, history_bytes)))
}

/// The f64 residual of the refinement (refine.wgsl) on the whole system.
fn refine_residual_dispatch(gpu: &Gpu, k: &Kernels, ops: &crate::cpu::StepOperators) -> Result<Dispatch> {
    let (n, nv) = (ops.system.n_rows(), ops.n_velocity);
    let system = crate::gpu::refine::DeviceSystem::upload(gpu, &ops.system.row_ptr, &ops.system.col_idx, &ops.system_f64, crate::gpu::buffers::f64_per_binding(gpu, None))?;
    let params = gpu.uniform("refine", &crate::gpu::refine::RefineParams { n: n as u32, nv: nv as u32, scale: 1.0, split: system.values.split });
    let x = gpu.zeros("x f64", 8 * n as u64)?;
    let (rv, rq) = (gpu.upload("rhs v", &vec![1.0f32; nv])?, gpu.upload("rhs p", &vec![1.0f32; n - nv])?);
    let (cv, cq) = (gpu.zeros("corr v", 4 * nv as u64)?, gpu.zeros("corr p", 4 * (n - nv) as u64)?);
    let binds = [(0, &params), (1, &system.row_ptr), (2, &system.col_idx), (3, &system.values.lo), (14, &system.values.hi), (4, &x), (5, &rv), (6, &rq), (7, &cv), (8, &cq)];
    Ok(Dispatch { entry: "refine_residual", bind: k.bind(gpu, "refine_residual", &binds), groups: k.groups(n as u32, 256) })
}
