//! `pipeflow bench solver`: iterations of the GPU's inner PCG on the step matrix A of a particle
//! scene (point Jacobi against block Jacobi over penalized clusters, DESIGN.md §3) as ε and h
//! fall, and the true residual f32 reaches.

use crate::backend::{step, StageTimes};
use crate::cpu::CpuFluid;
use crate::gpu::pcg::{DeviceCsr, Pcg};
use crate::gpu::twins::BlockTables;
use crate::gpu::{Gpu, Kernels};
use crate::scene::Scene;
use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::Path;

#[derive(Debug, Serialize)]
pub struct SolverRow {
    pub epsilon: f64,
    pub h_over_r: f64,
    pub unknowns: usize,
    pub blocks: usize,
    pub largest_block: usize,
    pub preconditioner: String,
    pub iterations: usize,
    /// f64 refinement steps (0: plain f32 PCG).
    pub refinements: usize,
    pub true_relative_residual: f64,
    pub converged: bool,
}

/// ‖b − A x‖ / ‖b‖ in f64 with the f64 matrix.
fn residual_f64(rp: &[usize], ci: &[usize], v: &[f64], rows: &[usize], x: &[f64], b: &[f64]) -> (Vec<f64>, f64) {
    let r: Vec<f64> = rows.iter().enumerate().map(|(i, &row)| b[i] - (rp[row]..rp[row + 1]).filter(|&k| ci[k] < x.len()).map(|k| v[k] * x[ci[k]]).sum::<f64>()).collect();
    let rel = r.iter().map(|e| e * e).sum::<f64>().sqrt() / b.iter().map(|e| e * e).sum::<f64>().sqrt();
    (r, rel)
}

/// One GPU step of a fixed-obstacle channel against the CPU reference.
#[derive(Debug, Serialize)]
pub struct UzawaRow {
    pub epsilon: f64,
    pub cells: [usize; 2],
    pub unknowns: usize,
    pub outer_iterations: usize,
    pub inner_iterations: usize,
    /// f32 correction solves of the iterative refinement.
    pub refinements: usize,
    pub gpu_relative_residual: f64,
    pub u_rel_l2_vs_cpu: f64,
    pub p_rel_l2_vs_cpu: f64,
    /// Why the step stopped, when it did (the other fields are then NaN or 0).
    pub failure: Option<String>,
}

/// The Cahouet–Chabard pressure Laplacian of one mesh: device PCG to `tolerance` with one
/// smoothed-aggregation V-cycle (one and two l1-Jacobi sweeps a side) and with Jacobi.
#[derive(Debug, Serialize)]
pub struct LaplacianRow {
    pub mesh: String,
    pub rows: usize,
    pub levels: usize,
    pub coarsest_rows: usize,
    pub operator_complexity: f64,
    pub vcycle_iterations: usize,
    pub vcycle_relative_residual: f64,
    pub vcycle2_iterations: usize,
    pub vcycle2_relative_residual: f64,
    pub jacobi_iterations: usize,
    pub jacobi_relative_residual: f64,
}

#[derive(Debug, Serialize)]
pub struct SolverReport {
    pub device: String,
    pub scene: String,
    pub tolerance: f64,
    pub rows: Vec<SolverRow>,
    pub uzawa_scene: String,
    pub uzawa: Vec<UzawaRow>,
    pub particle_uzawa_scene: String,
    pub particle_uzawa: Vec<UzawaRow>,
    pub laplacian_tolerance: f64,
    pub laplacian: Vec<LaplacianRow>,
}

