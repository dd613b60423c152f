//! The smoothed-aggregation V-cycle that preconditions the device's Cahouet–Chabard pressure
//! Laplacian. Convergence, on the host through the kernels' CPU twins (no GPU): PCG iterations
//! on the Laplacian of a particle-laden channel must stay flat as h falls, where Jacobi-PCG's
//! grow like 1/h. Then each multigrid kernel, the whole cycle and the device PCG against the
//! twins on the software adapter.

mod common;

use common::gpu_or_skip;
use pipeflow::cpu::Csr32;
use pipeflow::gpu::aggregation::Hierarchy;
use pipeflow::gpu::kernels::Dispatch;
use pipeflow::gpu::multigrid::DeviceHierarchy;
use pipeflow::gpu::multigrid_twins::{self as twins, HostCycle};
use pipeflow::gpu::ops::run;
use pipeflow::gpu::pcg::{DeviceCsr, Dims, Pcg};
use pipeflow::gpu::{twins as blas_twins, Kernels};
use pipeflow::scene::Scene;
use pipeflow::validate::multigrid::channel_laplacian;
use pipeflow::validate::run_case;
use std::path::Path;

fn laplacian(scale: usize) -> Csr32 {
    channel_laplacian(scale).unwrap()
}

/// `pipeflow validate laplacian-multigrid`: PCG iterations at h = 0.01 / (1, 2, 4, 8) flat with
/// the V-cycle (measured, two sweeps: 7 / 9 / 9 / 9, slope −0.11), growing like 1/h with
/// Jacobi (145 / 281 / 523 / 1,045, slope −0.94).
#[test]
fn v_cycle_iterations_stay_flat_as_h_falls() {
    let r = run_case("laplacian-multigrid").unwrap();
    r.notes.iter().for_each(|n| eprintln!("{n}"));
    assert!(r.passed, "{:?}", r.quantities.iter().filter(|q| !q.passed).collect::<Vec<_>>());
    let value = |name: &str| r.quantities.iter().find(|q| q.name == name).unwrap_or_else(|| panic!("{name} is reported")).value;
    let jacobi_slope = value("Jacobi PCG iterations: slope of log(iterations) against log(h)");
    assert!(jacobi_slope < -0.7, "Jacobi-PCG should grow like 1/h: slope {jacobi_slope:.2}");
    let (vcycle, jacobi) = (value("V-cycle PCG iterations at the finest h"), value("Jacobi PCG iterations at the finest h"));
    assert!(4.0 * vcycle < jacobi, "the V-cycle saves little at the finest h: {vcycle} against {jacobi}");
}

fn rel_diff(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>().sqrt();
    num / b.iter().map(|y| (*y as f64).powi(2)).sum::<f64>().sqrt().max(1e-30)
}

fn pseudo_random(n: usize, seed: usize) -> Vec<f32> {
    (0..n).map(|i| (((i + seed) * 7919) % 211) as f32 / 105.0 - 1.0).collect()
}

