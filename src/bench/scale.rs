//! `pipeflow bench scale`: time per stage as the particle count grows, with the fitted log–log
//! slope per stage (linear is the target). Contact stages alone from 100 to 100,000 disks;
//! full steps of the pipe-100 physics at a fixed number of mesh cells per particle, on the CPU
//! reference (25 to 200 disks) and, with `--gpu`, on the GPU step (100 to 10,000 disks).

use crate::backend::{step, StageTimes, Stages};
use crate::cpu::CpuFluid;
use crate::gpu::cluster::BlockListing;
use crate::gpu::contact::{shape_of, ContactLayout, DeviceContact, DeviceProjection};
use crate::gpu::fluid::GpuFluid;
use crate::gpu::{AdapterChoice, Gpu, Kernels};
use crate::particles::contact::{constraints, project, Method};
use crate::scene::Scene;
use crate::validate::contact::dense_configuration;
use anyhow::Result;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

#[derive(Debug, Serialize)]
pub struct ScalePoint {
    pub particles: usize,
    /// Velocity + pressure unknowns (0 for the contact-only series).
    pub unknowns: usize,
    pub seconds: BTreeMap<String, f64>,
    /// GPU full steps: the most device memory the step's buffers held at once (bytes).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub device_peak_bytes: Option<u64>,
}

#[derive(Debug, Serialize)]
pub struct ScaleReport {
    pub contact: Vec<ScalePoint>,
    pub contact_slopes: BTreeMap<String, f64>,
    /// The slopes over the points from 1,000 disks on (issue 5's range: 1,000 to 100,000).
    pub contact_slopes_from_1000: BTreeMap<String, f64>,
    /// The same contact series on the device (with `--gpu`), and its adapter.
    pub gpu_contact: Vec<ScalePoint>,
    pub gpu_contact_slopes: BTreeMap<String, f64>,
    pub gpu_contact_slopes_from_1000: BTreeMap<String, f64>,
    pub gpu_adapter: Option<String>,
    pub full_step: Vec<ScalePoint>,
    pub full_step_slopes: BTreeMap<String, f64>,
    /// The same full steps on the device (with `--gpu`).
    pub gpu_full_step: Vec<ScalePoint>,
    pub gpu_full_step_slopes: BTreeMap<String, f64>,
    /// The host's share of a GPU particle step that makes the preconditioners' tables.
    pub host_share: Vec<ScalePoint>,
    pub host_share_slopes: BTreeMap<String, f64>,
    pub note: String,
}

/// Least-squares slope of log(y) against log(x).
pub fn loglog_slope(x: &[f64], y: &[f64]) -> f64 {
    let (lx, ly): (Vec<f64>, Vec<f64>) = x.iter().zip(y).filter(|(a, b)| **a > 0.0 && **b > 0.0).map(|(a, b)| (a.ln(), b.ln())).unzip();
    let n = lx.len() as f64;
    let (mx, my) = (lx.iter().sum::<f64>() / n, ly.iter().sum::<f64>() / n);
    let sxy: f64 = lx.iter().zip(&ly).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = lx.iter().map(|a| (a - mx) * (a - mx)).sum();
    sxy / sxx
}

/// The slopes over the points of at least `from` particles (none where fewer than two).
fn slopes_from(points: &[ScalePoint], from: usize) -> BTreeMap<String, f64> {
    let kept: Vec<&ScalePoint> = points.iter().filter(|p| p.particles >= from).collect();
    match kept.len() {
        0 | 1 => BTreeMap::new(),
        _ => slopes_of(&kept),
    }
}

fn slopes(points: &[ScalePoint]) -> BTreeMap<String, f64> {
    slopes_of(&points.iter().collect::<Vec<_>>())
}

fn slopes_of(points: &[&ScalePoint]) -> BTreeMap<String, f64> {
    let x: Vec<f64> = points.iter().map(|p| p.particles as f64).collect();
    let stages: Vec<String> = points.first().map(|p| p.seconds.keys().cloned().collect()).unwrap_or_default();
    stages
        .into_iter()
        .map(|s| {
            let y: Vec<f64> = points.iter().map(|p| p.seconds[&s]).collect();
            let slope = loglog_slope(&x, &y);
            (s, slope)
        })
        .collect()
}