/// PCG on the first step's pressure Laplacian of `scene` (named `mesh`), random right-hand
/// side, with the V-cycle and with Jacobi.
fn laplacian_row(gpu: &Gpu, k: &Kernels, scene: &Scene, mesh: String, tol: f64) -> Result<LaplacianRow> {
    use crate::gpu::aggregation::Hierarchy;
    use crate::gpu::multigrid::DeviceHierarchy;
    let mut f = CpuFluid::new(scene.problem.clone())?;
    f.cover_particles();
    let ops = f.step_operators(1)?;
    let l = ops.pressure_laplacian.as_ref().context("a transient step has the Cahouet–Chabard Laplacian")?;
    let n = l.n_rows();
    let hierarchy = Hierarchy::new(&l.row_ptr, &l.col_idx, &l.values).context("the pressure Laplacian does not coarsen")?;
    let (levels, coarsest_rows, operator_complexity) = (hierarchy.depth(), hierarchy.rows(hierarchy.depth() - 1), hierarchy.operator_complexity());
    let a = DeviceCsr::upload(gpu, &l.row_ptr, &l.col_idx, &l.values)?;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let b: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let with_sweeps = |sweeps: usize| -> Result<crate::gpu::pcg::PcgReport> {
        let mg = DeviceHierarchy::new(gpu, hierarchy.clone(), sweeps)?;
        crate::gpu::ops::run(gpu, k, &[&mg.setup(gpu, k, &a)]);
        let with_mg = Pcg::with_multigrid(gpu, k, &a, gpu.upload("d", &l.inverse_diagonal())?, &mg)?;
        Ok(with_mg.solve(gpu, k, &b, &vec![0.0; n], tol, 5_000, 2)?.1)
    };
    let (v, v2) = (with_sweeps(1)?, with_sweeps(2)?);
    let (_, j) = Pcg::new(gpu, k, &a, &l.inverse_diagonal())?.solve(gpu, k, &b, &vec![0.0; n], tol, 20_000, 10)?;
    Ok(LaplacianRow {
        mesh,
        rows: n,
        levels,
        coarsest_rows,
        operator_complexity,
        vcycle_iterations: v.iterations,
        vcycle_relative_residual: v.true_relative_residual,
        vcycle2_iterations: v2.iterations,
        vcycle2_relative_residual: v2.true_relative_residual,
        jacobi_iterations: j.iterations,
        jacobi_relative_residual: j.true_relative_residual,
    })
}

/// The tests' channel past a penalized cylinder (0.6 m × 0.2 m, R = 0.05 m) at nx × ny cells.
pub fn obstacle_scene(nx: usize, ny: usize, epsilon: f64) -> Result<Scene> {
    channel_text(nx, ny, epsilon, "[[obstacles]]\ncenter = [0.2, 0.1]\nradius = 0.05\n")
}

/// The same channel without the cylinder: what the outer iteration costs with nothing penalized.
pub fn open_channel_scene(nx: usize, ny: usize) -> Result<Scene> {
    channel_text(nx, ny, 1e-4, "")
}

fn channel_text(nx: usize, ny: usize, epsilon: f64, obstacles: &str) -> Result<Scene> {
    let text = format!(
        "[mesh]\nkind = \"channel\"\nlength = 0.6\nheight = 0.2\nnx = {nx}\nny = {ny}\n[fluid]\ndensity = 1.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 1.5\nramp_time = 0.05\n{obstacles}[penalty]\nepsilon = {epsilon:e}\n[time]\nmode = \"transient\"\ndt = 0.01\nsteps = 1\n"
    );
    Ok(Scene::from_str(&text, Path::new("bench-uzawa.toml"))?)
}

/// The tests' 20 heavy disks (R = 0.011 m) settling in a 0.3 m × 0.12 m channel, first step.
pub fn settling_scene(nx: usize, ny: usize, epsilon: f64) -> Result<Scene> {
    let text = format!(
        "[mesh]\nkind = \"channel\"\nlength = 0.3\nheight = 0.12\nnx = {nx}\nny = {ny}\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\ngravity = [0.0, -9.81]\n[inlet]\nu_max = 0.01\n[[particle_sets]]\ncount = 20\nradius = 0.011\ndensity = 2500.0\nregion = [0.02, 0.0, 0.28, 0.12]\nseed = 5\nmin_gap = 0.002\n[penalty]\nepsilon = {epsilon:e}\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 1\n"
    );
    Ok(Scene::from_str(&text, Path::new("bench-uzawa-particles.toml"))?)
}

