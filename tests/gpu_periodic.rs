//! x-periodic channels on the device: the broad phase across the ends against its twin and a
//! brute-force pair search, and GPU steps of a periodic channel whose disk crosses the ends
//! against the CPU reference.

mod common;

use common::gpu_or_skip;
use pipeflow::backend::{step, StageTimes, Stages};
use pipeflow::cpu::CpuFluid;
use pipeflow::gpu::contact::{cslot, shape_of, ContactLayout, DeviceContact, DeviceProjection, FIRST_WALL_KEY};
use pipeflow::gpu::contact_twins::{self as twin, ConstraintInputs};
use pipeflow::gpu::fluid::GpuFluid;
use pipeflow::gpu::Kernels;
use pipeflow::particles::contact::Method;
use pipeflow::scene::Scene;
use pipeflow::validate::contact::dense_configuration;
use std::collections::BTreeSet;
use std::path::Path;

#[test]
fn the_broad_phase_finds_the_pairs_across_the_periodic_ends_once() {
    let Some(gpu) = gpu_or_skip() else { return };
    let k = Kernels::new(&gpu).unwrap();
    // A hexagonal packing that tiles x ∈ [0, 24) periodically: the pairs across the ends are
    // as close as those inside.
    let (nx, ny) = (24, 6);
    let (mut ps, v_hat) = dense_configuration(nx, ny, 3);
    ps.iter_mut().for_each(|p| p.x[0] += 0.25);
    let period = nx as f64;
    let (dt, safety) = (0.1, 0.1);
    // A fixed obstacle near x = L, met by the first column through the ends.
    let obstacle = ([period - 0.2, 1.732], 0.3);
    let layout = ContactLayout::new(([0.0, -1.0], [period, ny as f64]), &[], &[obstacle], &ps, dt, safety, Some(period));
    assert!((layout.prm.cell * layout.prm.grid_nx as f32 - period as f32).abs() < 1e-4, "the columns tile the period");
    let mut dc = DeviceContact::new(&gpu, &k, layout.clone(), DeviceProjection { method: Method::Uzawa, tolerance: 1e-6, max_iter: 0, check_every: 1 }).unwrap();
    let shape = shape_of(&ps);
    let v32: Vec<[f32; 2]> = v_hat.iter().map(|v| [v[0] as f32, v[1] as f32]).collect();
    dc.upload(&gpu, &shape, &v32);
    let report = dc.project(&gpu, &k).unwrap();
    let b = &dc.buffers;
    let n = ps.len();
    let grid = twin::Grid { cell_of: gpu.read(&b.cell_of, n).unwrap(), cell_start: gpu.read(&b.cell_start, layout.n_cells() + 1).unwrap(), sorted: gpu.read(&b.sorted, n).unwrap() };
    let vmax = gpu.read::<f32>(&b.scalars, cslot::COUNT).unwrap()[cslot::VMAX];
    let want = twin::constraints(&ConstraintInputs { prm: &b.prm, shape: &shape, grid: &grid, solids: &layout.solids, wall_cells: &layout.wall_cells, vmax, prev: None });
    let total = *want.owned_start.last().unwrap() as usize;
    assert_eq!(report.constraints, total);
    let pairs: Vec<[u32; 2]> = gpu.read(&b.pairs, total).unwrap();
    assert_eq!(pairs, want.pairs, "constraints_fill against its twin");
    let geometry: Vec<[f32; 4]> = gpu.read(&b.geometry, total).unwrap();
    for (g, w) in geometry.iter().zip(&want.geometry) {
        assert!((0..3).all(|c| (g[c] - w[c]).abs() <= 1e-6), "geometry {g:?} vs twin {w:?}");
    }
    // Every pair whose shortest periodic gap is below the margin, each once.
    let margin = 2.0 * dt * vmax as f64 + safety * ps.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
    let mut brute = BTreeSet::new();
    for i in 0..n {
        for j in i + 1..n {
            let dx = ps[j].x[0] - ps[i].x[0];
            let dx = dx - period * (dx / period).round();
            if dx.hypot(ps[j].x[1] - ps[i].x[1]) - ps[i].radius - ps[j].radius < margin {
                brute.insert((i as u32, j as u32));
            }
        }
    }
    let found: Vec<(u32, u32)> = pairs.iter().filter(|c| c[1] < FIRST_WALL_KEY).map(|c| (c[0], c[1])).collect();
    assert_eq!(found.len(), brute.len(), "no pair twice");
    assert_eq!(found.into_iter().collect::<BTreeSet<_>>(), brute);
    let across = brute.iter().filter(|&&(i, j)| (ps[j as usize].x[0] - ps[i as usize].x[0]).abs() > 0.5 * period).count();
    assert!(across >= 2 * ny - 1, "pairs across the ends: {across}");
    let through = pairs.iter().filter(|c| c[1] >= FIRST_WALL_KEY && ps[c[0] as usize].x[0] < 1.0).count();
    assert!(through >= 1, "the obstacle near x = L is met from x ≈ 0");
}

#[test]
fn gpu_steps_of_a_periodic_channel_track_the_cpu_reference() {
    let Some(gpu) = gpu_or_skip() else { return };
    let problem = || Scene::from_str(common::PERIODIC_2, Path::new("periodic.toml")).unwrap().problem;
    let mut cpu = CpuFluid::new(problem()).unwrap();
    // Poiseuille flow of the drive, U_max = 0.08 H² / (8 μ) = 0.025 m/s.
    cpu.set_velocity(|x| [0.08 / (2.0 * 1e-3) * x[1] * (0.05 - x[1]), 0.0]);
    let mut g = GpuFluid::new(problem(), gpu).unwrap();
    g.restore(cpu.snapshot()).unwrap();
    let (mut tc, mut tg) = (StageTimes::default(), StageTimes::default());
    let (mut worst_pos, mut worst_u): (f64, f64) = (0.0, 0.0);
    for n in 1..=4 {
        step(&mut cpu, &mut tc).unwrap();
        step(&mut g, &mut tg).unwrap();
        g.sync_host().unwrap();
        let (u_cpu, _) = cpu.fields().unwrap();
        let (u_gpu, _) = g.fields().unwrap();
        let num: f64 = u_gpu.iter().zip(&u_cpu).map(|(a, b)| (a - b).powi(2)).sum();
        worst_u = pipeflow::compare::nan_max(worst_u, (num / u_cpu.iter().map(|b| b * b).sum::<f64>()).sqrt());
        assert_eq!(g.host().particles.len(), cpu.particles.len(), "step {n}: the particles present");
        for (a, b) in g.host().particles.iter().zip(&cpu.particles) {
            let dx = a.x[0] - b.x[0];
            worst_pos = pipeflow::compare::nan_max(worst_pos, (dx - 0.1 * (dx / 0.1).round()).hypot(a.x[1] - b.x[1]) / 0.0045);
        }
        assert!(g.last.true_relative_residual <= 1e-9, "step {n}: {:?}", g.last);
    }
    let wrapped = cpu.particles[0].x[0];
    eprintln!("4 periodic steps: u within {worst_u:.2e}, positions within {worst_pos:.2e} R; disk 0 at x = {wrapped:.5}");
    assert!(wrapped < 0.01, "disk 0 crossed x = L and wrapped: x = {wrapped}");
    assert!(g.host().particles[0].x[0] < 0.01, "and on the device");
    assert!(worst_u <= 1e-5, "u differs by {worst_u:.2e}");
    assert!(worst_pos <= 1e-4, "positions differ by {worst_pos:.2e} R");
}
