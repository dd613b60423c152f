//! The particle stages on the device: rigid extraction, correction and move against their CPU
//! twins, and whole GPU steps of a 20-particle settling scene against the CPU reference.

mod common;

use common::{gpu_or_skip, SETTLING_20};
use pipeflow::backend::{step, StageTimes, Stages};
use pipeflow::cpu::CpuFluid;
use pipeflow::gpu::bodies::{DeviceBodies, RigidParts};
use pipeflow::gpu::bodies_twins as twin;
use pipeflow::gpu::contact::{shape_of, DeviceProjection};
use pipeflow::gpu::contact_twins;
use pipeflow::gpu::fluid::GpuFluid;
use pipeflow::gpu::locate::MeshTables;
use pipeflow::gpu::Kernels;
use pipeflow::particles::contact::Method;
use pipeflow::scene::Scene;
use std::path::Path;

fn problem() -> pipeflow::problem::Problem {
    Scene::from_str(SETTLING_20, Path::new("settling-20.toml")).unwrap().problem
}

fn rel_l2(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den).sqrt()
}

#[test]
fn rigid_extraction_correction_and_move_match_their_twins() {
    let Some(gpu) = gpu_or_skip() else { return };
    let k = Kernels::new(&gpu).unwrap();
    let mut f = CpuFluid::new(problem()).unwrap();
    step(&mut f, &mut StageTimes::default()).unwrap();
    f.cover_particles();
    let n = f.particles.len();
    let nv = f.space.n_velocity_nodes();
    let u: Vec<f32> = f.x[..2 * nv].iter().map(|v| *v as f32).collect();
    let u_buf = gpu.upload("u", &u).unwrap();
    let tables = MeshTables::new(&f.space, f.locator());
    let mesh = tables.upload(&gpu).unwrap();
    let mut b = DeviceBodies::new(&gpu, &k, &f, DeviceProjection { method: Method::Nesterov, tolerance: 1e-6 * 0.011, max_iter: 20_000, check_every: 20 }).unwrap();
    b.bind_fluid(&gpu, &k, &u_buf);
    let slots: Vec<usize> = (0..n).collect();
    let parts = RigidParts::from_host(&f, &slots, n);
    assert!(parts.elem.len() > 5 * n, "{} rigid parts", parts.elem.len());
    b.set_parts(&gpu, &k, &parts, &u_buf, &mesh.tri_nodes).unwrap();
    let shape = shape_of(&f.particles);

    b.rigid(&gpu, &k);
    let want = twin::rigid_extract(&b.params, &parts, &tables.tri_nodes, &u);
    let v_hat: Vec<[f32; 2]> = gpu.read(&b.contact.buffers.v_hat, n).unwrap();
    let omega: Vec<f32> = gpu.read(&b.omega, n).unwrap();
    let scale = v_hat.iter().fold(0.0f32, |m, v| m.max(v[0].abs()).max(v[1].abs()));
    for i in 0..n {
        let (wv, wo) = want[i].unwrap();
        assert!((0..2).all(|c| (v_hat[i][c] - wv[c]).abs() <= 1e-5 * scale), "rigid_extract V̂ {i}: {:?} vs {wv:?}", v_hat[i]);
        assert!((omega[i] - wo).abs() <= 1e-5 * wo.abs().max(scale / 0.011), "rigid_extract ω {i}: {} vs {wo}", omega[i]);
    }
    // The kernel's moments give the f64 reference's extraction over its quadrature points.
    f.rigid().unwrap();
    let (mut dv, mut domega) = (0.0f64, 0.0f64);
    for (i, p) in f.particles.iter().enumerate() {
        dv = dv.max((0..2).map(|c| (v_hat[i][c] as f64 - p.v[c]).abs()).fold(0.0, f64::max) / scale as f64);
        domega = domega.max((omega[i] as f64 - p.omega).abs() / (scale as f64 / 0.011));
    }
    eprintln!("rigid_extract ({} parts) vs the f64 reference: V̂ within {dv:.1e} of max |V̂|, ω within {domega:.1e} of max |V̂| / R", parts.elem.len());
    assert!(dv <= 1e-5 && domega <= 1e-5, "V̂ {dv:.1e}, ω {domega:.1e}");

    let report = b.project(&gpu, &k).unwrap();
    assert!(report.converged, "{report:?}");
    let d = b.read(&gpu).unwrap();
    let grid = contact_twins::Grid {
        cell_of: gpu.read(&b.contact.buffers.cell_of, n).unwrap(),
        cell_start: gpu.read(&b.contact.buffers.cell_start, b.contact.layout.n_cells() + 1).unwrap(),
        sorted: gpu.read(&b.contact.buffers.sorted, n).unwrap(),
    };
    b.correct(&gpu, &k);
    let mut u_twin = u.clone();
    let nodes: Vec<[f32; 2]> = f.space.nodes.iter().map(|p| [p[0] as f32, p[1] as f32]).collect();
    twin::correct_velocity(&b.params, &shape, &grid, &d.v, &d.omega, &nodes, &mut u_twin);
    let u_gpu: Vec<f32> = gpu.read(&u_buf, 2 * nv).unwrap();
    let changed = u_twin.iter().zip(&u).filter(|(a, b)| a != b).count();
    assert!(changed > 10 * n, "the correction sets the nodes inside the particles ({changed})");
    let worst = u_gpu.iter().zip(&u_twin).fold(0.0f32, |m, (a, b)| common::nan_max32(m, (a - b).abs()));
    assert!(worst <= 1e-6 * scale.max(1e-3), "correct_velocity differs by {worst:.2e}");

    b.advance(&gpu, &k, 1);
    let (mut s_twin, mut th, mut rm) = (shape.clone(), d.theta.clone(), d.removed.clone());
    twin::move_bodies(&b.params, &mut s_twin, &d.v, &d.omega, &mut th, &mut rm);
    let moved = b.read(&gpu).unwrap();
    assert_eq!(moved.shape, s_twin, "move_bodies positions");
    assert_eq!(moved.theta, th, "move_bodies angles");

    // The tables' shapes are the initial ones until marked again.
    let drift = b.drift(&gpu, &k).unwrap();
    let want = f32::from_bits(twin::table_drift(&b.params, &moved.shape, &shape, 0)) as f64;
    assert!(want > 0.0, "the disks moved");
    assert_eq!(drift, want, "table_drift");
    b.mark_tables(&gpu);
    assert_eq!(b.drift(&gpu, &k).unwrap(), 0.0, "table_drift after mark_tables");
    let mut gone = moved.shape.clone();
    gone[3][2] = 0.0;
    gpu.queue.write_buffer(&b.contact.buffers.shape, 0, bytemuck::cast_slice(&gone));
    assert_eq!(twin::table_drift(&b.params, &gone, &moved.shape, 0), f32::INFINITY.to_bits());
    assert_eq!(b.drift(&gpu, &k).unwrap(), f64::INFINITY, "a removal counts as an infinite move");
}

