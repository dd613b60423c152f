//! The GPU fluid step against the CPU reference on the software adapter: a channel past a
//! penalized cylinder and a closed box with a settling disk, BDF1 then BDF2 steps, u and p
//! compared after every step.

mod common;

use common::{gpu_or_skip, OBSTACLE};
use pipeflow::compare::{compare, compare_with};
use pipeflow::gpu::fluid::GpuSolverSettings;
use pipeflow::scene::Scene;
use std::path::Path;

fn print(s: &pipeflow::compare::CompareStep) {
    eprintln!(
        "step {} t {:.3}: u {:.2e} (max {:.2e}), p {:.2e} (max {:.2e}); Uzawa {} outer / {} inner, {} refinements ({}), residual {:.2e}",
        s.step, s.t, s.u_rel_l2, s.u_rel_max, s.p_rel_l2, s.p_rel_max, s.gpu_outer_iterations, s.gpu_inner_iterations, s.gpu_refinements, s.gpu_refinement_place, s.gpu_relative_residual
    );
}

/// With iterative refinement (f64 residuals, f32 corrections) the f32 GPU step reaches f64
/// quality: the residual of the whole saddle point below 1e-9 and u within 1e-6 of the CPU's
/// direct solve (plain f32 Uzawa-CG stopped near 1e-5), at each of 20 steps past the fixed
/// cylinder (the inflow ramps up over the first 5).
#[test]
fn gpu_steps_match_the_cpu_reference() {
    let Some(gpu) = gpu_or_skip() else { return };
    let on_device = gpu.has_f64();
    let scene = Scene::from_str(OBSTACLE, Path::new("obstacle.toml")).unwrap();
    let report = compare(&scene, 20, gpu).unwrap();
    report.steps.iter().for_each(print);
    assert_eq!(report.steps.len(), 20);
    for s in &report.steps {
        assert_eq!(s.gpu_refinement_place, if on_device { "device" } else { "host" });
        assert!(s.gpu_refinements >= 1 && s.gpu_relative_residual < 1e-9, "step {}: {s:?}", s.step);
        assert!(s.u_rel_l2 < 1e-6, "step {}: u differs by {:.2e} (relative L2)", s.step, s.u_rel_l2);
        assert!(s.p_rel_l2 < 1e-5, "step {}: p differs by {:.2e} (relative L2)", s.step, s.p_rel_l2);
    }
}

/// At ε = 1e-8 the f32 copy of the cylinder's system no longer holds its penalty: the GPU step
/// stops at its inner solve with the step, time, field and residual named (lavapipe: the first
/// Schur direction's right-hand side is not finite), never with a wrong answer.
#[test]
fn a_penalty_beyond_f32_stops_the_gpu_step_with_a_clear_message() {
    let Some(gpu) = gpu_or_skip() else { return };
    let scene = pipeflow::bench::solver::obstacle_scene(24, 8, 1e-8).unwrap();
    let err = format!("{:#}", compare(&scene, 1, gpu).expect_err("the f32 step at ε = 1e-8"));
    eprintln!("{err}");
    assert!(err.contains("step 1, t = ") && err.contains("stage solve, field velocity") && err.contains("true relative residual"), "{err}");
    assert!(["not finite", "diverged", "stalled"].iter().any(|how| err.contains(how)), "{err}");
}

/// Flow starting in the `poiseuille` validation case's channel (2 m × 0.5 m, 16 × 6 cells,
/// μ = 0.01, U = 1 m/s, Δt = 0.05 s, BDF1 then BDF2), nothing penalized (no blocks for the
/// preconditioner; the host export panicked on it): the GPU steps follow the CPU reference.
#[test]
fn gpu_steps_of_the_poiseuille_channel_match_the_cpu_reference() {
    let Some(gpu) = gpu_or_skip() else { return };
    let text = "[mesh]\nkind = \"channel\"\nlength = 2.0\nheight = 0.5\nnx = 16\nny = 6\n[fluid]\ndensity = 1.0\nviscosity = 0.01\n[inlet]\nu_max = 1.0\nramp_time = 0.0\n[time]\nmode = \"transient\"\ndt = 0.05\nsteps = 2\nscheme = \"bdf2\"\n";
    let scene = Scene::from_str(text, Path::new("poiseuille.toml")).unwrap();
    let report = compare(&scene, 2, gpu).unwrap();
    report.steps.iter().for_each(print);
    for s in &report.steps {
        assert!(s.gpu_relative_residual < 1e-9, "step {}: {s:?}", s.step);
        assert!(s.u_rel_l2 < 1e-6 && s.p_rel_l2 < 1e-5, "step {}: u {:.2e}, p {:.2e}", s.step, s.u_rel_l2, s.p_rel_l2);
    }
}

