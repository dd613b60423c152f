//! Each WGSL kernel against its CPU twin on the same input, on whatever adapter wgpu finds (the
//! software Vulkan adapter in CI, where a missing adapter is a failure), and each twin against
//! the f64 reference where one exists; then the device PCG against a direct solve.

mod common;

use common::{gpu_or_skip, on_ci, OBSTACLE};
use pipeflow::backend::{step, StageTimes};
use pipeflow::cpu::CpuFluid;
use pipeflow::fem::Space;
use pipeflow::gpu::kernels::Dispatch;
use pipeflow::gpu::locate::MeshTables;
use pipeflow::gpu::pcg::{reduction_slices, DeviceCsr, Dims, Gate, Op, Pcg, Red};
use pipeflow::gpu::twins::{self, slot};
use pipeflow::gpu::{Gpu, Kernels};
use pipeflow::mesh::{channel, Mesh, PointLocator};
use pipeflow::scene::Scene;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// The device and its kernels (see `common::gpu_or_skip`).
fn device() -> Option<(Gpu, Kernels)> {
    let g = gpu_or_skip()?;
    let k = Kernels::new(&g).unwrap();
    Some((g, k))
}

fn run(gpu: &Gpu, k: &Kernels, dispatches: &[Dispatch]) {
    gpu.submit(|enc| {
        let mut pass = enc.begin_compute_pass(&Default::default());
        dispatches.iter().for_each(|d| d.record(k, &mut pass));
    });
    gpu.wait().unwrap();
}

/// A block-Jacobi block with a given inverse (block_jacobi does not read its band).
fn block(dofs: Vec<u32>, inverse: Vec<f32>) -> pipeflow::cpu::Block {
    pipeflow::cpu::Block { band: 0, dofs, inverse }
}

