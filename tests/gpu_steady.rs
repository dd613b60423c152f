//! Steady solves on the device: the convection load against its twin and the CPU's own Newton
//! load, and the Picard–Anderson solution against the CPU's Newton solution.

mod common;

use common::gpu_or_skip;
use pipeflow::compare::relative_differences;
use pipeflow::cpu::CpuFluid;
use pipeflow::gpu::convection::ConvectionTables;
use pipeflow::gpu::convection_twins::convection_load;
use pipeflow::gpu::fluid::GpuFluid;
use pipeflow::gpu::ops::run;
use pipeflow::gpu::Kernels;
use pipeflow::problem::TimeMode;
use pipeflow::scene::Scene;
use std::path::Path;

/// The DFG 2D-1 channel (Re = 20) past a penalized cylinder on a coarse structured mesh.
fn dfg(nx: usize, ny: usize) -> Scene {
    let text = format!(
        r#"
[mesh]
kind = "channel"
length = 2.2
height = 0.41
nx = {nx}
ny = {ny}
[fluid]
density = 1.0
viscosity = 1.0e-3
[inlet]
u_max = 0.3
[[obstacles]]
center = [0.2, 0.2]
radius = 0.05
[forces]
reference_velocity = 0.2
reference_length = 0.1
[time]
mode = "steady"
steady_method = "newton"
steady_tol = 1.0e-10
"#
    );
    Scene::from_str(&text, Path::new("dfg-coarse.toml")).unwrap()
}

#[test]
fn the_convection_load_matches_its_twin_and_the_cpu_newton_load() {
    let mut host = CpuFluid::new(dfg(22, 4).problem).unwrap();
    // A field with shear, rotation and strain everywhere, Dirichlet values included.
    host.set_velocity(|p| [0.3 + p[1] * (0.41 - p[1]) * 4.0 + 0.1 * (3.0 * p[0]).sin(), 0.05 * (5.0 * p[1]).cos() * p[0]]);
    let w64 = host.x[..2 * host.space.n_velocity_nodes()].to_vec();
    let w: Vec<f32> = w64.iter().map(|v| *v as f32).collect();
    let oracle = host.convection_load(&host.x.clone());
    let tables = ConvectionTables::new(&host, host.t);
    let twin = convection_load(&tables, &w);
    let dirichlet = host.dirichlet_rows(host.t);
    let scale = oracle.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(scale > 0.0);
    let mut worst: f64 = 0.0;
    for (i, (&t, &o)) in twin.iter().zip(&oracle).enumerate() {
        if dirichlet[i] {
            assert_eq!(t, 0.0, "row {i} is a Dirichlet row");
        } else {
            worst = worst.max((t as f64 - o).abs());
        }
    }
    assert!(worst <= 1e-5 * scale, "twin against the CPU's Newton load: {worst:.3e} of {scale:.3e}");
    assert!(dirichlet.iter().any(|d| *d) && dirichlet.iter().any(|d| !*d));

    let Some(gpu) = gpu_or_skip() else { return };
    let k = Kernels::new(&gpu).unwrap();
    let w_dev = gpu.upload("w", &w).unwrap();
    let load = gpu.zeros("load", 4 * w.len() as u64).unwrap();
    let d = tables.dispatch(&gpu, &k, &w_dev, &load).unwrap();
    run(&gpu, &k, &[std::slice::from_ref(&d)]);
    let kernel: Vec<f32> = gpu.read(&load, w.len()).unwrap();
    let worst = kernel.iter().zip(&twin).map(|(a, b)| (a - b).abs() as f64).fold(0.0, pipeflow::compare::nan_max);
    assert!(worst <= 1e-6 * scale, "kernel against twin: {worst:.3e} of {scale:.3e}");
}

#[test]
fn the_steady_gpu_solve_finds_the_cpu_newton_solution() {
    let Some(gpu) = gpu_or_skip() else { return };
    let scene = dfg(33, 6);
    let TimeMode::SteadyNewton { tol, max_iter } = scene.problem.mode else { panic!("steady scene") };
    let mut cpu = CpuFluid::new(scene.problem.clone()).unwrap();
    let newton = cpu.solve_steady_newton(tol, max_iter).unwrap();
    let mut dev = GpuFluid::new(scene.problem.clone(), gpu).unwrap();
    let report = dev.solve_steady(tol, max_iter).unwrap();
    let nv = 2 * cpu.space.n_velocity_nodes();
    let (u_l2, u_max) = relative_differences(&dev.host().x[..nv], &cpu.x[..nv]);
    let (p_l2, _) = relative_differences(&dev.host().x[nv..], &cpu.x[nv..]);
    let first = report.residuals[0];
    let last = report.solver.true_relative_residual;
    println!(
        "Newton {} iterations; Picard–Anderson {} iterations (residual {first:.2e} → {last:.2e}, {} Uzawa, {} PCG iterations); u {u_l2:.2e} (max {u_max:.2e}), p {p_l2:.2e}",
        newton.iterations, report.iterations, report.solver.outer_iterations, report.solver.inner_iterations
    );
    assert!(last <= 1e-6, "nonlinear residual {last:.3e}");
    assert!(u_l2 <= 1e-4 && p_l2 <= 1e-3, "u {u_l2:.3e}, p {p_l2:.3e} from the CPU's Newton solution");
    // The convection matters here: the Stokes solution is far from it.
    let mut stokes = CpuFluid::new(pipeflow::problem::Problem { inertia: false, ..scene.problem.clone() }).unwrap();
    stokes.solve_steady_newton(tol, max_iter).unwrap();
    let (stokes_l2, _) = relative_differences(&stokes.x[..nv], &cpu.x[..nv]);
    assert!(stokes_l2 > 1e2 * u_l2, "Stokes is {stokes_l2:.3e} from Navier–Stokes");
}
