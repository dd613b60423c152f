//! The device contact projection: the broad-phase and contact kernels against their CPU twins
//! on the same input, the broad phase against the CPU reference's pairs, and the projection of
//! a dense random configuration against the f64 reference projection.

mod common;

use common::gpu_or_skip;
use pipeflow::gpu::contact::{cslot, shape_of, ContactLayout, DeviceContact, DeviceProjection};
use pipeflow::gpu::contact_twins::{self as twin, ConstraintInputs, Projection};
use pipeflow::gpu::{Gpu, Kernels};
use pipeflow::particles::broad_phase::candidate_pairs;
use pipeflow::particles::contact::{project, Method, WallSegment};
use pipeflow::particles::Particle;
use pipeflow::validate::contact::dense_configuration;
use std::collections::BTreeSet;

const DT: f64 = 0.1;
const SAFETY: f64 = 0.1;

/// A dense packing resting on a floor at y = −0.44 between side walls, with random V̂.
fn scene(nx: usize, ny: usize, seed: u64) -> (Vec<Particle>, Vec<[f64; 2]>, Vec<WallSegment>) {
    let (ps, v) = dense_configuration(nx, ny, seed);
    let (x0, x1, y0) = (-0.46, nx as f64 + 0.05, -0.445);
    let walls = vec![
        WallSegment { a: [x0, y0], b: [0.5 * (x0 + x1), y0] },
        WallSegment { a: [0.5 * (x0 + x1), y0], b: [x1, y0] },
        WallSegment { a: [x0, y0], b: [x0, ny as f64] },
        WallSegment { a: [x1, y0], b: [x1, ny as f64] },
    ];
    (ps, v, walls)
}

fn bounds(ps: &[Particle]) -> ([f64; 2], [f64; 2]) {
    let lo = [ps.iter().map(|p| p.x[0]).fold(f64::INFINITY, f64::min) - 1.0, -1.0];
    let hi = [ps.iter().map(|p| p.x[0]).fold(f64::NEG_INFINITY, f64::max) + 1.0, ps.iter().map(|p| p.x[1]).fold(f64::NEG_INFINITY, f64::max) + 1.0];
    (lo, hi)
}

fn device() -> Option<(Gpu, Kernels)> {
    let g = gpu_or_skip()?;
    let k = Kernels::new(&g).unwrap();
    Some((g, k))
}

fn settings(method: Method, tolerance: f64) -> DeviceProjection {
    DeviceProjection { method, tolerance, max_iter: 200_000, check_every: 50 }
}

fn f32v(v: &[[f64; 2]]) -> Vec<[f32; 2]> {
    v.iter().map(|a| [a[0] as f32, a[1] as f32]).collect()
}

fn rel_l2(a: &[[f32; 2]], b: &[[f64; 2]]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x[0] as f64 - y[0]).powi(2) + (x[1] as f64 - y[1]).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y[0] * y[0] + y[1] * y[1]).sum();
    (num / den).sqrt()
}