#[test]
fn a_gpu_step_of_twenty_particles_matches_the_cpu_reference() {
    let Some(gpu) = gpu_or_skip() else { return };
    let mut cpu = CpuFluid::new(problem()).unwrap();
    let mut g = GpuFluid::new(problem(), gpu).unwrap();
    let (mut tc, mut tg) = (StageTimes::default(), StageTimes::default());
    step(&mut cpu, &mut tc).unwrap();
    step(&mut g, &mut tg).unwrap();
    let (u_cpu, _) = cpu.fields().unwrap();
    let (u_gpu, _) = g.fields().unwrap();
    let d = rel_l2(&u_gpu, &u_cpu);
    eprintln!("one step: |u_gpu − u_cpu| / |u_cpu| = {d:.3e}; uzawa {:?}; gpu stages {:?}; cpu stages {:?}", g.last, tg.0, tc.0);
    // Iterative refinement: f64 residual of the whole saddle point; f32 corrections.
    assert!(g.last.refinements >= 1 && g.last.true_relative_residual <= 1e-9, "{:?}", g.last);
    assert!(d <= 1e-5, "u differs by {d:.3e}");
}

#[test]
fn fifty_steps_of_device_contact_and_move_track_the_cpu_reference() {
    // Dry settling: V̂ = V + Δt g each step, projected and moved, on both backends; the
    // twenty disks fall about their own height and pile on the floor.
    let Some(gpu) = gpu_or_skip() else { return };
    let k = Kernels::new(&gpu).unwrap();
    let f = CpuFluid::new(problem()).unwrap();
    let (dt, g) = (f.problem.dt, -9.81 * 0.4);
    let settings = f.problem.contact;
    let r_min = f.particles.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
    let mut b = DeviceBodies::new(&gpu, &k, &f, DeviceProjection { method: Method::Nesterov, tolerance: settings.tolerance * r_min, max_iter: settings.max_iter, check_every: 20 }).unwrap();
    let u = gpu.zeros("u", 8 * f.space.n_velocity_nodes() as u64).unwrap();
    b.bind_fluid(&gpu, &k, &u);
    let (walls, fixed) = f.contact_geometry();
    let mut cpu = f.particles.clone();
    let masses: Vec<f64> = cpu.iter().map(|p| p.mass()).collect();
    let mut active = 0;
    for step in 1..=50 {
        for p in cpu.iter_mut() {
            p.v[1] += dt * g;
        }
        let v_max = cpu.iter().map(|p| p.v[0].hypot(p.v[1])).fold(0.0, f64::max);
        let cs = pipeflow::particles::contact::constraints(&cpu, &walls, &fixed, 2.0 * dt * v_max + settings.safety * r_min);
        let mut v: Vec<[f64; 2]> = cpu.iter().map(|p| p.v).collect();
        let mut lam = vec![0.0; cs.len()];
        let r = pipeflow::particles::contact::project(&cs, &masses, dt, &mut v, &mut lam, 1e-9 * r_min, 1_000_000, Method::Nesterov);
        assert!(r.converged);
        for (p, vi) in cpu.iter_mut().zip(v) {
            p.v = vi;
            p.x = [p.x[0] + dt * p.v[0], p.x[1] + dt * p.v[1]];
        }
        let d = b.read(&gpu).unwrap();
        let v_hat: Vec<[f32; 2]> = d.v.iter().map(|v| [v[0], v[1] + (dt * g) as f32]).collect();
        gpu.queue.write_buffer(&b.contact.buffers.v_hat, 0, bytemuck::cast_slice(&v_hat));
        let report = b.project(&gpu, &k).unwrap();
        assert!(report.converged, "step {step}: {report:?}");
        active = active.max(report.active);
        b.advance(&gpu, &k, step);
    }
    assert!(active >= 10, "the pile must load its contacts ({active} active at most)");
    let d = b.read(&gpu).unwrap();
    let mut worst: f64 = 0.0;
    for (i, p) in cpu.iter().enumerate() {
        worst = pipeflow::compare::nan_max(worst, (d.shape[i][0] as f64 - p.x[0]).hypot(d.shape[i][1] as f64 - p.x[1]) / p.radius);
    }
    assert!(cpu.iter().map(|p| p.x[1]).fold(f64::INFINITY, f64::min) < 0.0125, "the lowest disk reached the floor");
    assert!(worst <= 1e-3, "positions differ by {worst:.2e} R after 50 steps");
    let mut overlap: f64 = 0.0;
    for i in 0..d.shape.len() {
        overlap = pipeflow::compare::nan_max(overlap, d.shape[i][2] as f64 - d.shape[i][1] as f64);
        for j in i + 1..d.shape.len() {
            let (a, c) = (d.shape[i], d.shape[j]);
            let gap = ((a[0] - c[0]) as f64).hypot((a[1] - c[1]) as f64) - (a[2] + c[2]) as f64;
            overlap = pipeflow::compare::nan_max(overlap, -gap);
        }
    }
    eprintln!("50 dry steps: positions within {worst:.2e} R of the CPU, largest overlap {:.2e} R, {active} active contacts at most", overlap / r_min);
    assert!(overlap <= 1e-5 * r_min, "overlap {:.2e} R", overlap / r_min);
}

