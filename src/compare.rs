//! `pipeflow compare`: the CPU reference and the GPU backend side by side on one scene, step by
//! step, with the relative differences of u and p and each backend's time per stage.

use crate::backend::{step, StageTimes, Stages};
use crate::cpu::CpuFluid;
use crate::gpu::fluid::GpuFluid;
use crate::gpu::Gpu;
use crate::problem::TimeMode;
use crate::scene::Scene;
use anyhow::{Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;

#[derive(Debug, Serialize)]
pub struct CompareStep {
    pub step: usize,
    pub t: f64,
    pub u_rel_l2: f64,
    pub u_rel_max: f64,
    pub p_rel_l2: f64,
    pub p_rel_max: f64,
    /// Largest particle position difference over R (0 without particles).
    pub pos_max_over_r: f64,
    pub gpu_outer_iterations: usize,
    pub gpu_inner_iterations: usize,
    /// PCG iterations of the Cahouet–Chabard preconditioner's Laplacian solves.
    pub gpu_laplacian_iterations: usize,
    /// V-cycles applied to that Laplacian instead (its multigrid preconditioner).
    pub gpu_laplacian_cycles: usize,
    /// Read-backs from the device during the step (convergence checks, the cover's totals,
    /// the device's tables, the particles where the host covers them; each waits for the
    /// queue to drain).
    pub gpu_read_backs: u64,
    /// f32 correction solves of the GPU's iterative refinement, and where its f64 residual ran
    /// ("device" with SHADER_F64, else "host").
    pub gpu_refinements: usize,
    pub gpu_refinement_place: &'static str,
    /// Seconds of the step's refinement work (f64 residuals, norms, updates) and of its f32
    /// correction solves.
    pub gpu_refinement_seconds: f64,
    pub gpu_correction_seconds: f64,
    pub gpu_relative_residual: f64,
    /// Where the inner PCG's block inverses were computed ("device" with SHADER_F64, else
    /// "host"), and how many blocks the device left to their diagonal (a pivot not positive:
    /// velocity blocks to point Jacobi, Schur blocks to 1/ŝ).
    pub gpu_blocks_place: &'static str,
    pub gpu_block_fallbacks: u32,
    /// Covered elements whose particle terms the device assembled (penalized.wgsl) in this
    /// step; 0 where the host assembled the whole matrix.
    pub gpu_assembled_elements: usize,
    /// Where those elements were covered: "device" (cover.wgsl, from the device's positions)
    /// or "host" (the host's cover, exported); "" where the host assembled.
    pub gpu_cover_place: &'static str,
    /// Host seconds of this step on the preconditioners' tables (the particles read back and
    /// covered where the host covers them, the export, the blocks listed and uploaded; 0
    /// where the tables were kept).
    pub gpu_host_table_seconds: f64,
}

#[derive(Debug, Serialize)]
pub struct CompareReport {
    pub scene: String,
    pub gpu_adapter: String,
    pub steps: Vec<CompareStep>,
    pub stage_seconds: BTreeMap<String, BTreeMap<String, f64>>,
}

/// The larger of `m` and `v`, and NaN from the first NaN on (`f64::max` drops NaN: a NaN
/// from the device would read as agreement).
pub fn nan_max(m: f64, v: f64) -> f64 {
    if m.is_nan() || v.is_nan() {
        f64::NAN
    } else {
        m.max(v)
    }
}

/// (‖a − b‖₂ / ‖b‖₂, max|a − b| / max|b|); both NaN where either holds NaN, infinite where
/// their lengths differ.
pub fn relative_differences(a: &[f64], b: &[f64]) -> (f64, f64) {
    if a.len() != b.len() {
        return (f64::INFINITY, f64::INFINITY);
    }
    let d2: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    let n2: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    let dm = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, nan_max);
    let nm = b.iter().map(|y| y.abs()).fold(0.0, nan_max);
    (d2 / n2.max(1e-300), dm / nm.max(1e-300))
}

/// Largest |x_a − x_b| / R over the particles both hold (matched by id); a particle only one
/// of them still holds counts as infinitely far, a NaN position as NaN.
pub fn position_difference(a: &[crate::particles::Particle], b: &[crate::particles::Particle]) -> f64 {
    let by_id: std::collections::HashMap<usize, &crate::particles::Particle> = a.iter().map(|q| (q.id, q)).collect();
    let mut worst: f64 = if a.len() == b.len() { 0.0 } else { f64::INFINITY };
    for p in b {
        match by_id.get(&p.id) {
            Some(q) => worst = nan_max(worst, (q.x[0] - p.x[0]).hypot(q.x[1] - p.x[1]) / p.radius),
            None => worst = nan_max(worst, f64::INFINITY),
        }
    }
    worst
}

pub fn compare(scene: &Scene, steps: usize, gpu: Gpu) -> Result<CompareReport> {
    compare_with(scene, steps, gpu, Default::default())
}