#[test]
fn broad_phase_and_adjacency_kernels_match_their_twins_and_the_cpu_pairs() {
    let Some((gpu, k)) = device() else { return };
    let (ps, v_hat, walls) = scene(24, 14, 7);
    let layout = ContactLayout::new(bounds(&ps), &walls, &[([12.0, 20.0], 1.0)], &ps, DT, SAFETY, None);
    let mut dc = DeviceContact::new(&gpu, &k, layout.clone(), settings(Method::Uzawa, 1e-6)).unwrap();
    let shape = shape_of(&ps);
    let v32 = f32v(&v_hat);
    dc.upload(&gpu, &shape, &v32);
    // No iterations: only the build and one residual check run.
    dc.settings.max_iter = 0;
    let report = dc.project(&gpu, &k).unwrap();
    let b = &dc.buffers;
    let n = ps.len();
    let grid = twin::Grid { cell_of: gpu.read(&b.cell_of, n).unwrap(), cell_start: gpu.read(&b.cell_start, layout.n_cells() + 1).unwrap(), sorted: gpu.read(&b.sorted, n).unwrap() };
    assert_eq!(grid, twin::grid(&layout.prm, &shape), "grid_count / exclusive_scan / grid_fill / grid_sort");

    let scalars: Vec<f32> = gpu.read(&b.scalars, cslot::COUNT).unwrap();
    let vmax = twin::particle_speed(&shape, &v32);
    assert_eq!(scalars[cslot::VMAX], vmax, "particle_speed + max reduction");
    let inputs = ConstraintInputs { prm: &b.prm, shape: &shape, grid: &grid, solids: &layout.solids, wall_cells: &layout.wall_cells, vmax, prev: None };
    let want = twin::constraints(&inputs);
    let total = *want.owned_start.last().unwrap() as usize;
    assert_eq!(report.constraints, total);
    assert_eq!(gpu.read::<u32>(&b.owned_start, n + 1).unwrap(), want.owned_start, "constraints_count + scan");
    let pairs: Vec<[u32; 2]> = gpu.read(&b.pairs, total).unwrap();
    assert_eq!(pairs, want.pairs, "constraints_fill: keys");
    let geometry: Vec<[f32; 4]> = gpu.read(&b.geometry, total).unwrap();
    for (g, w) in geometry.iter().zip(&want.geometry) {
        assert!((0..3).all(|c| (g[c] - w[c]).abs() <= 1e-6), "constraints_fill geometry {g:?} vs twin {w:?}");
    }
    let walls_seen = pairs.iter().filter(|c| c[1] >= pipeflow::gpu::contact::FIRST_WALL_KEY).count();
    assert!(walls_seen >= 24, "the floor touches the bottom row: {walls_seen} wall constraints");

    // The pairs are exactly the CPU reference's cell-list pairs at the same margin.
    let margin = 2.0 * DT * vmax as f64 + SAFETY * ps.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
    let cpu: BTreeSet<(u32, u32)> = candidate_pairs(&ps, margin).into_iter().map(|(i, j)| (i as u32, j as u32)).collect();
    let gpu_pairs: BTreeSet<(u32, u32)> = pairs.iter().filter(|c| c[1] < pipeflow::gpu::contact::FIRST_WALL_KEY).map(|c| (c[0], c[1])).collect();
    assert!(cpu.len() > 2 * n, "a dense packing: {} pairs", cpu.len());
    assert_eq!(gpu_pairs, cpu);

    let (adj_start, adj) = twin::adjacency(n, &want.pairs);
    assert_eq!(gpu.read::<u32>(&b.adj_start, n + 1).unwrap(), adj_start, "adjacency_count + scan");
    assert_eq!(gpu.read::<u32>(&b.adj, adj.len()).unwrap(), adj, "adjacency_fill + adjacency_sort");
    let rho = twin::contact_setup(&b.prm, &shape, &want.pairs, &adj_start);
    assert!(((scalars[cslot::RHO] - rho) / rho).abs() < 1e-6, "contact_bound + contact_setup: {} vs {rho}", scalars[cslot::RHO]);
}