#[test]
fn fifty_fluid_coupled_gpu_steps_track_the_cpu_reference() {
    let Some(gpu) = gpu_or_skip() else { return };
    // The mean cut form jumps when an element turns from cut to fully covered (moving the disks
    // by 1e-6 R changes u by 1.6 % at such a step on the CPU alone), so f32 positions cannot
    // follow f64 ones through it; the pointwise form is continuous in the positions.
    let text = SETTLING_20.replace("epsilon = 1.0e-2", "epsilon = 1.0e-2\ncut_form = \"pointwise\"");
    let problem = Scene::from_str(&text, Path::new("settling-20-pointwise.toml")).unwrap().problem;
    let r = problem.particles.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
    let mut cpu = CpuFluid::new(problem.clone()).unwrap();
    let mut g = GpuFluid::new(problem, gpu).unwrap();
    let (mut tc, mut tg) = (StageTimes::default(), StageTimes::default());
    let (mut worst_residual, mut outer) = (0.0f64, 0);
    for _ in 0..50 {
        step(&mut cpu, &mut tc).unwrap();
        step(&mut g, &mut tg).unwrap();
        worst_residual = pipeflow::compare::nan_max(worst_residual, g.last.true_relative_residual);
        outer += g.last.outer_iterations;
    }
    g.sync_host().unwrap();
    let dev = &g.host().particles;
    assert_eq!(dev.len(), cpu.particles.len(), "no disk left the channel");
    let pos = pipeflow::compare::position_difference(&cpu.particles, dev);
    let (u_cpu, _) = cpu.fields().unwrap();
    let (u_gpu, _) = g.fields().unwrap();
    let du = rel_l2(&u_gpu, &u_cpu);
    let fell = cpu.particles.iter().zip(&pipeflow::scene::Scene::from_str(&text, Path::new("s.toml")).unwrap().problem.particles).map(|(p, q)| q.x[1] - p.x[1]).fold(0.0, f64::max);
    let mut overlap = f64::NEG_INFINITY;
    for (i, a) in dev.iter().enumerate() {
        overlap = overlap.max(a.radius - a.x[1]).max(a.x[1] + a.radius - 0.12);
        for b in &dev[i + 1..] {
            overlap = overlap.max(a.radius + b.radius - (a.x[0] - b.x[0]).hypot(a.x[1] - b.x[1]));
        }
    }
    eprintln!(
        "50 coupled steps: positions within {pos:.2e} R, u within {du:.2e}, largest residual {worst_residual:.2e}, {outer} Uzawa iterations, deepest fall {:.2e} R, smallest gap {:.2e} R",
        fell / r,
        -overlap / r
    );
    assert!(fell > 0.1 * r, "the disks settle ({:.2e} R)", fell / r);
    assert!(worst_residual <= 1e-8, "every GPU step converged ({worst_residual:.2e})");
    assert!(pos <= 1e-3, "positions differ by {pos:.2e} R after 50 steps");
    assert!(overlap < 0.0, "no disk overlaps another or a wall ({:.2e} R)", overlap / r);
    assert!(du <= 1e-3, "u differs by {du:.2e} after 50 steps");
}