/// The step's setup (coarse values, l1 diagonals, coarsest inverse) and one V-cycle on the
/// device against HostCycle; then jacobi_sweep and spmv_add alone against their twins.
#[test]
fn device_cycle_matches_its_twins() {
    let Some(gpu) = gpu_or_skip() else { return };
    let k = Kernels::new(&gpu).unwrap();
    let l = laplacian(2);
    let hierarchy = Hierarchy::new(&l.row_ptr, &l.col_idx, &l.values).unwrap();
    assert!(hierarchy.depth() >= 3, "{} levels", hierarchy.depth());
    let host = HostCycle::new(&hierarchy, &l.values, 1);
    let mg = DeviceHierarchy::new(&gpu, hierarchy.clone(), 1).unwrap();
    let fine = DeviceCsr::upload(&gpu, &l.row_ptr, &l.col_idx, &l.values).unwrap();
    run(&gpu, &k, &[&mg.setup(&gpu, &k, &fine)]);
    for lev in 0..hierarchy.depth() {
        if lev > 0 {
            let got: Vec<f32> = gpu.read(mg.coarse_values(lev), host.values[lev].len()).unwrap();
            let d = rel_diff(&got, &host.values[lev]);
            assert!(d < 1e-6, "coarse values (galerkin_product twice), level {lev}: {d:.2e}");
        }
        let got: Vec<f32> = gpu.read(mg.l1_diagonal(lev), host.dinv[lev].len()).unwrap();
        assert!(rel_diff(&got, &host.dinv[lev]) < 1e-6, "l1_inverse, level {lev}");
    }
    let got: Vec<f32> = gpu.read(mg.coarsest_inverse(), host.coarsest_inverse.len()).unwrap();
    let d = rel_diff(&got, &host.coarsest_inverse);
    assert!(d < 1e-4, "coarse_invert: {d:.2e}");
    let n = l.row_ptr.len() - 1;
    let r = pseudo_random(n, 3);
    let (rb, z) = (gpu.upload("r", &r).unwrap(), gpu.zeros("z", 4 * n as u64).unwrap());
    // One and two sweeps a side: the smoother's iterates alternate between two buffers.
    for sweeps in [1, 2] {
        let mg = DeviceHierarchy::new(&gpu, hierarchy.clone(), sweeps).unwrap();
        run(&gpu, &k, &[&mg.setup(&gpu, &k, &fine), &mg.cycle(&gpu, &k, &fine, &rb, &z)]);
        let got: Vec<f32> = gpu.read(&z, n).unwrap();
        let d = rel_diff(&got, &HostCycle::new(&hierarchy, &l.values, sweeps).apply(&r));
        assert!(d < 1e-4, "V-cycle with {sweeps} sweeps: device against twin {d:.2e}");
    }
    let (x, b) = (pseudo_random(n, 5), pseudo_random(n, 7));
    let (xb, bb, db, y) = (gpu.upload("x", &x).unwrap(), gpu.upload("b", &b).unwrap(), gpu.upload("d", &host.dinv[0]).unwrap(), gpu.upload("y", &r).unwrap());
    let dims = gpu.uniform("dims", &Dims { n: n as u32, pad: [0; 3] });
    let bind = k.bind(&gpu, "jacobi_sweep", &[(0, &dims), (1, &fine.row_ptr), (2, &fine.col_idx), (3, &fine.values), (4, &xb), (5, &y), (6, &bb), (7, &db)]);
    run(&gpu, &k, &[&[Dispatch { entry: "jacobi_sweep", bind, groups: k.groups(n as u32, 256) }]]);
    let d = rel_diff(&gpu.read::<f32>(&y, n).unwrap(), &twins::jacobi_sweep(&l.row_ptr, &l.col_idx, &l.values, &x, &b, &host.dinv[0]));
    assert!(d < 1e-6, "jacobi_sweep: {d:.2e}");
    let bind = k.bind(&gpu, "spmv_add", &[(0, &dims), (1, &fine.row_ptr), (2, &fine.col_idx), (3, &fine.values), (4, &xb), (5, &y)]);
    let before: Vec<f32> = gpu.read(&y, n).unwrap();
    run(&gpu, &k, &[&[Dispatch { entry: "spmv_add", bind, groups: k.groups(n as u32, 256) }]]);
    let mut want = before;
    blas_twins::spmv_add(&l.row_ptr, &l.col_idx, &l.values, &x, &mut want);
    assert!(rel_diff(&gpu.read::<f32>(&y, n).unwrap(), &want) < 1e-6, "spmv_add");
}