/// Best of three: broad phase (candidate constraints) and the projection to tolerance.
fn contact_point(count: usize) -> ScalePoint {
    let side = (count as f64).sqrt().ceil() as usize;
    let (ps, v_hat) = dense_configuration(side, count.div_ceil(side), 7);
    let masses: Vec<f64> = ps.iter().map(|p| p.mass()).collect();
    let (dt, margin) = (0.1, 2.0 * 0.1 * 1.5 + 0.042);
    let best = |f: &mut dyn FnMut()| {
        (0..3)
            .map(|_| {
                let t0 = Instant::now();
                f();
                t0.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let mut cs = Vec::new();
    let broad = best(&mut || cs = constraints(&ps, &[], &[], margin));
    let r_min = ps.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
    let mut iterations = 0;
    let projection = best(&mut || {
        let (mut v, mut l) = (v_hat.clone(), vec![0.0; cs.len()]);
        iterations = project(&cs, &masses, dt, &mut v, &mut l, 1e-6 * r_min, 100_000, Method::Nesterov).iterations;
    });
    let one = best(&mut || {
        let (mut v, mut l) = (v_hat.clone(), vec![0.0; cs.len()]);
        project(&cs, &masses, dt, &mut v, &mut l, 0.0, 1, Method::Uzawa);
    });
    ScalePoint {
        particles: ps.len(),
        unknowns: 0,
        seconds: BTreeMap::from([
            ("broad_phase".into(), broad),
            ("projection_to_tolerance".into(), projection),
            ("contact_iteration".into(), one),
            ("projection_iterations".into(), iterations as f64),
            ("constraints".into(), cs.len() as f64),
        ]),
        device_peak_bytes: None,
    }
}

/// The contact series on the device: the projection to tolerance from a cold start (constraint
/// build included) and the time per dual iteration, best of three, wall time after device waits.
pub(crate) fn gpu_contact_point(gpu: &Gpu, k: &Kernels, count: usize) -> Result<ScalePoint> {
    let side = (count as f64).sqrt().ceil() as usize;
    let (ps, v_hat) = dense_configuration(side, count.div_ceil(side), 7);
    let r_min = ps.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
    let lo = [-1.0, -1.0];
    let hi = [side as f64 + 1.0, count.div_ceil(side) as f64 + 1.0];
    // The CPU series' margin: 2 Δt max|V̂| + 0.042 (v_hat is uniform in [-1, 1]²).
    let layout = ContactLayout::new((lo, hi), &[], &[], &ps, 0.1, 0.042 / r_min, None);
    let shape = shape_of(&ps);
    let v32: Vec<[f32; 2]> = v_hat.iter().map(|v| [v[0] as f32, v[1] as f32]).collect();
    let timed = |method: Method, tolerance: f64, max_iter: usize, check_every: usize| -> Result<(f64, usize, usize)> {
        let mut best = (f64::INFINITY, 0, 0);
        for _ in 0..3 {
            let mut dc = DeviceContact::new(gpu, k, layout.clone(), DeviceProjection { method, tolerance, max_iter, check_every })?;
            dc.upload(gpu, &shape, &v32);
            gpu.wait()?;
            let t0 = Instant::now();
            let r = dc.project(gpu, k)?;
            let s = t0.elapsed().as_secs_f64();
            if s < best.0 {
                best = (s, r.iterations, r.constraints);
            }
        }
        Ok(best)
    };
    let (projection, iterations, constraints) = timed(Method::Nesterov, 1e-6 * r_min, 100_000, 20)?;
    let (build, _, _) = timed(Method::Uzawa, 0.0, 0, 1)?;
    let (forty, _, _) = timed(Method::Uzawa, 0.0, 40, 40)?;
    Ok(ScalePoint {
        particles: ps.len(),
        unknowns: 0,
        seconds: BTreeMap::from([
            ("broad_phase".into(), build),
            ("projection_to_tolerance".into(), projection),
            ("contact_iteration".into(), ((forty - build) / 40.0).max(0.0)),
            ("projection_iterations".into(), iterations as f64),
            ("constraints".into(), constraints as f64),
        ]),
        device_peak_bytes: None,
    })
}

/// The pipe-100 physics in a channel holding `count` disks at the same density of disks and
/// the same h = R/3 (about 1230 velocity + pressure unknowns per disk).
pub(crate) fn pipe_scene(count: usize) -> Result<Scene> {
    let length = 1.4 * count as f64 / 100.0;
    let nx = (280.0 * count as f64 / 100.0).round() as usize;
    let text = format!(
        "[mesh]\nkind = \"channel\"\nlength = {length}\nheight = 0.24\nnx = {nx}\nny = 48\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.04\n[[particle_sets]]\ncount = {count}\nradius = 0.015\ndensity = 2250.0\nregion = [0.0, 0.0, {x1}, 0.24]\nseed = 2024\nmin_gap = 0.006\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 2\n", x1 = length * (1.0 - 1e-9)
    );
    Ok(Scene::from_str(&text, Path::new("bench-scale.toml"))?)
}

/// One step of `pipe_scene(count)` after a first one, per stage, on `backend`.
fn timed_second_step(backend: &mut dyn Stages) -> Result<BTreeMap<String, f64>> {
    step(backend, &mut StageTimes::default())?;
    let mut times = StageTimes::default();
    step(backend, &mut times)?;
    Ok(times.0)
}

fn full_step_point(count: usize) -> Result<ScalePoint> {
    let mut f = CpuFluid::new(pipe_scene(count)?.problem)?;
    let seconds = timed_second_step(&mut f)?;
    Ok(ScalePoint { particles: count, unknowns: f.n_dofs(), seconds, device_peak_bytes: None })
}

/// The GPU step on a device of its own (the adapter `--gpu` picks); the host's share of a
/// particle step (covering and exporting the penalized operators) is in `assemble`.
fn gpu_full_step_point(count: usize) -> Result<ScalePoint> {
    let mut g = GpuFluid::new(pipe_scene(count)?.problem, Gpu::open(AdapterChoice::Any)?)?;
    let seconds = timed_second_step(&mut g)?;
    Ok(ScalePoint { particles: count, unknowns: g.host().n_dofs(), seconds, device_peak_bytes: Some(g.peak_buffer_bytes()) })
}

/// A hardware GPU's storage binding (wgpu caps one at 2 GiB): the block listing's groups.
const HARDWARE_BINDING_BYTES: u64 = 2 << 30;

/// The host's part of a GPU particle step that makes the tables, on `pipe_scene(count)` with
/// the export a device with SHADER_F64 asks for (it covers, assembles, factorizes, makes the
/// Laplacian, the blocks and the particle vertices): the export of the step's operators and
/// tables, and the listing of the blocks for the device by their shape (BlockListing::of_device:
/// the device keeps their rows and gives each unknown its group and row). The host's cover, its blocks, its particle vertices and their
/// blocks, untimed, stand in for the device's. Best of three, after a first export that makes
/// the particle-free matrix.
fn host_share_point(count: usize) -> Result<ScalePoint> {
    let mut host = CpuFluid::new(pipe_scene(count)?.problem)?;
    (host.device_blocks, host.device_assembly, host.device_cover, host.device_laplacian, host.device_clusters) = (true, true, true, true, true);
    host.cover_particles();
    host.step_operators(2)?;
    let mut seconds: BTreeMap<String, f64> = BTreeMap::new();
    let mut keep = |stage: &str, t: Instant| {
        let s = t.elapsed().as_secs_f64();
        let best = seconds.entry(stage.to_string()).or_insert(f64::INFINITY);
        *best = best.min(s);
    };
    // Each table step after the first finds the particles moved, as a step moves them: by
    // Δt U_max along the pipe (the Laplacian recomputes only the rows whose D changed).
    let shift = host.problem.dt * host.problem.inlet.map_or(0.0, |i| i.u_max);
    for _ in 0..3 {
        host.particles.iter_mut().for_each(|p| p.x[0] += shift);
        host.cover_particles();
        host.device_vertices = true;
        let t = Instant::now();
        let mut ops = host.step_operators(2)?;
        keep("export", t);
        anyhow::ensure!(ops.blocks.is_empty(), "the export left the blocks to the device");
        let dirichlet = &ops.schur_patch.as_ref().expect("exported for the device's blocks").dirichlet;
        let blocks = host.cluster_blocks(dirichlet, &ops.a);
        let vertices = particle_vertices(&host);
        ops.mark_particle_vertices(&vertices)?;
        let patch = ops.schur_patch.as_mut().expect("exported for the device's blocks");
        patch.vertex_blocks = Some(vertex_blocks(&ops.b, &vertices, &blocks, &patch.dirichlet));
        let patch = &*patch;
        // The device reads back where each block's rows start and its band (untimed, as its
        // blocks); the listing is by that shape alone.
        let shape = crate::gpu::twins::BlockTables::new(&blocks);
        let t = Instant::now();
        let listing = BlockListing::of_device(&shape.block_start, &shape.block_band, patch, true, HARDWARE_BINDING_BYTES)?;
        keep("block_listing", t);
        anyhow::ensure!(listing.groups.iter().map(|g| g.rows()).sum::<usize>() == shape.rows(), "{count} disks: the listing lost rows");
        // With [solver] gpu_band_factors the host also sorts the rows the factors' columns are
        // made for (the device makes the columns).
        let t = Instant::now();
        let rows = crate::gpu::schur_columns::read_rows(patch, listing.pressure.as_ref());
        keep("band_rows", t);
        anyhow::ensure!(!rows.is_empty(), "{count} disks: no pressure row is read");
        anyhow::ensure!(!listing.groups.is_empty(), "{count} disks: the export has no blocks");
        anyhow::ensure!(listing.dofs.is_none(), "{count} disks: the host listed the unknowns' groups, which the device makes");
    }
    Ok(ScalePoint { particles: count, unknowns: host.n_dofs(), seconds, device_peak_bytes: None })
}

/// Per pressure vertex the block its Schur block joins (the device's vertex_owners), from the
/// host's blocks.
fn vertex_blocks(b: &crate::cpu::Csr32, vertices: &[u32], blocks: &[crate::cpu::Block], dirichlet: &[bool]) -> Vec<u32> {
    let groups = crate::gpu::twins::BlockTables::groups(blocks, u64::MAX);
    let (dof_group, dof_row) = crate::gpu::cluster::dof_tables(&groups, dirichlet);
    let mut out = vec![crate::gpu::cluster_tables_twins::NONE; b.n_rows()];
    for (&v, o) in vertices.iter().zip(crate::gpu::cluster_twins::vertex_blocks(b, vertices, &groups, &dof_group, &dof_row)) {
        out[v as usize] = o;
    }
    out
}

/// The pressure vertices of the host's covered elements that a particle holds some of (the
/// device's vertex_marks).
fn particle_vertices(f: &CpuFluid) -> Vec<u32> {
    use crate::gpu::cluster_tables_twins::{marked_vertices, vertex_marks};
    let slots: Vec<u32> = f.cover.covered_elements().iter().map(|&t| t as u32).collect();
    let held: Vec<u32> = slots.iter().map(|&t| u32::from(f.cover.held(t as usize, 0))).collect();
    let tri_nodes: Vec<u32> = f.space.elements.iter().flat_map(|e| e.iter().map(|&a| a as u32)).collect();
    marked_vertices(&vertex_marks(&slots, &held, &tri_nodes, f.space.n_vertices))
}

/// The series `bench scale` can run: each is chosen by `--series`, so a long one can be run alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ScaleSeries {
    /// The contact stages alone (and on the device with `--gpu`).
    Contact,
    /// Full steps of the pipe physics (and on the device with `--gpu`).
    FullStep,
    /// The host's share of a GPU particle step that makes the tables.
    HostShare,
}

pub fn bench_scale(small: bool, gpu: Option<&Gpu>, series: &[ScaleSeries]) -> Result<ScaleReport> {
    let runs = |s: ScaleSeries| series.contains(&s);
    let counts: &[usize] = match (small, runs(ScaleSeries::Contact)) {
        (_, false) => &[],
        (true, true) => &[100, 400, 1600],
        (false, true) => &[100, 1000, 10_000, 100_000],
    };
    let contact: Vec<ScalePoint> = counts.iter().map(|&n| contact_point(n)).collect();
    let gpu_contact: Vec<ScalePoint> = match gpu {
        Some(g) if !counts.is_empty() => {
            let k = Kernels::new(g)?;
            counts.iter().map(|&n| gpu_contact_point(g, &k, n)).collect::<Result<_>>()?
        }
        _ => Vec::new(),
    };
    let steps: &[usize] = match (small, runs(ScaleSeries::FullStep)) {
        (_, false) => &[],
        (true, true) => &[4, 8],
        (false, true) => &[25, 50, 100, 200],
    };
    let full_step: Vec<ScalePoint> = steps.iter().map(|&n| full_step_point(n)).collect::<Result<_>>()?;
    // pipe-10k's count: its exports peak at 22.9 GB.
    let host_counts: &[usize] = match (small, runs(ScaleSeries::HostShare)) {
        (_, false) => &[],
        (true, true) => &[4, 8],
        (false, true) => &[100, 1000, 10_000],
    };
    let host_share: Vec<ScalePoint> = host_counts.iter().map(|&n| host_share_point(n)).collect::<Result<_>>()?;
    let gpu_steps: &[usize] = if small { &[4, 8] } else { &[100, 1000, 10_000] };
    let gpu_full_step: Vec<ScalePoint> = match gpu {
        Some(_) if runs(ScaleSeries::FullStep) => gpu_steps.iter().map(|&n| gpu_full_step_point(n)).collect::<Result<_>>()?,
        _ => Vec::new(),
    };
    Ok(ScaleReport {
        contact_slopes: slopes(&contact),
        contact_slopes_from_1000: slopes_from(&contact, 1000),
        gpu_contact_slopes: slopes(&gpu_contact),
        gpu_contact_slopes_from_1000: slopes_from(&gpu_contact, 1000),
        gpu_contact,
        gpu_adapter: gpu.map(|g| g.adapter.name.clone()),
        full_step_slopes: slopes(&full_step),
        host_share_slopes: slopes(&host_share),
        host_share,
        gpu_full_step_slopes: slopes(&gpu_full_step),
        contact,
        full_step,
        gpu_full_step,
        note: "Contact series: dense hexagonal packings with random velocities (validate contact-projection's generator), best of three; on the CPU reference and, with --gpu, on the device (broad_phase there is the whole constraint build: grid, constraints, adjacency lists). Full steps: second step of each run, per stage, on the CPU reference and, with --gpu, on the GPU step (its assemble stage holds the host's covering and operator export and, where the device has SHADER_F64, the device's factorization of the block-Jacobi blocks). Host share: what the host does at a GPU particle step that makes the preconditioners' tables (every step at solver.gpu_table_drift = 0), with a device that covers, assembles, factorizes and makes the Laplacian, the blocks, the particle vertices and each unknown's group and row: export, block listing and, with [solver] gpu_band_factors, the sorted rows the device makes the band columns for; the particles moved by Δt U_max along the pipe before each, best of three, no device needed.".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(particles: usize, seconds: f64) -> ScalePoint {
        ScalePoint { particles, unknowns: 0, seconds: BTreeMap::from([("stage".into(), seconds)]), device_peak_bytes: None }
    }

    #[test]
    fn slopes_from_a_count_fit_only_the_points_from_there() {
        // Flat (dispatch-bound) below 1,000, quadratic from there on.
        let points = [point(100, 1.0), point(1000, 1.0), point(10_000, 100.0), point(100_000, 10_000.0)];
        assert!((slopes_from(&points, 1000)["stage"] - 2.0).abs() < 1e-12);
        assert!(slopes(&points)["stage"] < 2.0);
        assert!(slopes_from(&points, 100_000).is_empty(), "one point has no slope");
    }
}