#[test]
fn the_dual_iterations_match_their_twins() {
    let Some((gpu, k)) = device() else { return };
    let (ps, v_hat, walls) = scene(16, 10, 3);
    let layout = ContactLayout::new(bounds(&ps), &walls, &[], &ps, DT, SAFETY, None);
    let shape = shape_of(&ps);
    let v32 = f32v(&v_hat);
    for method in [Method::Uzawa, Method::Nesterov] {
        let mut dc = DeviceContact::new(&gpu, &k, layout.clone(), DeviceProjection { method, tolerance: 0.0, max_iter: 40, check_every: 20 }).unwrap();
        dc.upload(&gpu, &shape, &v32);
        let report = dc.project(&gpu, &k).unwrap();
        assert_eq!(report.iterations, 40);
        let b = &dc.buffers;
        let n = ps.len();
        let grid = twin::grid(&layout.prm, &shape);
        let inputs = ConstraintInputs { prm: &b.prm, shape: &shape, grid: &grid, solids: &layout.solids, wall_cells: &layout.wall_cells, vmax: twin::particle_speed(&shape, &v32), prev: None };
        let c = twin::constraints(&inputs);
        let (adj_start, adj) = twin::adjacency(n, &c.pairs);
        let p = Projection { prm: &b.prm, shape: &shape, v_hat: &v32, pairs: &c.pairs, geometry: &c.geometry, adj_start: &adj_start, adj: &adj };
        let mut lam = c.lambda.clone();
        let v_twin = twin::iterate(&p, method, &mut lam, 40);
        let lam_gpu: Vec<f32> = gpu.read(&b.lambda, lam.len()).unwrap();
        let scale = lam.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        let dl = lam_gpu.iter().zip(&lam).fold(0.0f32, |m, (a, b)| common::nan_max32(m, (a - b).abs())) / scale;
        assert!(scale > 0.0 && dl < 1e-4, "{method:?}: λ after 40 iterations differs by {dl:.2e} of its size");
        let v_gpu = dc.velocities(&gpu).unwrap();
        let v_twin64: Vec<[f64; 2]> = v_twin.iter().map(|v| [v[0] as f64, v[1] as f64]).collect();
        let dv = rel_l2(&v_gpu, &v_twin64);
        assert!(dv < 1e-5, "{method:?}: V differs by {dv:.2e}");
        let (viol, comp, active) = twin::contact_residual(&p, &lam, &v_twin);
        assert_eq!(report.active, active, "{method:?}: active constraints");
        assert!((report.max_violation as f32 - viol).abs() <= 1e-4 * viol.max(1e-6) + 1e-7, "{method:?}: violation {} vs {viol}", report.max_violation);
        let device_comp = gpu.read::<f32>(&b.scalars, cslot::COUNT).unwrap()[cslot::COMP];
        assert!(comp > 0.0 && (device_comp - comp).abs() <= 1e-3 * comp, "{method:?}: complementarity {device_comp} vs {comp}");
    }
}

#[test]
fn the_device_projection_equals_the_f64_reference_and_warm_starts() {
    let Some((gpu, k)) = device() else { return };
    let (ps, v_hat, walls) = scene(30, 20, 11);
    let r_min = ps.iter().map(|p| p.radius).fold(f64::INFINITY, f64::min);
    let mut layout = ContactLayout::new(bounds(&ps), &walls, &[], &ps, DT, SAFETY, None);
    // Start far too small, so the first call also exercises the capacity growth.
    layout.prm.capacity = 16;
    let shape = shape_of(&ps);
    let masses: Vec<f64> = ps.iter().map(|p| p.mass()).collect();
    for method in [Method::Uzawa, Method::Nesterov] {
        let mut dc = DeviceContact::new(&gpu, &k, layout.clone(), settings(method, 1e-6 * r_min)).unwrap();
        dc.upload(&gpu, &shape, &f32v(&v_hat));
        let particle_buffers = [dc.buffers.shape.clone(), dc.buffers.v_hat.clone(), dc.buffers.v.clone()];
        let report = dc.project(&gpu, &k).unwrap();
        assert!(dc.buffers.capacity() > 16, "{method:?}: the capacity grew");
        assert_eq!([dc.buffers.shape.clone(), dc.buffers.v_hat.clone(), dc.buffers.v.clone()], particle_buffers, "{method:?}: growth keeps the particle buffers the body kernels are bound to");
        assert!(report.converged, "{method:?}: {report:?}");
        assert!(report.active > 50, "{method:?}: contacts must act ({} active)", report.active);
        // The CPU reference with the same margin, to a much tighter tolerance.
        let vmax = v_hat.iter().map(|v| v[0].hypot(v[1])).fold(0.0, f64::max);
        let cs = pipeflow::particles::contact::constraints(&ps, &walls, &[], 2.0 * DT * vmax + SAFETY * r_min);
        let mut v = v_hat.clone();
        let mut lam = vec![0.0; cs.len()];
        let cpu = project(&cs, &masses, DT, &mut v, &mut lam, 1e-10 * r_min, 2_000_000, Method::Nesterov);
        assert!(cpu.converged);
        assert_eq!(report.constraints, cs.len(), "{method:?}: the same constraints");
        let d = rel_l2(&dc.velocities(&gpu).unwrap(), &v);
        assert!(d < 1e-5, "{method:?}: |V_gpu − V_cpu| / |V_cpu| = {d:.2e} after {} iterations", report.iterations);
        // The same input again: the warm start is already the projection.
        let again = dc.project(&gpu, &k).unwrap();
        assert!(again.converged && again.iterations == 0, "{method:?}: warm start {again:?}");
    }
}
