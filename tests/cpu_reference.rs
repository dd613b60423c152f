//! Integration tests of the CPU reference backend: factorization reuse, forces on the shipped
//! DFG meshes (coarse level), the cut-element indicator, and the `run` driver's outputs.

use pipeflow::backend::{step, StageTimes};
use pipeflow::cpu::CpuFluid;
use pipeflow::fem::{Cover, Disk};
use pipeflow::mesh::channel;
use pipeflow::run::{run_scene, RunOptions};
use pipeflow::scene::Scene;
use std::path::Path;

fn case(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("cases").join(name)
}

/// A shipped DFG scene on the coarsest shipped mesh.
fn coarse(scene: &str) -> Scene {
    Scene::load(&case(scene)).unwrap().with_mesh_file("meshes/dfg-L1.msh").unwrap()
}

#[test]
fn fixed_geometry_factorizes_once_per_bdf_order() {
    let p = coarse("dfg-2d2.toml").problem;
    let mut f = CpuFluid::new(p).unwrap();
    let mut times = StageTimes::default();
    for _ in 0..5 {
        let info = step(&mut f, &mut times).unwrap();
        assert!(info.relative_residual < 1e-10, "residual {}", info.relative_residual);
    }
    // BDF1 on the first step, BDF2 after: two matrices, five solves.
    assert_eq!(f.factorizations(), 2);
    assert_eq!(f.solves(), 5);
}

#[test]
fn dfg_2d1_coarse_forces_are_close_to_the_reference() {
    let mut f = CpuFluid::new(coarse("dfg-2d1.toml").problem).unwrap();
    let r = f.solve_steady_newton(1e-10, 30).unwrap();
    assert!(r.iterations <= 10, "Newton took {} iterations", r.iterations);
    let c = f.force_coefficients()[0];
    let dp = f.pressure_drop().unwrap();
    println!("L1: c_D {} c_L {} dp {}", c[0], c[1], dp);
    assert!((c[0] / 5.57953523384 - 1.0).abs() < 2e-3, "c_D {}", c[0]);
    assert!((c[1] / 0.010618948146 - 1.0).abs() < 3e-2, "c_L {}", c[1]);
    assert!((dp / 0.11752016697 - 1.0).abs() < 3e-3, "dp {dp}");
}

#[test]
fn cut_quadrature_gives_each_disk_its_exact_area() {
    let mesh = channel(1.0, 0.5, 40, 20);
    let h = 1.0 / 40.0;
    // R = 4h: eight disks at irregular offsets to the mesh lines, not touching each other.
    let disks: Vec<Disk> = (0..8).map(|k| Disk { center: [0.13 + 0.245 * (k % 4) as f64 + 0.0037 * k as f64, 0.125 + 0.25 * (k / 4) as f64 - 0.0051 * k as f64], radius: 4.0 * h }).collect();
    let cover = Cover::new(&mesh, &pipeflow::mesh::PointLocator::new(&mesh), &disks, 3);
    for (d, a) in disks.iter().zip(cover.body_areas(disks.len())) {
        let exact = std::f64::consts::PI * d.radius * d.radius;
        assert!((a / exact - 1.0).abs() < 1e-12, "area {a} vs {exact}");
    }
    assert!(cover.cut_elements > 0);
}

#[test]
fn run_writes_fields_index_and_forces() {
    let scene = coarse("dfg-2d2.toml");
    let out = std::env::temp_dir().join(format!("pipeflow-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let s = run_scene(&scene, &RunOptions { out: Some(out.clone()), steps: Some(3), overwrite: false, progress: false, ..Default::default() }).unwrap();
    assert_eq!(s.steps, 3);
    // One time per step, each within the run's wall time; the spread skips the setup steps.
    assert!(s.step_wall_s.len() == 3 && s.step_wall_s.iter().all(|&t| t > 0.0) && s.step_wall_s.iter().sum::<f64>() <= s.wall_s, "{:?} in {} s", s.step_wall_s, s.wall_s);
    let [median, least, most] = s.step_time_spread(1).unwrap();
    assert!(least <= median && median <= most && most == s.step_wall_s[1].max(s.step_wall_s[2]) && s.step_time_spread(3).is_none());
    let pvd = std::fs::read_to_string(out.join("dfg-2d2.pvd")).unwrap();
    assert_eq!(pvd.matches("<DataSet").count(), 2, "{pvd}");
    let csv = std::fs::read_to_string(out.join("dfg-2d2_forces.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4);
    assert!(csv.starts_with("step,t,c_D[0],c_L[0],dp"));
    let steps: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(steps, ["1", "2", "3"], "{csv}");
    let vtu = std::fs::read_to_string(out.join("dfg-2d2_000003.vtu")).unwrap();
    assert!(vtu.contains("Name=\"u\"") && vtu.contains("Name=\"p\"") && vtu.contains("eta_indicator"));
    // A second run into the same folder needs --overwrite.
    let again = run_scene(&scene, &RunOptions { out: Some(out.clone()), steps: Some(1), overwrite: false, progress: false, ..Default::default() });
    assert!(again.unwrap_err().to_string().contains("--overwrite"));
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn steady_marching_from_rest_reaches_poiseuille() {
    let text = r#"
[mesh]
kind = "channel"
length = 1.0
height = 0.25
nx = 12
ny = 4
[fluid]
density = 1.0
viscosity = 0.05
[inlet]
u_max = 0.5
[time]
mode = "steady"
steady_method = "march"
dt = 0.05
steady_tol = 1e-11
[output]
kinds = ["vtu"]
folder = "unused"
"#;
    let scene = Scene::from_str(text, Path::new("march.toml")).unwrap();
    let out = std::env::temp_dir().join(format!("pipeflow-march-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let s = run_scene(&scene, &RunOptions { out: Some(out.clone()), steps: None, overwrite: false, progress: false, ..Default::default() }).unwrap();
    std::fs::remove_dir_all(&out).unwrap();
    // Converged by the tolerance, long before the step cap, with one matrix per BDF order.
    assert!(s.steps > 10 && s.steps < 2000, "{} steps", s.steps);
    assert_eq!(s.numeric_factorizations, 2);
    assert!(s.last_relative_residual < 1e-12);

    // The same marching by hand: the state it stops at is the exact profile.
    let mut f = CpuFluid::new(scene.problem.clone()).unwrap();
    let mut times = StageTimes::default();
    while {
        step(&mut f, &mut times).unwrap();
        f.relative_change() >= 1e-11
    } {}
    let nn = f.space.n_velocity_nodes();
    let err = f.space.nodes.iter().enumerate().map(|(a, x)| (f.x[a] - 32.0 * x[1] * (0.25 - x[1])).abs().max(f.x[nn + a].abs())).fold(0.0, f64::max);
    assert!(err < 1e-9, "max velocity error {err}");
}

#[test]
fn a_cpu_reference_that_cannot_fit_in_memory_stops_before_its_setup() {
    let problem = coarse("dfg-2d2.toml").problem;
    let e = CpuFluid::build(problem.clone(), &pipeflow::cpu::CPU_REFERENCE, Some(1_000)).err().expect("1 kB cannot hold the setup").to_string();
    assert!(e.contains("the CPU reference's setup (before its factorization) for ") && e.contains(" unknowns needs about") && e.contains("0.000 GB available") && e.contains("--backend gpu"), "{e}");
    CpuFluid::build(problem, &pipeflow::cpu::CPU_REFERENCE, None).expect("no limit known: built");
}