/// The device PCG with the V-cycle reaches 1e-5 in the twin's count; Jacobi-PCG either takes
/// several times as many or stalls first (measured: it stalls near 7e-3 after 225 in f32).
#[test]
fn device_multigrid_pcg_solves_the_pressure_laplacian() {
    let Some(gpu) = gpu_or_skip() else { return };
    let k = Kernels::new(&gpu).unwrap();
    let l = laplacian(4);
    let n = l.row_ptr.len() - 1;
    let hierarchy = Hierarchy::new(&l.row_ptr, &l.col_idx, &l.values).unwrap();
    let mg = DeviceHierarchy::new(&gpu, hierarchy, 1).unwrap();
    let a = DeviceCsr::upload(&gpu, &l.row_ptr, &l.col_idx, &l.values).unwrap();
    run(&gpu, &k, &[&mg.setup(&gpu, &k, &a)]);
    let b = pseudo_random(n, 11);
    let with_mg = Pcg::with_multigrid(&gpu, &k, &a, gpu.upload("d", &l.inverse_diagonal()).unwrap(), &mg).unwrap();
    let (x, report) = with_mg.solve(&gpu, &k, &b, &vec![0.0; n], 1e-5, 2_000, 5).unwrap();
    let jacobi = Pcg::new(&gpu, &k, &a, &l.inverse_diagonal()).unwrap();
    let (_, plain) = jacobi.solve(&gpu, &k, &b, &vec![0.0; n], 1e-5, 5_000, 25).unwrap();
    eprintln!(
        "device PCG on the {n}-row pressure Laplacian: V-cycle {} iterations to {:.2e}, Jacobi {} to {:.2e}",
        report.iterations, report.true_relative_residual, plain.iterations, plain.true_relative_residual
    );
    assert!(report.converged, "{report:?}");
    let r = blas_twins::residual(&l.row_ptr, &l.col_idx, &l.values, &x, &b);
    let rel = (r.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / b.iter().map(|v| (*v as f64).powi(2)).sum::<f64>()).sqrt();
    assert!(rel < 2e-5, "the returned x leaves {rel:.2e}");
    assert!(report.iterations <= 25, "V-cycle {} iterations", report.iterations);
    assert!(!plain.converged || plain.iterations > 3 * report.iterations, "V-cycle {} against Jacobi {}", report.iterations, plain.iterations);
}

/// Two GPU steps of the 20-disk settling scene with the V-cycle and with the Jacobi-PCG
/// Laplacian: the same refined answer, no Laplacian PCG iteration and fewer read-backs with
/// the V-cycle (measured with the Schur blocks: 38 Uzawa, 45 V-cycles and 119 read-backs
/// against 38 Uzawa, 2,160 Laplacian PCG iterations and 217 read-backs).
#[test]
fn a_particle_step_with_the_v_cycle_reaches_the_pcg_answer() {
    use pipeflow::backend::{step, StageTimes, Stages};
    use pipeflow::gpu::fluid::GpuFluid;
    let scene = Scene::from_str(common::SETTLING_20, Path::new("settling.toml")).unwrap();
    let steps = |multigrid: bool| {
        let gpu = gpu_or_skip()?;
        let mut g = GpuFluid::new(scene.problem.clone(), gpu).unwrap();
        g.settings.laplacian_multigrid = multigrid;
        let (mut uzawa, mut cycles, mut pcg) = (0, 0, 0);
        for _ in 0..2 {
            let info = step(&mut g, &mut StageTimes::default()).unwrap();
            assert!(info.relative_residual <= 1e-9, "{}", g.solver_description());
            (uzawa, cycles, pcg) = (uzawa + g.last.outer_iterations, cycles + g.last.laplacian_cycles, pcg + g.last.laplacian_iterations);
        }
        eprintln!("multigrid {multigrid}: {uzawa} Uzawa, {cycles} V-cycles, {pcg} Laplacian PCG iterations, {} read-backs; {}", g.read_backs(), g.solver_description());
        Some((g.fields().unwrap(), uzawa, cycles, pcg, g.read_backs()))
    };
    let Some((u_mg, uzawa_mg, cycles_mg, pcg_mg, reads_mg)) = steps(true) else { return };
    let (u_pcg, _, cycles_pcg, pcg_pcg, reads_pcg) = steps(false).unwrap();
    assert!(cycles_mg >= uzawa_mg && pcg_mg == 0, "the V-cycle preconditions every Uzawa iteration");
    assert!(cycles_pcg == 0 && pcg_pcg > 0);
    assert!(reads_mg < reads_pcg, "{reads_mg} read-backs against {reads_pcg}");
    let d = (u_mg.0.iter().zip(&u_pcg.0).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / u_pcg.0.iter().map(|b| b * b).sum::<f64>()).sqrt();
    assert!(d < 1e-6, "u differs by {d:.2e}");
}