#[test]
fn kept_tables_change_only_the_preconditioner() {
    let Some(gpu) = gpu_or_skip() else { return };
    // The host's tables (clusters, Cahouet–Chabard, Schur vertices) kept while the disks move
    // less than a quarter element: the device's own cover sets the operators every step.
    let text = SETTLING_20.replace("epsilon = 1.0e-2", "epsilon = 1.0e-2\ncut_form = \"pointwise\"").replace("tolerance = 1.0e-6", "tolerance = 1.0e-6\n[solver]\ngpu_table_drift = 0.25");
    let problem = Scene::from_str(&text, Path::new("settling-20-kept.toml")).unwrap().problem;
    assert_eq!(problem.gpu_table_drift, 0.25);
    let mut cpu = CpuFluid::new(problem.clone()).unwrap();
    let mut g = GpuFluid::new(problem, gpu).unwrap();
    let (mut tc, mut tg) = (StageTimes::default(), StageTimes::default());
    let mut worst_residual = 0.0f64;
    // Bytes of device buffers each step made, at the steps that made the tables and the others.
    let (mut table_steps, mut kept_steps) = (Vec::new(), Vec::new());
    for _ in 0..12 {
        step(&mut cpu, &mut tc).unwrap();
        let (exports, made, host_seconds) = (g.table_exports, g.made_buffer_bytes(), g.host_table_seconds);
        step(&mut g, &mut tg).unwrap();
        let made = g.made_buffer_bytes() - made;
        // The host's time on the tables is counted at the steps that make them, only.
        let made_tables = g.table_exports > exports;
        assert_eq!(g.host_table_seconds > host_seconds, made_tables, "host table seconds {host_seconds} -> {}", g.host_table_seconds);
        match made_tables {
            true => table_steps.push(made),
            false => kept_steps.push(made),
        }
        worst_residual = pipeflow::compare::nan_max(worst_residual, g.last.true_relative_residual);
    }
    g.sync_host().unwrap();
    let pos = pipeflow::compare::position_difference(&cpu.particles, &g.host().particles);
    let du = rel_l2(&g.fields().unwrap().0, &cpu.fields().unwrap().0);
    eprintln!("12 coupled steps, tables made at {} of {} steps: positions within {pos:.2e} R, u within {du:.2e}, largest residual {worst_residual:.2e}; buffers made per step {table_steps:?} bytes with the tables, {kept_steps:?} without; {}", g.table_exports, g.particle_steps, g.solver_description());
    assert_eq!(g.particle_steps, 12);
    assert!(g.table_exports >= 2 && g.table_exports < 12, "the tables are kept at some steps and made again at others ({} of 12)", g.table_exports);
    // A kept step reuses the tables' blocks on the device (their inverses, bands and indices),
    // the bulk of a step's new buffers.
    let (fewest_with, most_without) = (table_steps.iter().min().unwrap(), kept_steps.iter().max().unwrap());
    assert!(2 * most_without < *fewest_with, "a kept step made {most_without} bytes of buffers, a table step at least {fewest_with}");
    assert!(worst_residual <= 1e-8, "every GPU step converged ({worst_residual:.2e})");
    // Measured on lavapipe: 6.4e-6 R and 7.3e-6.
    assert!(pos <= 1e-4, "positions differ by {pos:.2e} R");
    assert!(du <= 1e-4, "u differs by {du:.2e}");
    // The outputs read the host's cover: the particles' own again, not the tables' grown one.
    cpu.cover_particles();
    assert_eq!(g.host().cover.covered_elements(), cpu.cover.covered_elements(), "the host's cover after the read-back");
}