/// One GPU step of `scene` against the CPU reference, or why it stopped.
fn uzawa_row(scene: &Scene, epsilon: f64, cells: [usize; 2]) -> Result<UzawaRow> {
    let g = Gpu::open(crate::gpu::AdapterChoice::Any)?;
    let unknowns = CpuFluid::new(scene.problem.clone())?.n_dofs();
    Ok(match crate::compare::compare(scene, 1, g) {
        Ok(r) => {
            let s = &r.steps[0];
            UzawaRow {
                epsilon,
                cells,
                unknowns,
                outer_iterations: s.gpu_outer_iterations,
                inner_iterations: s.gpu_inner_iterations,
                refinements: s.gpu_refinements,
                gpu_relative_residual: s.gpu_relative_residual,
                u_rel_l2_vs_cpu: s.u_rel_l2,
                p_rel_l2_vs_cpu: s.p_rel_l2,
                failure: None,
            }
        }
        Err(e) => UzawaRow {
            epsilon,
            cells,
            unknowns,
            outer_iterations: 0,
            inner_iterations: 0,
            refinements: 0,
            gpu_relative_residual: f64::NAN,
            u_rel_l2_vs_cpu: f64::NAN,
            p_rel_l2_vs_cpu: f64::NAN,
            failure: Some(format!("{e:#}")),
        },
    })
}

/// A quarter of the pipe-100 scene: 0.35 m × 0.24 m, 25 disks of R = 0.015 m, one step.
fn scene(cells_per_r: f64, epsilon: f64) -> Result<Scene> {
    let h = 0.015 / cells_per_r;
    let (nx, ny) = ((0.35 / h).round() as usize, (0.24 / h).round() as usize);
    let text = format!(
        "[mesh]\nkind = \"channel\"\nlength = 0.35\nheight = 0.24\nnx = {nx}\nny = {ny}\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.04\n[[particle_sets]]\ncount = 25\nradius = 0.015\ndensity = 2250.0\nregion = [0.0, 0.0, 0.35, 0.24]\nseed = 2024\nmin_gap = 0.006\n[penalty]\nepsilon = {epsilon:e}\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 1\n"
    );
    Ok(Scene::from_str(&text, Path::new("bench-solver.toml"))?)
}