pub fn compare_with(scene: &Scene, steps: usize, gpu: Gpu, settings: crate::gpu::fluid::GpuSolverSettings) -> Result<CompareReport> {
    let mut problem = scene.problem.clone();
    if let TimeMode::Transient { .. } = problem.mode {
        problem.mode = TimeMode::Transient { steps };
    }
    let mut cpu = CpuFluid::new(problem.clone()).with_context(|| scene.path.display().to_string())?;
    let mut dev = GpuFluid::new(problem, gpu)?;
    dev.settings = settings;
    let (mut cpu_times, mut gpu_times) = (StageTimes::default(), StageTimes::default());
    let mut out = Vec::new();
    // A steady scene is one solve on each: Newton on the CPU, Picard–Anderson on the GPU.
    let steady = match cpu.problem.mode {
        TimeMode::SteadyNewton { tol, max_iter } => Some((tol, max_iter)),
        _ => None,
    };
    let rounds = if steady.is_some() { 1 } else { steps };
    for _ in 0..rounds {
        let (read_backs_before, host_tables_before) = (dev.read_backs(), dev.host_table_seconds);
        match steady {
            Some((tol, max_iter)) => {
                cpu_times.time("solve", || cpu.solve_steady_newton(tol, max_iter))?;
                gpu_times.time("solve", || dev.solve_steady(tol, max_iter))?;
            }
            None => {
                step(&mut cpu, &mut cpu_times)?;
                step(&mut dev, &mut gpu_times)?;
            }
        }
        let read_backs = dev.read_backs() - read_backs_before;
        let ((uc, pc), (ug, pg)) = (cpu.fields()?, dev.fields()?);
        let (u_rel_l2, u_rel_max) = relative_differences(&ug, &uc);
        let (p_rel_l2, p_rel_max) = relative_differences(&pg, &pc);
        let pos_max_over_r = if cpu.particles.is_empty() {
            0.0
        } else {
            dev.sync_host()?;
            position_difference(&dev.host().particles, &cpu.particles)
        };
        out.push(CompareStep {
            step: cpu.step,
            t: cpu.t,
            u_rel_l2,
            u_rel_max,
            p_rel_l2,
            p_rel_max,
            pos_max_over_r,
            gpu_outer_iterations: dev.last.outer_iterations,
            gpu_inner_iterations: dev.last.inner_iterations,
            gpu_laplacian_iterations: dev.last.laplacian_iterations,
            gpu_laplacian_cycles: dev.last.laplacian_cycles,
            gpu_read_backs: read_backs,
            gpu_refinements: dev.last.refinements,
            gpu_refinement_place: if dev.last.on_device { "device" } else { "host" },
            gpu_refinement_seconds: dev.last.refinement_seconds,
            gpu_correction_seconds: dev.last.correction_seconds,
            gpu_relative_residual: dev.last.true_relative_residual,
            gpu_blocks_place: if dev.host().device_blocks { "device" } else { "host" },
            gpu_block_fallbacks: dev.last_block_failures,
            gpu_assembled_elements: dev.last_penalized_elements,
            gpu_cover_place: match (dev.last_penalized_elements, dev.last_cover_on_device) {
                (0, _) => "",
                (_, true) => "device",
                (_, false) => "host",
            },
            gpu_host_table_seconds: dev.host_table_seconds - host_tables_before,
        });
    }
    let stage_seconds = BTreeMap::from([("cpu".to_string(), cpu_times.0), ("gpu".to_string(), gpu_times.0)]);
    Ok(CompareReport { scene: scene.path.display().to_string(), gpu_adapter: dev.adapter_name().to_string(), steps: out, stage_seconds })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differences_keep_nan_and_mismatched_lengths() {
        let (l2, max) = relative_differences(&[1.0, f64::NAN, 3.0], &[1.0, 2.0, 3.0]);
        assert!(l2.is_nan() && max.is_nan());
        assert_eq!(relative_differences(&[1.0], &[1.0, 2.0]), (f64::INFINITY, f64::INFINITY));
        assert_eq!(relative_differences(&[1.0, 2.5], &[1.0, 2.0]).1, 0.25);
        let disk = |id: usize, x: f64| crate::particles::Particle { id, x: [x, 0.0], theta: 0.0, v: [0.0; 2], omega: 0.0, radius: 0.5, density: 1.0 };
        assert!((position_difference(&[disk(0, 0.0), disk(1, 1.1)], &[disk(1, 1.0), disk(0, 0.0)]) - 0.2).abs() < 1e-12);
        assert!(position_difference(&[disk(0, f64::NAN)], &[disk(0, 0.0)]).is_nan());
        assert_eq!(position_difference(&[disk(0, 0.0)], &[disk(1, 0.0)]), f64::INFINITY);
    }
}