fn random(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// A random symmetric m × m matrix, row-major: block_jacobi reads an inverse's rows as its
/// columns.
fn symmetric(m: usize, seed: u64) -> Vec<f32> {
    let mut a = random(m * m, seed);
    for i in 0..m {
        for j in 0..i {
            a[i * m + j] = a[j * m + i];
        }
    }
    a
}

fn rel_diff(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>().sqrt();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum::<f64>().sqrt().max(1e-30);
    num / den
}

/// One step of the penalized-cylinder scene on the CPU: its velocity block (SPD, boundary rows
/// applied) as f32 CSR, and the same block in f64.
fn velocity_block() -> (Vec<u32>, Vec<u32>, Vec<f32>, Vec<f64>) {
    let scene = Scene::from_str(OBSTACLE, Path::new("obstacle.toml")).unwrap();
    let mut f = CpuFluid::new(scene.problem.clone()).unwrap();
    step(&mut f, &mut StageTimes::default()).unwrap();
    let nv = 2 * f.space.n_velocity_nodes();
    let (pattern, values, _) = f.step_system();
    let (mut row_ptr, mut col_idx, mut v32, mut v64) = (vec![0u32], Vec::new(), Vec::new(), Vec::new());
    for i in 0..nv {
        for k in pattern.row_ptr[i]..pattern.row_ptr[i + 1] {
            if pattern.col_idx[k] < nv {
                col_idx.push(pattern.col_idx[k] as u32);
                v32.push(values[k] as f32);
                v64.push(values[k]);
            }
        }
        row_ptr.push(col_idx.len() as u32);
    }
    (row_ptr, col_idx, v32, v64)
}

/// The scan in one workgroup up to a tile and in tiles beyond it (scan_tile_sums, the sums'
/// scan, scan_tiles) equals its twins and the plain exclusive sum, around one tile and over
/// hundreds of them.
#[test]
fn the_scan_in_tiles_matches_its_twins() {
    use pipeflow::gpu::contact_twins::{exclusive_scan, scan_tile_sums, scan_tiles};
    use pipeflow::gpu::ops::{scan, SCAN_TILE};
    let Some((gpu, k)) = device() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for n in [0usize, 1, SCAN_TILE - 1, SCAN_TILE, SCAN_TILE + 1, 70_001, (1 << 20) + 3] {
        let counts: Vec<u32> = (0..n).map(|_| rng.random_range(0..40)).collect();
        let want = exclusive_scan(&counts);
        let tiles = n.div_ceil(SCAN_TILE);
        assert_eq!(scan_tiles(&counts, SCAN_TILE, &exclusive_scan(&scan_tile_sums(&counts, SCAN_TILE))), want, "the twins, n = {n}");
        let input = gpu.upload("counts", &[counts.as_slice(), &[0]].concat()).unwrap();
        let offsets = gpu.zeros("offsets", 4 * (n as u64 + 1)).unwrap();
        let list = scan(&gpu, &k, n, &input, &offsets).unwrap();
        let entries: Vec<&str> = list.iter().map(|d| d.entry).collect();
        assert_eq!(entries, if tiles > 1 { vec!["scan_tile_sums", "exclusive_scan", "scan_tiles"] } else { vec!["exclusive_scan"] }, "n = {n}");
        run(&gpu, &k, &list);
        assert!(gpu.read::<u32>(&offsets, n + 1).unwrap() == want, "the device, n = {n}");
    }
}

#[test]
fn spmv_and_residual_match_their_twins() {
    let Some((gpu, k)) = device() else { return };
    let (row_ptr, col_idx, values, _) = velocity_block();
    let n = row_ptr.len() - 1;
    let (x, b) = (random(n, 1), random(n, 2));
    let a = DeviceCsr::upload(&gpu, &row_ptr, &col_idx, &values).unwrap();
    let (xb, bb, y) = (gpu.upload("x", &x).unwrap(), gpu.upload("b", &b).unwrap(), gpu.zeros("y", 4 * n as u64).unwrap());
    let dims = gpu.uniform("dims", &Dims { n: n as u32, pad: [0; 3] });
    for entry in ["spmv", "residual"] {
        let mut binds = vec![(0, &dims), (1, &a.row_ptr), (2, &a.col_idx), (3, &a.values), (4, &xb), (5, &y)];
        if entry == "residual" {
            binds.push((6, &bb));
        }
        let bind = k.bind(&gpu, entry, &binds);
        run(&gpu, &k, &[Dispatch { entry, bind, groups: k.groups(n as u32, 256) }]);
        let got: Vec<f32> = gpu.read(&y, n).unwrap();
        let twin = if entry == "spmv" { twins::spmv(&row_ptr, &col_idx, &values, &x) } else { twins::residual(&row_ptr, &col_idx, &values, &x, &b) };
        let d = rel_diff(&got, &twin);
        assert!(d < 1e-6, "{entry}: GPU vs twin {d:.2e}");
    }
}

#[test]
fn blas_kernels_match_their_twins() {
    let Some((gpu, k)) = device() else { return };
    let n = 70_001;
    let (x, y0, d) = (random(n, 3), random(n, 4), random(n, 5));
    let scalars = [0.0f32, 0.0, 0.375, 0.0, -1.25, 0.0, 0.0, 0.0];
    let sb = gpu.upload("scalars", &scalars).unwrap();
    let (xb, db) = (gpu.upload("x", &x).unwrap(), gpu.upload("d", &d).unwrap());
    let cases: [(&'static str, u32, f32); 4] = [("axpy_scalar", 2, -1.0), ("xpay_scalar", 4, 1.0), ("mul", 0, 1.0), ("copy", 0, 1.0)];
    for (entry, slot, sign) in cases {
        let yb = gpu.upload("y", &y0).unwrap();
        let u = gpu.uniform("op", &Op { n: n as u32, slot, sign, pad: 0 });
        let mut binds = vec![(0, &u), (2, &xb), (3, &yb)];
        match entry {
            "mul" => binds.push((4, &db)),
            "copy" => {}
            _ => binds.push((1, &sb)),
        }
        run(&gpu, &k, &[Dispatch { entry, bind: k.bind(&gpu, entry, &binds), groups: k.groups(n as u32, 256) }]);
        let got: Vec<f32> = gpu.read(&yb, n).unwrap();
        let mut twin = y0.clone();
        match entry {
            "axpy_scalar" => twins::axpy_scalar(&mut twin, sign, scalars[slot as usize], &x),
            "xpay_scalar" => twins::xpay_scalar(&mut twin, &x, scalars[slot as usize]),
            "mul" => twin = twins::mul(&x, &d),
            _ => twin = twins::copy(&x),
        }
        let diff = rel_diff(&got, &twin);
        assert!(diff < 1e-7, "{entry}: GPU vs twin {diff:.2e}");
    }
}

#[test]
fn dot_products_are_deterministic_and_match_twin_and_f64() {
    let Some((gpu, k)) = device() else { return };
    for n in [1usize, 1000, 300_001] {
        let (a, b) = (random(n, 6), random(n, 7));
        let (per, m) = reduction_slices(n);
        let (ab, bb) = (gpu.upload("a", &a).unwrap(), gpu.upload("b", &b).unwrap());
        let (partials, scalars) = (gpu.zeros("partials", 4 * m as u64).unwrap(), gpu.zeros("scalars", 32).unwrap());
        let u = gpu.uniform("red", &Red { n: n as u32, per_group: per, m, slot: 3 });
        let list = [
            Dispatch { entry: "dot_partial", bind: k.bind(&gpu, "dot_partial", &[(0, &u), (1, &ab), (2, &bb), (3, &partials)]), groups: k.groups(m * 256, 256) },
            Dispatch { entry: "reduce_partials", bind: k.bind(&gpu, "reduce_partials", &[(0, &u), (3, &partials), (4, &scalars)]), groups: (1, 1) },
        ];
        run(&gpu, &k, &list);
        let first: Vec<f32> = gpu.read(&scalars, 8).unwrap();
        run(&gpu, &k, &list);
        let again: Vec<f32> = gpu.read(&scalars, 8).unwrap();
        assert_eq!(first[3].to_bits(), again[3].to_bits(), "n = {n}: two runs differ");
        let twin = twins::reduce_partials(&twins::dot_partial(&a, &b, per as usize));
        let exact: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
        let scale: f64 = a.iter().zip(&b).map(|(x, y)| (*x as f64 * *y as f64).abs()).sum::<f64>().max(1e-30);
        assert!(((first[3] - twin) as f64).abs() <= 1e-6 * scale, "n = {n}: GPU {} vs twin {twin}", first[3]);
        assert!((twin as f64 - exact).abs() <= 1e-6 * scale, "n = {n}: twin {twin} vs f64 {exact}");
    }
}

#[test]
fn cg_scalar_kernels_match_their_twins() {
    let Some((gpu, k)) = device() else { return };
    let s0 = [2.0f32, 0.5, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0];
    for entry in ["cg_alpha", "cg_beta"] {
        let sb = gpu.upload("scalars", &s0).unwrap();
        run(&gpu, &k, &[Dispatch { entry, bind: k.bind(&gpu, entry, &[(0, &sb)]), groups: (1, 1) }]);
        let got: Vec<f32> = gpu.read(&sb, 8).unwrap();
        let mut twin = s0;
        if entry == "cg_alpha" {
            twins::cg_alpha(&mut twin);
        } else {
            twins::cg_beta(&mut twin);
        }
        assert_eq!(got, twin.to_vec(), "{entry}");
    }
}

/// The gate's kernels against their twins: opening restores the counts and the state, and a
/// check counts its iterations, keeps the best residual, and closes the gate (zero counts) on
/// convergence, at the f32 floor, on a stall and on overflow, but not on a plateau where the
/// recurrence residual follows the true one, and does nothing once closed.
#[test]
fn cg_gate_kernels_match_their_twins() {
    let Some((gpu, k)) = device() else { return };
    let full: Vec<u32> = (1..=12).collect();
    let scalars = |true_rr: f32, recurrence_rr: f32, best: f32, since: f32, done: f32| {
        let mut s = vec![0.0f32; slot::PCG_COUNT];
        (s[slot::TRUE_RR], s[slot::BB], s[slot::RECURRENCE_RR], s[slot::TOL_RR]) = (true_rr, 4.0, recurrence_rr, 4e-6);
        (s[slot::BEST_RR], s[slot::SINCE_BEST], s[slot::DONE], s[slot::ITERATIONS]) = (best, since, done, 8.0);
        s
    };
    let cases = [
        ("falling", scalars(4e-2, 4e-2, 0.5, 3.0, 0.0)),
        ("converged", scalars(8e-6, 8e-6, 0.5, 3.0, 0.0)),
        ("at the f32 floor", scalars(4e-2, 1e-7, 0.5, 3.0, 0.0)),
        ("stalled below 1e-2", scalars(2e-4, 1e-6, 5.01e-5, 27.0, 0.0)),
        ("an exact plateau below 1e-2", scalars(2e-4, 2e-4, 5.01e-5, 27.0, 0.0)),
        ("stalled above 1e-2", scalars(0.4, 0.4, 0.1, 997.0, 0.0)),
        ("overflowed", scalars(f32::INFINITY, 1.0, 0.5, 0.0, 0.0)),
        ("closed before", scalars(4e-2, 1e-7, 0.5, 3.0, 1.0)),
        ("the first check", scalars(4e-2, 4e-2, -1.0, 0.0, 0.0)),
    ];
    let mut closed = 0;
    for (what, s0) in cases {
        for (entry, every) in [("cg_check", 3u32), ("cg_check", 0), ("cg_open", 0)] {
            let (sb, args) = (gpu.upload("scalars", &s0).unwrap(), gpu.upload("args", &full).unwrap());
            let u = gpu.uniform("gate", &Gate { every, words: full.len() as u32, pad: [0; 2] });
            let counts = gpu.upload("counts", &full).unwrap();
            let mut binds = vec![(0, &sb), (1, &u), (2, &args)];
            if entry == "cg_open" {
                binds.push((3, &counts));
            }
            run(&gpu, &k, &[Dispatch { entry, bind: k.bind(&gpu, entry, &binds), groups: (1, 1) }]);
            let (got_s, got_args): (Vec<f32>, Vec<u32>) = (gpu.read(&sb, slot::PCG_COUNT).unwrap(), gpu.read(&args, full.len()).unwrap());
            let (mut twin_s, mut twin_args) = (s0.clone(), full.clone());
            match entry {
                "cg_open" => twins::cg_open(&mut twin_s, &mut twin_args, &full),
                _ => twins::cg_check(&mut twin_s, every, &mut twin_args),
            }
            assert_eq!(got_s, twin_s, "{entry} (every {every}), {what}");
            assert_eq!(got_args, twin_args, "{entry} (every {every}), {what}");
            closed += (entry == "cg_check" && got_args[0] == 0 && s0[slot::DONE] == 0.0) as usize;
        }
    }
    // Convergence and overflow close the gate at either interval; the floor (believed from 10
    // iterations on) and the two stalls only with the 3 iterations that complete their counts.
    assert_eq!(closed, 5 + 2, "checks that closed the gate");
}

#[test]
fn characteristics_match_their_twin_and_the_exact_feet() {
    let Some((gpu, k)) = device() else { return };
    // The channel located by index arithmetic, then the same mesh through its bucket grid (as
    // a Gmsh mesh would be): the two give the same feet.
    let mut by_path = Vec::new();
    for structured in [true, false] {
        let mut mesh = channel(1.0, 0.2, 40, 8);
        if !structured {
            mesh.grid = None;
        }
        by_path.push(characteristics_on(&gpu, &k, mesh));
    }
    for (bdf2, (a, b)) in by_path[0].iter().zip(&by_path[1]).enumerate() {
        let d = rel_diff(a, b);
        assert!(d < 1e-6, "bdf2 = {}: index arithmetic vs bucket grid {d:.2e}", bdf2 == 1);
    }
}

/// The GPU's history (BDF1, then BDF2) on `mesh`, held against the twin and the exact feet.
fn characteristics_on(gpu: &Gpu, k: &Kernels, mesh: Mesh) -> Vec<Vec<f32>> {
    let structured = mesh.grid.is_some();
    let locator = PointLocator::new(&mesh);
    let space = Space::new(mesh);
    let tables = MeshTables::new(&space, &locator);
    assert_eq!(tables.structured, structured);
    let mut histories = Vec::new();
    let nn = space.n_velocity_nodes();
    // A linear field (P2 holds it exactly): u = (0.5 + x, −y) at step n, 0.8 u at step n − 1.
    let field = |s: f64| -> Vec<f32> { (0..2 * nn).map(|i| if i < nn { s * (0.5 + space.nodes[i][0]) } else { -s * space.nodes[i - nn][1] } as f32).collect() };
    let (u_now, u_prev) = (field(1.0), field(0.8));
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let points: Vec<[f32; 2]> = (0..5000).map(|_| [rng.random_range(0.0f32..1.0), rng.random_range(0.0f32..0.2)]).collect();
    let dt = 0.05;
    for bdf2 in [false, true] {
        let tp = tables.params(points.len(), dt, bdf2);
        let mesh = tables.upload(gpu).unwrap();
        let (pb, now, prev) = (gpu.upload("points", &points).unwrap(), gpu.upload("u_now", &u_now).unwrap(), gpu.upload("u_prev", &u_prev).unwrap());
        let hist = gpu.zeros("history", 8 * points.len() as u64).unwrap();
        run(gpu, k, &[mesh.trace_dispatch(gpu, k, &tp, &pb, &now, &prev, &hist)]);
        let got: Vec<[f32; 2]> = gpu.read(&hist, points.len()).unwrap();
        let twin = twins::trace_feet(&tp, &tables, &points, &u_now, &u_prev);
        let flat = |v: &[[f32; 2]]| v.iter().flat_map(|p| *p).collect::<Vec<f32>>();
        let d = rel_diff(&flat(&got), &flat(&twin));
        assert!(d < 1e-5, "bdf2 = {bdf2}: GPU vs twin {d:.2e}");
        histories.push(flat(&got));
        // Exact midpoint-rule feet of the linear field for points whose feet stay inside.
        let vel = |p: [f64; 2], s: f64| [s * (0.5 + p[0]), -s * p[1]];
        let inside = |p: [f64; 2]| p[0] > 0.01 && p[0] < 0.99 && p[1] > 0.002 && p[1] < 0.198;
        let back = |x: [f64; 2], a: f64, b: f64| {
            let v = |p: [f64; 2]| {
                let (n, o) = (vel(p, 1.0), vel(p, 0.8));
                [a * n[0] + b * o[0], a * n[1] + b * o[1]]
            };
            let u0 = v(x);
            let xm = [x[0] - 0.5 * dt * u0[0], x[1] - 0.5 * dt * u0[1]];
            let um = v(xm);
            let foot = [x[0] - dt * um[0], x[1] - dt * um[1]];
            (foot, inside(xm) && inside(foot))
        };
        let mut compared = 0;
        for (p, h) in points.iter().zip(&twin) {
            let x = [p[0] as f64, p[1] as f64];
            let exact = if bdf2 {
                let (x1, in1) = back(x, 1.5, -0.5);
                let (x2, in2) = back(x1, 0.5, 0.5);
                if !(in1 && in2) {
                    continue;
                }
                let (a, b) = (vel(x1, 1.0), vel(x2, 0.8));
                [0.5 * (4.0 * a[0] - b[0]), 0.5 * (4.0 * a[1] - b[1])]
            } else {
                let (x1, in1) = back(x, 1.0, 0.0);
                if !in1 {
                    continue;
                }
                vel(x1, 1.0)
            };
            compared += 1;
            assert!((h[0] as f64 - exact[0]).abs() < 2e-5 && (h[1] as f64 - exact[1]).abs() < 2e-5, "bdf2 = {bdf2}: twin {h:?} vs exact {exact:?} at {p:?}");
        }
        assert!(compared > 3500, "only {compared} interior feet compared");
        // Feet that left through the inlet take the boundary value (clamped onto x = 0).
        let clamped = points.iter().zip(&twin).filter(|(p, _)| p[0] < 0.01).count();
        assert!(clamped > 0);
    }
    histories
}

#[test]
fn device_pcg_solves_the_penalized_velocity_block() {
    let Some((gpu, k)) = device() else { return };
    let (row_ptr, col_idx, values, v64) = velocity_block();
    let n = row_ptr.len() - 1;
    let inv_diag: Vec<f32> = (0..n).map(|i| (row_ptr[i]..row_ptr[i + 1]).find(|&q| col_idx[q as usize] as usize == i).map(|q| 1.0 / values[q as usize]).unwrap()).collect();
    // b = A x_true in f64, so the solution is known.
    let x_true: Vec<f64> = random(n, 10).iter().map(|v| *v as f64).collect();
    let b: Vec<f64> = (0..n).map(|i| (row_ptr[i]..row_ptr[i + 1]).map(|q| v64[q as usize] * x_true[col_idx[q as usize] as usize]).sum()).collect();
    let a = DeviceCsr::upload(&gpu, &row_ptr, &col_idx, &values).unwrap();
    let pcg = Pcg::new(&gpu, &k, &a, &inv_diag).unwrap();
    let b32: Vec<f32> = b.iter().map(|v| *v as f32).collect();
    let (x, report) = pcg.solve(&gpu, &k, &b32, &vec![0.0; n], 1e-6, 20_000, 25).unwrap();
    assert!(report.converged, "{report:?}");
    let err: f64 = x.iter().zip(&x_true).map(|(a, b)| (*a as f64 - b).powi(2)).sum::<f64>().sqrt() / x_true.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(err < 1e-3, "relative error {err:.2e} after {} iterations", report.iterations);
    eprintln!("device PCG (Jacobi) on {n} velocity unknowns: {} iterations, true relative residual {:.2e}, error {err:.2e}", report.iterations, report.true_relative_residual);
}

/// On a stiff particle block (ε = 1e-5) the f32 iterate's own rounding leaves a true residual
/// near 0.1 while the recurrence residual falls to 1e-12: the solve must stop at that stall,
/// at the first device check that finds it (measured: 10 iterations; 40 when the stall needed
/// three checks, a thousand when only a stall below 1e-2 was believed).
#[test]
fn device_pcg_stops_at_the_f32_floor_of_a_stiff_block() {
    let Some((gpu, k)) = device() else { return };
    let text = common::SETTLING_20.replace("epsilon = 1.0e-2", "epsilon = 1.0e-5");
    let mut f = CpuFluid::new(Scene::from_str(&text, Path::new("settling.toml")).unwrap().problem).unwrap();
    step(&mut f, &mut StageTimes::default()).unwrap();
    let (a, blocks) = f.velocity_operator();
    let n = a.n_rows();
    let dev = DeviceCsr::upload(&gpu, &a.row_ptr, &a.col_idx, &a.values).unwrap();
    let tables = twins::BlockTables::groups(&blocks, gpu.max_binding_bytes());
    let pcg = Pcg::with_blocks(&gpu, &k, &dev, &a.inverse_diagonal(), &tables).unwrap();
    let (_, report) = pcg.solve(&gpu, &k, &random(n, 31), &vec![0.0; n], 1e-6, 20_000, 10).unwrap();
    eprintln!("block-Jacobi PCG at eps 1e-5 on {n} unknowns: {} iterations, true relative residual {:.2e}", report.iterations, report.true_relative_residual);
    assert!(report.true_relative_residual > 1e-2, "the floor this test is about lies above 1e-2: {report:?}");
    assert!(report.true_relative_residual < 1.0 && report.iterations <= 20, "{report:?}");
}

#[test]
fn block_jacobi_matches_its_twin() {
    let Some((gpu, k)) = device() else { return };
    // Two blocks (3 and 2 unknowns) inside a vector of 8; the rest keeps its earlier value.
    let blocks = vec![block(vec![1u32, 4, 6], symmetric(3, 11)), block(vec![0u32, 7], symmetric(2, 12))];
    let t = twins::BlockTables::new(&blocks);
    let (r, z0) = (random(8, 13), random(8, 14));
    let u = gpu.uniform("blocks", &Dims { n: t.rows() as u32, pad: [0; 3] });
    let bufs = [
        gpu.upload("row_block", &t.row_block).unwrap(),
        gpu.upload("row_local", &t.row_local).unwrap(),
        gpu.upload("block_start", &t.block_start).unwrap(),
        gpu.upload("block_entries", &t.block_entries).unwrap(),
        gpu.upload("block_dofs", &t.block_dofs).unwrap(),
        gpu.upload("inverses", &t.inverses).unwrap(),
        gpu.upload("r", &r).unwrap(),
        gpu.upload("z", &z0).unwrap(),
    ];
    let mut binds = vec![(0, &u)];
    binds.extend(bufs.iter().enumerate().map(|(i, b)| (i as u32 + 1, b)));
    run(&gpu, &k, &[Dispatch { entry: "block_jacobi", bind: k.bind(&gpu, "block_jacobi", &binds), groups: k.groups(t.rows() as u32, 64) }]);
    let got: Vec<f32> = gpu.read(&bufs[7], 8).unwrap();
    let mut twin = z0.clone();
    twins::block_jacobi(&t, &r, &mut twin);
    assert!(rel_diff(&got, &twin) < 1e-6, "GPU {got:?} vs twin {twin:?}");
    for i in [2usize, 3, 5] {
        assert_eq!(got[i], z0[i], "row {i} outside the blocks changed");
    }
    // The twin against the f64 definition on block 1: z[0], z[7] = inv · (r[0], r[7]).
    let inv = &blocks[1].inverse;
    let z7 = inv[2] as f64 * r[0] as f64 + inv[3] as f64 * r[7] as f64;
    assert!((twin[7] as f64 - z7).abs() < 1e-6);
}

#[test]
fn block_jacobi_in_binding_sized_groups_equals_one_table() {
    let Some((gpu, k)) = device() else { return };
    let blocks = vec![block(vec![1u32, 4, 6], symmetric(3, 21)), block(vec![0u32, 7], symmetric(2, 22)), block(vec![2u32, 3], symmetric(2, 23))];
    // 36 + 16 + 16 bytes of inverses, at most 40 per group: [0], [1, 2].
    let groups = twins::BlockTables::groups(&blocks, 40);
    assert_eq!(groups.iter().map(|g| g.block_start.len() - 1).collect::<Vec<_>>(), [1, 2]);
    let (r, z0) = (random(8, 24), random(8, 25));
    let apply = |tables: &[twins::BlockTables]| -> Vec<f32> {
        let (rb, zb) = (gpu.upload("r", &r).unwrap(), gpu.upload("z", &z0).unwrap());
        for t in tables {
            let u = gpu.uniform("blocks", &Dims { n: t.rows() as u32, pad: [0; 3] });
            let bufs = [
                gpu.upload("row_block", &t.row_block).unwrap(),
                gpu.upload("row_local", &t.row_local).unwrap(),
                gpu.upload("block_start", &t.block_start).unwrap(),
                gpu.upload("block_entries", &t.block_entries).unwrap(),
                gpu.upload("block_dofs", &t.block_dofs).unwrap(),
                gpu.upload("inverses", &t.inverses).unwrap(),
            ];
            let mut binds = vec![(0, &u)];
            binds.extend(bufs.iter().enumerate().map(|(i, b)| (i as u32 + 1, b)));
            binds.extend([(7, &rb), (8, &zb)]);
            run(&gpu, &k, &[Dispatch { entry: "block_jacobi", bind: k.bind(&gpu, "block_jacobi", &binds), groups: k.groups(t.rows() as u32, 64) }]);
        }
        gpu.read(&zb, 8).unwrap()
    };
    assert_eq!(apply(&groups), apply(&[twins::BlockTables::new(&blocks)]));
}

#[test]
fn a_buffer_beyond_the_adapter_limits_is_a_clear_error() {
    let Some((gpu, _)) = device() else { return };
    let too_big = gpu.limits.max_storage_buffer_binding_size + 4;
    let e = gpu.zeros("velocity", too_big).expect_err("a buffer beyond the limit was accepted").to_string();
    assert!(e.contains("velocity") && e.contains("smaller mesh") && e.contains("--backend cpu"), "{e}");
}

/// refine.wgsl against its twins (on a device with SHADER_F64, which the software adapter has):
/// the first half of the velocity block's rows stand in for velocity rows, the rest for
/// pressure rows. The f64 values are split over two bindings, as on meshes above one binding.
#[test]
fn refinement_kernels_match_their_twins() {
    let Some((gpu, k)) = device() else { return };
    assert_eq!(gpu.has_f64(), gpu.adapter.shader_f64, "SHADER_F64 is requested whenever the adapter has it");
    if !gpu.has_f64() {
        assert!(!on_ci(), "CI's software adapter has SHADER_F64: the refinement kernels must be tested there");
        eprintln!("\n!!!!! `{}` has no SHADER_F64: the refinement runs on the host (its twins); device kernels not tested !!!!!\n", gpu.adapter.name);
        return;
    }
    use pipeflow::gpu::refine_twins as rt;
    let (row_ptr, col_idx, _, values) = velocity_block();
    let n = row_ptr.len() - 1;
    let nv = n / 2;
    let (u, p) = (random(nv, 3), random(n - nv, 4));
    let (rhs_v, rhs_p) = (random(nv, 5), random(n - nv, 6));
    let (du, dp) = (random(nv, 7), random(n - nv, 8));
    let up = |name: &str, v: &[f32]| gpu.upload(name, v).unwrap();
    let (ub, pb, rvb, rpb, dub, dpb) = (up("u", &u), up("p", &p), up("rhs v", &rhs_v), up("rhs p", &rhs_p), up("du", &du), up("dp", &dp));
    let (cv, cp) = (gpu.zeros("corr v", 4 * nv as u64).unwrap(), gpu.zeros("corr p", 4 * (n - nv) as u64).unwrap());
    let (rp, ci) = (gpu.upload("rp", &row_ptr).unwrap(), gpu.upload("ci", &col_idx).unwrap());
    let vals = pipeflow::gpu::buffers::SplitValues::upload(&gpu, "vals", &values, values.len().div_ceil(2) + 1).unwrap();
    assert!(vals.split > 0 && (vals.split as usize) < values.len());
    let x = gpu.zeros("x", 8 * n as u64).unwrap();
    let scale = 0.37f32;
    let params = gpu.uniform("refine", &pipeflow::gpu::refine::RefineParams { n: n as u32, nv: nv as u32, scale, split: vals.split });
    let dispatch = |entry: &'static str, extra: &[(u32, &wgpu::Buffer)]| {
        let mut binds = vec![(0, &params), (4, &x)];
        binds.extend_from_slice(extra);
        run(&gpu, &k, &[Dispatch { entry, bind: k.bind(&gpu, entry, &binds), groups: k.groups(n as u32, 256) }]);
    };
    let x_of = || -> Vec<f64> { gpu.read(&x, n).unwrap() };

    dispatch("refine_widen", &[(5, &ub), (6, &pb)]);
    let mut want = rt::refine_widen(&u, &p);
    assert_eq!(x_of(), want, "refine_widen");

    dispatch("refine_update", &[(5, &dub), (6, &dpb)]);
    rt::refine_update(&mut want, &du, &dp, scale);
    let got = x_of();
    let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs() / b.abs().max(1e-300)).fold(0.0, f64::max);
    assert!(worst <= 1e-15, "refine_update: {worst:.2e}");
    assert!(got.iter().zip(&u).any(|(a, b)| *a != *b as f64 && *a as f32 != *b), "the update keeps digits beyond f32");

    dispatch("refine_residual", &[(1, &rp), (2, &ci), (3, &vals.lo), (14, &vals.hi), (5, &rvb), (6, &rpb), (7, &cv), (8, &cp)]);
    let (tv, tp) = rt::refine_residual(&row_ptr, &col_idx, &values, &want, &rhs_v, &rhs_p, scale);
    let (gv, gp): (Vec<f32>, Vec<f32>) = (gpu.read(&cv, nv).unwrap(), gpu.read(&cp, n - nv).unwrap());
    let d = rel_diff(&[gv, gp].concat(), &[tv.clone(), tp.clone()].concat());
    assert!(d <= 1e-7, "refine_residual: {d:.2e}");
    // The twin's residual is the f64 one (up to f32 rounding of r / s).
    let exact: Vec<f64> =
        (0..n).map(|i| (if i < nv { rhs_v[i] } else { rhs_p[i - nv] }) as f64 - (row_ptr[i] as usize..row_ptr[i + 1] as usize).map(|k| values[k] * want[col_idx[k] as usize]).sum::<f64>()).collect();
    let worst = tv.iter().chain(&tp).zip(&exact).map(|(a, e)| (*a as f64 * scale as f64 - e).abs()).fold(0.0, f64::max);
    let size = exact.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    assert!(worst <= 1e-6 * size, "twin residual vs f64: {worst:.2e} of {size:.2e}");

    dispatch("refine_narrow", &[(7, &ub), (8, &pb)]);
    let (nu, np) = rt::refine_narrow(&want, nv);
    assert_eq!(gpu.read::<f32>(&ub, nv).unwrap(), nu, "refine_narrow u");
    assert_eq!(gpu.read::<f32>(&pb, n - nv).unwrap(), np, "refine_narrow p");

    // refine_patch: every third entry of K replaced by an f64 base plus an f32 term.
    let index: Vec<u32> = (0..values.len() as u32).step_by(3).collect();
    let base: Vec<f64> = random(index.len(), 9).iter().map(|v| *v as f64 * (1.0 + 1e-9)).collect();
    let term = random(index.len(), 10);
    let pp = gpu.uniform("patch", &pipeflow::gpu::refine::PatchParams { n_entries: index.len() as u32, split: vals.split, pad: [0; 2] });
    let (ib, bb, tb) = (gpu.upload("index", &index).unwrap(), gpu.upload("base", &base).unwrap(), gpu.upload("term", &term).unwrap());
    let bind = k.bind(&gpu, "refine_patch", &[(9, &pp), (10, &ib), (11, &bb), (12, &tb), (13, &vals.lo), (15, &vals.hi)]);
    run(&gpu, &k, &[Dispatch { entry: "refine_patch", bind, groups: k.groups(index.len() as u32, 64) }]);
    let mut want_values = values.clone();
    rt::refine_patch(&mut want_values, &index, &base, &term);
    assert_eq!(vals.read(&gpu).unwrap(), want_values, "refine_patch");
    // refine_rebase: the base read back from K's values at the index, on both sides of the split.
    let rebased = gpu.zeros("rebased", 8 * index.len() as u64).unwrap();
    let bind = k.bind(&gpu, "refine_rebase", &[(9, &pp), (10, &ib), (11, &rebased), (13, &vals.lo), (15, &vals.hi)]);
    run(&gpu, &k, &[Dispatch { entry: "refine_rebase", bind, groups: k.groups(index.len() as u32, 64) }]);
    let want_base: Vec<f64> = index.iter().map(|&i| want_values[i as usize]).collect();
    assert_eq!(gpu.read::<f64>(&rebased, index.len()).unwrap(), want_base, "refine_rebase");
}

/// The bench timer: timestamp queries where the device has them, and a positive, finite time
/// for one and for many repeats (how the times compare is bench's business, not a test's).
#[test]
fn the_bench_timer_measures_recorded_work() {
    let Some((gpu, k)) = device() else { return };
    let timer = pipeflow::gpu::timer::Timer::new(&gpu);
    if gpu.adapter.timestamp_query {
        assert!(timer.method().contains("timestamp"), "{}", timer.method());
    }
    let (row_ptr, col_idx, values, _) = velocity_block();
    let n = row_ptr.len() - 1;
    let a = DeviceCsr::upload(&gpu, &row_ptr, &col_idx, &values).unwrap();
    let (x, y) = (gpu.upload("x", &random(n, 1)).unwrap(), gpu.zeros("y", 4 * n as u64).unwrap());
    let dims = gpu.uniform("dims", &Dims { n: n as u32, pad: [0; 3] });
    let list = [Dispatch { entry: "spmv", bind: k.bind(&gpu, "spmv", &[(0, &dims), (1, &a.row_ptr), (2, &a.col_idx), (3, &a.values), (4, &x), (5, &y)]), groups: k.groups(n as u32, 256) }];
    let best = |times: usize| (0..5).map(|_| timer.seconds(&gpu, &k, &[&list], times).unwrap()).fold(f64::INFINITY, f64::min);
    let (one, many) = (best(1), best(200));
    assert!(one > 0.0 && one.is_finite() && many > 0.0 && many.is_finite(), "one SpMV {one:e} s, 200 {many:e} s");
}

/// The outlet's backflow term on the device equals its twin, and the exported A plus the term
/// equals the CPU's own matrix for a velocity that re-enters through the outlet.
#[test]
fn outlet_backflow_matches_its_twin_and_the_cpu_matrix() {
    use pipeflow::backend::Stages;
    let Some((gpu, k)) = device() else { return };
    let scene = Scene::from_str(OBSTACLE, Path::new("obstacle.toml")).unwrap();
    let mut f = CpuFluid::new(scene.problem).unwrap();
    // Out through the outlet's upper half, back in through its lower half.
    f.set_velocity(|p| [10.0 * (p[1] - 0.1), 0.3 * p[0]]);
    let ops = f.step_operators(1).unwrap();
    let table = ops.backflow.as_ref().expect("a transient step with an outlet has the table");
    f.begin_step().unwrap();
    f.advect().unwrap();
    f.assemble().unwrap();
    let (a_cpu, _) = f.velocity_operator();
    let nn = f.space.n_velocity_nodes();
    let u: Vec<f32> = f.x[..2 * nn].iter().map(|v| *v as f32).collect();
    let (ab, ub) = (gpu.upload("a values", &ops.a.values).unwrap(), gpu.upload("u", &u).unwrap());
    let dev = pipeflow::gpu::backflow::DeviceBackflow::new(&gpu, &k, table, &ops.a, &ab, &ub, nn, false).unwrap().expect("the term touches the outlet rows");
    run(&gpu, &k, &[dev.dispatch]);
    let base: Vec<f32> = table.a_index.iter().map(|&i| ops.a.values[i as usize]).collect();
    let (want_term, want_values) = twins::outlet_backflow(table, &base, &u, nn);
    let got_term: Vec<f32> = gpu.read(&dev.term, want_term.len()).unwrap();
    assert!(rel_diff(&got_term, &want_term) <= 1e-6, "outlet_backflow term: {:.2e}", rel_diff(&got_term, &want_term));
    assert!(want_term.iter().any(|t| *t > 0.0) && want_term.contains(&0.0), "the term is on where fluid re-enters and off where it leaves");
    let got_a: Vec<f32> = gpu.read(&ab, ops.a.values.len()).unwrap();
    let got_values: Vec<f32> = table.a_index.iter().map(|&i| got_a[i as usize]).collect();
    assert!(rel_diff(&got_values, &want_values) <= 1e-6, "outlet_backflow values");
    // Device A against the CPU's A with its own backflow term, entry by entry.
    let scale = a_cpu.values.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let mut worst = 0.0f32;
    for row in 0..a_cpu.n_rows() {
        let cpu_row = a_cpu.row_ptr[row] as usize..a_cpu.row_ptr[row + 1] as usize;
        let dev_row = ops.a.row_ptr[row] as usize..ops.a.row_ptr[row + 1] as usize;
        assert_eq!(&a_cpu.col_idx[cpu_row.clone()], &ops.a.col_idx[dev_row.clone()], "row {row}: same pattern");
        for (c, d) in cpu_row.zip(dev_row) {
            worst = worst.max((a_cpu.values[c] - got_a[d]).abs());
        }
    }
    assert!(worst <= 1e-6 * scale, "device A with backflow vs the CPU's: {:.2e} of {scale:.2e}", worst);
}

/// The step pool (pool.rs): a build's buffers serve the next build, zeroed or rewritten, and
/// whatever was made outside a build, or outside the pool within one, is never handed out.
#[test]
fn the_step_pool_hands_a_builds_buffers_to_the_next_cleared_or_rewritten() {
    let Some(gpu) = gpu_or_skip() else { return };
    let before = gpu.zeros("outside any build", 256).unwrap();
    gpu.queue.write_buffer(&before, 0, bytemuck::cast_slice(&[7.0f32; 64]));
    gpu.begin_step_buffers();
    let scratch = gpu.zeros("scratch", 256).unwrap();
    let table = gpu.upload("table", &[1u32, 2, 3, 4]).unwrap();
    let kept = gpu.outside_step(|| gpu.zeros("kept", 256)).unwrap();
    gpu.queue.write_buffer(&scratch, 0, bytemuck::cast_slice(&[5.0f32; 64]));
    gpu.queue.write_buffer(&kept, 0, bytemuck::cast_slice(&[9.0f32; 64]));
    gpu.end_step_buffers();
    let made = gpu.made_buffer_bytes();
    gpu.begin_step_buffers();
    let again = gpu.zeros("scratch again", 256).unwrap();
    let table_again = gpu.upload("table again", &[8u32, 9, 10, 11]).unwrap();
    let third = gpu.zeros("one more of the size", 256).unwrap();
    gpu.end_step_buffers();
    assert!(again == scratch && table_again == table, "the build's buffers are handed out again");
    assert!(third != before && third != kept && third != again, "only the last build's own buffers are handed out");
    assert_eq!(gpu.made_buffer_bytes() - made, 256, "one buffer made anew (the third)");
    assert_eq!(gpu.read::<f32>(&again, 64).unwrap(), vec![0.0; 64], "a handed-out zeros buffer is cleared");
    assert_eq!(gpu.read::<u32>(&table_again, 4).unwrap(), vec![8, 9, 10, 11], "a handed-out upload holds the new data");
    assert_eq!(gpu.read::<f32>(&kept, 64).unwrap(), vec![9.0; 64], "the buffer made outside the pool kept its contents");
    assert_eq!(gpu.read::<f32>(&before, 64).unwrap(), vec![7.0; 64]);
}