pub fn bench_solver(gpu: &Gpu, small: bool) -> Result<SolverReport> {
    let k = Kernels::new(gpu)?;
    let tol = 1e-6;
    let (epsilons, resolutions): (&[f64], &[f64]) = if small { (&[1e-2], &[2.0]) } else { (&[1e-2, 1e-4, 1e-6, 1e-8], &[2.0, 3.0]) };
    let mut rows = Vec::new();
    for &cells in resolutions {
        for &eps in epsilons {
            let mut f = CpuFluid::new(scene(cells, eps)?.problem)?;
            step(&mut f, &mut StageTimes::default())?;
            let (a, blocks) = f.velocity_operator();
            let n = a.n_rows();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let b: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let dev = DeviceCsr::upload(gpu, &a.row_ptr, &a.col_idx, &a.values)?;
            let tables = BlockTables::groups(&blocks, gpu.max_binding_bytes());
            let row = |name: &str, iterations, refinements, rel: f64| SolverRow {
                epsilon: eps,
                h_over_r: 1.0 / cells,
                unknowns: n,
                blocks: blocks.len(),
                largest_block: blocks.iter().map(|b| b.dofs.len()).max().unwrap_or(0),
                preconditioner: name.into(),
                iterations,
                refinements,
                true_relative_residual: rel,
                converged: rel <= tol,
            };
            for (name, t) in [("jacobi", &[][..]), ("block-jacobi", &tables[..])] {
                let pcg = Pcg::with_blocks(gpu, &k, &dev, &a.inverse_diagonal(), t)?;
                let (_, r) = pcg.solve(gpu, &k, &b, &vec![0.0; n], tol, 20_000, 10)?;
                rows.push(row(name, r.iterations, 0, r.true_relative_residual));
            }
            // Iterative refinement: residual in f64 on the host (a read-back per refinement
            // step, never inside the f32 PCG), correction by block-Jacobi PCG in f32.
            let (pattern, values, _) = f.step_system();
            let vrows: Vec<usize> = (0..n).collect();
            let b64: Vec<f64> = b.iter().map(|v| *v as f64).collect();
            let pcg = Pcg::with_blocks(gpu, &k, &dev, &a.inverse_diagonal(), &tables)?;
            let mut x = vec![0.0f64; n];
            let (mut total, mut steps) = (0, 0);
            let (mut r, mut rel) = residual_f64(&pattern.row_ptr, &pattern.col_idx, values, &vrows, &x, &b64);
            while rel > tol && steps < 10 {
                let scale = r.iter().map(|e| e.abs()).fold(0.0, f64::max).max(1e-300);
                let r32: Vec<f32> = r.iter().map(|e| (e / scale) as f32).collect();
                let (d, rep) = pcg.solve(gpu, &k, &r32, &vec![0.0; n], 1e-3, 20_000, 10)?;
                total += rep.iterations;
                steps += 1;
                x.iter_mut().zip(&d).for_each(|(xi, di)| *xi += scale * *di as f64);
                let next = residual_f64(&pattern.row_ptr, &pattern.col_idx, values, &vrows, &x, &b64);
                if !(next.1 < rel) {
                    break;
                }
                (r, rel) = next;
            }
            rows.push(row("block-jacobi+f64 refinement", total, steps, rel));
        }
    }
    let mut uzawa = Vec::new();
    let meshes: &[[usize; 2]] = if small { &[[24, 8]] } else { &[[24, 8], [48, 16]] };
    for &cells in meshes {
        for &eps in epsilons {
            uzawa.push(uzawa_row(&obstacle_scene(cells[0], cells[1], eps)?, eps, cells)?);
        }
    }
    let mut particle_uzawa = Vec::new();
    let (meshes, particle_epsilons): (&[[usize; 2]], &[f64]) = if small { (&[[25, 10]], &[1e-2]) } else { (&[[25, 10], [50, 20]], &[1e-2, 1e-4]) };
    for &cells in meshes {
        for &eps in particle_epsilons {
            particle_uzawa.push(uzawa_row(&settling_scene(cells[0], cells[1], eps)?, eps, cells)?);
        }
    }
    let laplacian_tolerance = 1e-4;
    let mut laplacian = Vec::new();
    for &cells in if small { &[2.0][..] } else { &[2.0, 3.0, 6.0][..] } {
        laplacian.push(laplacian_row(gpu, &k, &scene(cells, 1e-4)?, format!("25-disk channel, h = R/{cells}"), laplacian_tolerance)?);
    }
    let dfg = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("cases/dfg-2d2.toml"))?;
    for level in if small { &["L1"][..] } else { &["L1", "L2", "L3"][..] } {
        let text = dfg.replace("meshes/dfg-L2.msh", &format!("meshes/dfg-{level}.msh"));
        let scene = Scene::from_str(&text, &Path::new(env!("CARGO_MANIFEST_DIR")).join("cases/dfg-2d2.toml"))?;
        laplacian.push(laplacian_row(gpu, &k, &scene, format!("DFG cylinder, Gmsh {level}"), laplacian_tolerance)?);
    }
    Ok(SolverReport {
        laplacian_tolerance,
        laplacian,
        device: gpu.adapter.name.clone(),
        scene: "0.35 m x 0.24 m channel, 25 disks of R = 0.015 m, one step; random right-hand side".into(),
        tolerance: tol,
        rows,
        uzawa_scene: "0.6 m x 0.2 m channel past a penalized cylinder (R = 0.05 m), first step (BDF1, dt = 0.01 s)".into(),
        uzawa,
        particle_uzawa_scene: "0.3 m x 0.12 m channel, 20 settling disks of R = 0.011 m (h = 1.1 R and 0.55 R), first step (BDF1, dt = 0.005 s)".into(),
        particle_uzawa,
    })
}