/// A closed box (walls all round, the pressure pinned at one vertex as on the CPU) with a
/// settling disk: BDF1 then BDF2 steps on the GPU follow the CPU reference.
#[test]
fn gpu_steps_in_a_closed_box_match_the_cpu_reference() {
    let Some(gpu) = gpu_or_skip() else { return };
    let text = "[mesh]\nkind = \"box\"\nlength = 4.0\nheight = 8.0\nnx = 16\nny = 32\n[fluid]\ndensity = 1.0\nviscosity = 0.008088\ngravity = [0.0, -10.0]\n[[particles]]\ncenter = [2.0, 6.0]\nradius = 0.5\ndensity = 1.5\n[penalty]\nepsilon = 1.0e-2\n[time]\nmode = \"transient\"\ndt = 0.04\nsteps = 3\nscheme = \"bdf2\"\n";
    let scene = Scene::from_str(text, Path::new("box.toml")).unwrap();
    assert!(scene.problem.pressure_is_pinned());
    let report = compare(&scene, 3, gpu).unwrap();
    report.steps.iter().for_each(print);
    for s in &report.steps {
        assert!(s.gpu_relative_residual < 1e-9, "step {}: {s:?}", s.step);
        assert!(s.u_rel_l2 < 1e-5 && s.p_rel_l2 < 1e-5, "step {}: u {:.2e}, p {:.2e}", s.step, s.u_rel_l2, s.p_rel_l2);
        assert!(s.pos_max_over_r < 1e-5, "step {}: positions differ by {:.2e} R", s.step, s.pos_max_over_r);
    }
}

/// The host fallback of the refinement (for adapters without SHADER_F64) reaches the same.
#[test]
fn gpu_step_refined_on_the_host_matches_the_cpu_reference() {
    let Some(gpu) = gpu_or_skip() else { return };
    let scene = Scene::from_str(OBSTACLE, Path::new("obstacle.toml")).unwrap();
    let settings = GpuSolverSettings { device_refinement: false, ..Default::default() };
    let report = compare_with(&scene, 1, gpu, settings).unwrap();
    let s = &report.steps[0];
    print(s);
    assert_eq!(s.gpu_refinement_place, "host");
    assert!(s.gpu_refinements >= 1 && s.gpu_relative_residual < 1e-9, "{s:?}");
    assert!(s.u_rel_l2 < 1e-6 && s.p_rel_l2 < 1e-5, "{s:?}");
}

/// `run` on the GPU: 2 steps straight, and 1 step + checkpoint + resume for the second, agree
/// within 1e-6 relative (the bound for the GPU backend).
#[test]
fn gpu_run_resumes_from_a_checkpoint() {
    use pipeflow::checkpoint::Checkpoint;
    use pipeflow::run::{run_scene_on, CheckpointPolicy, RunOptions};
    let Some(first_gpu) = gpu_or_skip() else { return };
    let dir = std::env::temp_dir().join(format!("pipeflow-gpu-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("obstacle.toml");
    std::fs::write(&path, OBSTACLE).unwrap();
    let scene = Scene::load(&path).unwrap();
    let opts = |out: &str, steps: usize, resume: Option<std::path::PathBuf>| RunOptions {
        out: Some(dir.join(out)),
        steps: Some(steps),
        checkpoints: CheckpointPolicy { every_steps: Some(1), every_seconds: None, keep: 4 },
        resume,
        ..Default::default()
    };
    let straight = run_scene_on(&scene, &opts("straight", 2, None), Some(first_gpu)).unwrap();
    assert!(straight.backend.starts_with("gpu"));
    // The GPU's buffers hold at least u, u^{n−1} and p in f32 and the f64 iterate.
    let (host, device) = (straight.host_peak_bytes.unwrap(), straight.device_peak_bytes.unwrap());
    assert!(device > 20 * straight.dofs as u64 && host > device / 4, "host {host} B, device {device} B for {} unknowns", straight.dofs);
    let first = run_scene_on(&scene, &opts("resumed", 1, None), gpu_or_skip()).unwrap();
    let ck = std::path::PathBuf::from(first.last_checkpoint.unwrap());
    let resumed = run_scene_on(&scene, &opts("resumed", 2, Some(ck)), gpu_or_skip()).unwrap();
    // A resumed run times only its own steps.
    assert_eq!((straight.step_wall_s.len(), resumed.step_wall_s.len()), (2, 1));
    let (a, b) = (Checkpoint::read(std::path::Path::new(&straight.last_checkpoint.unwrap())).unwrap(), Checkpoint::read(std::path::Path::new(&resumed.last_checkpoint.unwrap())).unwrap());
    assert_eq!((a.fluid.step, b.fluid.step), (2, 2));
    let (d, _) = pipeflow::compare::relative_differences(&b.fluid.x, &a.fluid.x);
    assert!(d <= 1e-6, "resumed GPU state differs by {d:.2e}");
    assert_eq!(a.identity.backend, "gpu");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// An adapter name that matches nothing: `--backend gpu` fails, listing what it found.
#[test]
fn backend_gpu_without_a_fitting_adapter_says_what_it_found() {
    let dir = std::env::temp_dir().join(format!("pipeflow-noadapter-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("obstacle.toml");
    std::fs::write(&path, OBSTACLE).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pipeflow"))
        .args(["run", path.to_str().unwrap(), "--backend", "gpu", "--out", dir.join("out").to_str().unwrap()])
        .env("WGPU_ADAPTER_NAME", "no-such-adapter-anywhere")
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{e}");
    assert!(e.contains("no adapter fits") && e.contains("no-such-adapter-anywhere") && e.contains("found") && e.contains("--backend cpu"), "{e}");
    assert!(!dir.join("out").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
