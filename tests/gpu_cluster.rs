//! The inner PCG's block inverses, band factors and the Schur diagonal ŝ computed on the
//! device (cluster.wgsl, band_solve.wgsl, schur.wgsl) against their CPU twins, and the twins
//! against the host's f64 export, on the tests' 20 settling disks.

mod common;

use pipeflow::backend::{step, StageTimes};
use pipeflow::cpu::{CpuFluid, Csr32, StepOperators};
use pipeflow::gpu::cluster::{dof_tables, BandColumns, ClusterLayout, DeviceSchur};
use pipeflow::gpu::cluster_twins::{
    cluster_factors, cluster_inverse, pressure_blocks, schur_blocks, schur_jacobi, schur_pair_blocks, schur_pair_invert, schur_pair_jacobi, schur_pair_mirror, schur_pair_symmetrize, schur_patch,
};
use pipeflow::gpu::pcg::DeviceCsr;
use pipeflow::gpu::twins::{band_offsets, block_band_solve, block_jacobi, BandFactors, BlockTables};
use pipeflow::gpu::Kernels;
use pipeflow::scene::Scene;
use std::path::Path;

/// The operators of the second step of the 20-disk scene at 50×20 cells at `epsilon`, exported for the device
/// (`device`: no inverses, ŝ patch lists) or with the host's inverses and ŝ.
fn operators(epsilon: &str, device: bool) -> StepOperators {
    // At 50×20 cells (h = R/2) the disks form several clusters; at 25×10 they merge into one.
    let text = common::SETTLING_20.replace("epsilon = 1.0e-2", &format!("epsilon = {epsilon}")).replace("nx = 25", "nx = 50").replace("ny = 10", "ny = 20");
    let mut f = CpuFluid::new(Scene::from_str(&text, Path::new("settling.toml")).unwrap().problem).unwrap();
    step(&mut f, &mut StageTimes::default()).unwrap();
    f.device_blocks = device;
    f.host_schur_blocks = !device;
    f.step_operators(2).unwrap()
}

/// The device and its kernels where it has SHADER_F64 (else the host inverts the blocks).
fn device_with_f64() -> Option<(pipeflow::gpu::Gpu, Kernels)> {
    common::f64_gpu_or_skip("cluster_factor")
}

fn upload(gpu: &pipeflow::gpu::Gpu, m: &Csr32) -> DeviceCsr {
    DeviceCsr::upload(gpu, &m.row_ptr, &m.col_idx, &m.values).unwrap()
}

fn max_rel(a: &[f32], b: &[f32]) -> f64 {
    let scale = b.iter().map(|v| v.abs()).fold(0.0f32, f32::max) as f64;
    a.iter().zip(b).map(|(x, y)| (x - y).abs() as f64).fold(0.0, pipeflow::compare::nan_max) / scale
}

/// The twins of the device setup: every block's inverse, then 1/ŝ into the mass term's inverse.
fn twin_tables(ops: &StepOperators, groups: &mut [BlockTables]) -> Vec<f32> {
    let patch = ops.schur_patch.as_ref().unwrap();
    let (dof_group, dof_row) = dof_tables(groups, &patch.dirichlet);
    for (g, t) in groups.iter_mut().enumerate() {
        t.inverses = vec![0.0; t.entries()];
        for blk in 0..t.block_band.len() {
            let (first, end) = (t.block_start[blk] as usize, t.block_start[blk + 1] as usize);
            let local = |c: u32| (dof_group[c as usize] == g as u32 && (first..end).contains(&(dof_row[c as usize] as usize))).then(|| dof_row[c as usize] - first as u32);
            let (inv, ok) = cluster_inverse(&ops.a.row_ptr, &ops.a.col_idx, &ops.a.values, &t.block_dofs[first..end], t.block_band[blk], local);
            assert!(ok, "block {blk} of group {g} is positive definite");
            let at = t.block_entries[blk] as usize;
            t.inverses[at..at + inv.len()].copy_from_slice(&inv);
        }
    }
    let mut s_hat = schur_jacobi(&ops.b, &ops.a.inverse_diagonal(), &dof_group);
    for (g, t) in groups.iter().enumerate() {
        schur_blocks(&ops.b, g as u32, &dof_group, &dof_row, t, &mut s_hat);
    }
    let mut minv = ops.pressure_mass_inverse.clone();
    schur_patch(&s_hat, &patch.mass_inverse, true, &mut minv);
    minv
}

#[test]
fn the_device_block_inverses_and_schur_tables_match_their_twins_and_the_host() {
    let Some((gpu, k)) = device_with_f64() else { return };
    for epsilon in ["1.0e-2", "1.0e-4"] {
        let ops = operators(epsilon, true);
        assert!(ops.blocks.iter().all(|b| b.inverse.is_empty()) && !ops.blocks.is_empty());
        let patch = ops.schur_patch.as_ref().unwrap();
        assert!(!patch.mass_inverse.is_empty(), "the scene has particle vertices");
        let mut groups = BlockTables::groups(&ops.blocks, 1 << 22);
        assert!(groups.len() > 1, "several groups, so the per-group passes are exercised");
        let (a, b) = (upload(&gpu, &ops.a), upload(&gpu, &ops.b));
        let a_diag = gpu.upload("a inv diag", &ops.a.inverse_diagonal()).unwrap();
        let minv = gpu.upload("minv", &ops.pressure_mass_inverse).unwrap();
        let (dof_group, dof_row) = dof_tables(&groups, &patch.dirichlet);
        let vertices: Vec<u32> = patch.mass_inverse.iter().map(|p| p[0]).collect();
        let pt = pressure_blocks(&ops.b, &vertices, &groups, &dof_group, &dof_row, 1024, 1 << 24);
        assert!(pt.block_band.len() > 1 && pt.rows() == vertices.len(), "every particle vertex in a Schur block, several blocks");
        let layout = ClusterLayout::from_tables(&gpu, groups.clone(), Some(pt.clone()), Some(patch), None).unwrap();
        let setup = DeviceSchur::new(&gpu, &k, (&a, &a_diag), &b, &layout, &minv).unwrap();
        let (blocks, pd) = (&layout.blocks, &layout.pressure.as_ref().unwrap().1);
        assert_eq!(setup.run(&gpu, &k).unwrap(), 0, "no block fell back to point Jacobi");
        let twin_minv = twin_tables(&ops, &mut groups);
        // The Schur blocks: their diagonal is ŝ (1 / the twin's mass inverse there), and the
        // device's inverses are the twin's.
        let mut dense = schur_pair_jacobi(&ops.b, &ops.a.inverse_diagonal(), &dof_group, &pt);
        for (g, t) in groups.iter().enumerate() {
            schur_pair_blocks(&ops.b, g as u32, &dof_group, &dof_row, t, &pt, &mut dense);
        }
        schur_pair_mirror(&pt, &mut dense);
        let diagonal: Vec<f32> = (0..pt.rows())
            .map(|q| {
                dense[pt.block_entries[pt.row_block[q] as usize] as usize
                    + pt.row_local[q] as usize * (pt.block_start[pt.row_block[q] as usize + 1] - pt.block_start[pt.row_block[q] as usize]) as usize
                    + pt.row_local[q] as usize]
            })
            .collect();
        let s_hat: Vec<f32> = pt.block_dofs.iter().map(|&i| 1.0 / twin_minv[i as usize]).collect();
        let diag_diff = max_rel(&diagonal, &s_hat);
        let failed = schur_pair_invert(&pt, &mut dense);
        let mut full_s_hat = schur_jacobi(&ops.b, &ops.a.inverse_diagonal(), &dof_group);
        for (g, t) in groups.iter().enumerate() {
            schur_blocks(&ops.b, g as u32, &dof_group, &dof_row, t, &mut full_s_hat);
        }
        assert_eq!(schur_pair_symmetrize(&pt, &mut dense, &failed, &full_s_hat), 0, "every Schur block is positive definite");
        let got: Vec<f32> = gpu.read(pd.inverses.as_ref().unwrap(), pt.entries()).unwrap();
        let inv_diff = max_rel(&got, &dense);
        eprintln!(
            "eps {epsilon}: {} Schur blocks over {} vertices (largest {}): diagonal within {diag_diff:.1e} of ŝ, device inverses within {inv_diff:.1e} of the twin",
            pt.block_band.len(),
            pt.rows(),
            (0..pt.block_band.len()).map(|b| pt.block_start[b + 1] - pt.block_start[b]).max().unwrap()
        );
        assert!(diag_diff < 1e-5 && inv_diff < 1e-3, "eps {epsilon}: Schur blocks' diagonal {diag_diff:e} from ŝ, inverses {inv_diff:e} from the twin");
        for (t, d) in groups.iter().zip(blocks) {
            let got: Vec<f32> = gpu.read(d.inverses.as_ref().unwrap(), t.entries()).unwrap();
            let diff = max_rel(&got, &t.inverses);
            eprintln!("eps {epsilon}: {} blocks, device inverses within {diff:.1e} of the twin", t.block_band.len());
            assert!(diff < 1e-6, "eps {epsilon}: device inverses differ from the twin by {diff:e}");
            // Exactly symmetric (cluster_mirror), as CG's preconditioner should be.
            for b in 0..t.block_band.len() {
                let (at, m) = (t.block_entries[b] as usize, (t.block_start[b + 1] - t.block_start[b]) as usize);
                assert!((0..m).all(|i| (0..i).all(|j| got[at + i * m + j] == got[at + j * m + i])), "eps {epsilon}: block {b}'s inverse is not symmetric");
            }
        }
        let got_minv: Vec<f32> = gpu.read(&minv, twin_minv.len()).unwrap();
        let diff = max_rel(&got_minv, &twin_minv);
        assert!(diff < 1e-5, "eps {epsilon}: the mass term's inverse differs from the twin by {diff:e}");
        // The twins against the host's f64 export: its inverses and ŝ (blocks in one order),
        // and its Schur blocks (the path without SHADER_F64): the same vertices in the same
        // blocks, and their inverses.
        let host = operators(epsilon, false);
        let host_pressure = BlockTables::new(&host.pressure_blocks);
        assert_eq!((&host_pressure.block_dofs, &host_pressure.block_start, host.pressure_blocks_not_definite), (&pt.block_dofs, &pt.block_start, 0));
        let schur_diff = max_rel(&host_pressure.inverses, &dense);
        eprintln!("eps {epsilon}: host Schur blocks' inverses within {schur_diff:.1e} of the twin");
        assert!(schur_diff < 1e-3, "eps {epsilon}: the host's Schur inverses differ from the twin by {schur_diff:e}");
        let host_tables = BlockTables::new(&host.blocks);
        let all = BlockTables::new(&ops.blocks);
        assert_eq!(host_tables.block_dofs, all.block_dofs);
        let twin_all: Vec<f32> = groups.iter().flat_map(|t| t.inverses.iter().copied()).collect();
        let inv_diff = max_rel(&twin_all, &host_tables.inverses);
        let minv_diff = max_rel(&twin_minv, &host.pressure_mass_inverse);
        // The Laplacian holds no ŝ: the same on both paths.
        let lap_diff = max_rel(&ops.pressure_laplacian.as_ref().unwrap().values, &host.pressure_laplacian.as_ref().unwrap().values);
        eprintln!("eps {epsilon}: twin vs host f64: inverses {inv_diff:.1e}, mass inverse {minv_diff:.1e}, laplacian {lap_diff:.1e}");
        // The twin inverts A's f32 copy, the host A itself: they differ in A's soft modes by
        // about cond(A) times f32's rounding.
        assert!(inv_diff < 2e-2 && minv_diff < 1e-2 && lap_diff < 1e-6, "eps {epsilon}: {inv_diff:e} {minv_diff:e} {lap_diff:e}");
    }
}

/// The GPU step takes its blocks from the device factorization and stays at the CPU's answer.
#[test]
fn the_gpu_particle_step_factorizes_its_blocks_on_the_device() {
    let Some((gpu, _)) = device_with_f64() else { return };
    let scene = Scene::from_str(common::SETTLING_20, Path::new("settling.toml")).unwrap();
    let r = pipeflow::compare::compare(&scene, 1, gpu).unwrap();
    let s = &r.steps[0];
    eprintln!(
        "20 disks, one step: blocks on the {}, {} fallbacks, u within {:.1e}, {} Uzawa / {} PCG iterations",
        s.gpu_blocks_place, s.gpu_block_fallbacks, s.u_rel_l2, s.gpu_outer_iterations, s.gpu_inner_iterations
    );
    assert_eq!((s.gpu_blocks_place, s.gpu_block_fallbacks), ("device", 0));
    assert!(s.u_rel_l2 < 1e-4 && s.gpu_relative_residual <= 1e-9, "{s:?}");
}

/// A block whose pivot is not positive gets 1 / diag(A) on its diagonal and is counted, as its
/// twin does; the other block is inverted. A Schur block whose estimate is singular (two equal
/// B rows) gets the diagonal 1/ŝ and is counted too.
#[test]
fn a_block_that_is_not_positive_definite_falls_back_to_point_jacobi_on_the_device() {
    let Some((gpu, k)) = device_with_f64() else { return };
    // Unknowns 0, 1: [[1, 2], [2, 1]] (indefinite); 2, 3: [[4, 1], [1, 3]].
    let a = Csr32 { row_ptr: vec![0, 2, 4, 6, 8], col_idx: vec![0, 1, 0, 1, 2, 3, 2, 3], values: vec![1.0, 2.0, 2.0, 1.0, 4.0, 1.0, 1.0, 3.0] };
    let blocks = vec![pipeflow::cpu::Block { dofs: vec![0, 1], band: 1, inverse: vec![] }, pipeflow::cpu::Block { dofs: vec![2, 3], band: 1, inverse: vec![] }];
    let groups = BlockTables::groups(&blocks, 1 << 20);
    // Two equal pressure rows on the definite block: s = [1 1] inv [1 1]ᵀ = 5/11 in each entry.
    let b = Csr32 { row_ptr: vec![0, 2, 4], col_idx: vec![2, 3, 2, 3], values: vec![1.0; 4] };
    let (ad, bd) = (upload(&gpu, &a), upload(&gpu, &b));
    let diag = gpu.upload("a inv diag", &a.inverse_diagonal()).unwrap();
    let minv = gpu.upload("minv", &[0.0f32; 2]).unwrap();
    let patch = pipeflow::cpu::SchurPatch { dirichlet: vec![false; 4], ..Default::default() };
    let (dof_group, dof_row) = dof_tables(&groups, &patch.dirichlet);
    let pt = pressure_blocks(&b, &[0, 1], &groups, &dof_group, &dof_row, 1024, 1 << 20);
    assert_eq!((pt.block_band.len(), pt.rows()), (1, 2));
    // With the inverses, and through the band factors and their columns: each counts both.
    let layout = ClusterLayout::from_tables(&gpu, groups.clone(), Some(pt.clone()), Some(&patch), None).unwrap();
    let swept = ClusterLayout::from_tables(&gpu, groups, Some(pt), Some(&patch), Some(BandColumns { kernels: &k, b: &bd })).unwrap();
    for l in [&layout, &swept] {
        let setup = DeviceSchur::new(&gpu, &k, (&ad, &diag), &bd, l, &minv).unwrap();
        assert_eq!(setup.run(&gpu, &k).unwrap(), 2, "the indefinite velocity block and the singular Schur block");
        let schur: Vec<f32> = gpu.read(l.pressure.as_ref().unwrap().1.inverses.as_ref().unwrap(), 4).unwrap();
        assert!(max_rel(&schur, &[2.2, 0.0, 0.0, 2.2]) < 1e-6, "the singular Schur block's diagonal 1/ŝ: {schur:?}");
    }
    let got: Vec<f32> = gpu.read(layout.blocks[0].inverses.as_ref().unwrap(), 8).unwrap();
    let local = |c: u32| Some(c % 2);
    let (twin_bad, ok_bad) = cluster_inverse(&a.row_ptr, &a.col_idx, &a.values, &[0, 1], 1, local);
    let (twin_good, ok_good) = cluster_inverse(&a.row_ptr, &a.col_idx, &a.values, &[2, 3], 1, local);
    assert!(!ok_bad && ok_good);
    assert_eq!(&got[..4], &twin_bad[..], "point Jacobi on the indefinite block");
    assert!(max_rel(&got[4..], &twin_good) < 1e-6, "{:?} vs {twin_good:?}", &got[4..]);
    assert!(max_rel(&twin_good, &[3.0 / 11.0, -1.0 / 11.0, -1.0 / 11.0, 4.0 / 11.0]) < 1e-6);
    // The band factors: L = diag(√A_ii) on the indefinite block, L = [[2, 0], [1/2, √(11/4)]]
    // on the other (entry j·2 + d: L[j][j − d] by rows, L[j + d][j] by columns, 1 / L[j][j]
    // at d = 0).
    assert!(swept.blocks[0].inverses.is_none(), "a swept group makes no inverses");
    let band = swept.blocks[0].band.as_ref().unwrap();
    let (by_row, by_column): (Vec<f32>, Vec<f32>) = (gpu.read(&band.by_row, 8).unwrap(), gpu.read(&band.by_column, 8).unwrap());
    let inverse_root = (1.0 / 2.75f64.sqrt()) as f32;
    assert_eq!((&by_row[..4], &by_column[..4]), (&[1.0, 0.0, 1.0, 0.0][..], &[1.0, 0.0, 1.0, 0.0][..]));
    assert!(max_rel(&by_row[4..], &[0.5, 0.0, inverse_root, 0.5]) < 1e-6 && max_rel(&by_column[4..], &[0.5, 0.5, inverse_root, 0.0]) < 1e-6, "{by_row:?} {by_column:?}");
    let (twin_row, twin_column, ok) = cluster_factors(&a.row_ptr, &a.col_idx, &a.values, &[0, 1], 1, local);
    assert!(!ok && twin_row == by_row[..4] && twin_column == by_column[..4]);
}

/// Through the band factors the setup makes no inverses: ŝ and the Schur blocks come from the
/// columns W = L⁻¹ B_Pᵀ (gpu::schur_columns), whose tables the device makes equal to their
/// twins', equal to their twins, and close to the dense inverses' (the columns use the f32
/// factors the sweeps apply, the inverses the f64 factor).
#[test]
fn the_band_columns_give_the_schur_tables_of_their_twins_near_the_inverses() {
    use pipeflow::gpu::schur_columns::{read_rows, ColumnTables};
    use pipeflow::gpu::schur_columns_twins::{column_norms, column_pairs, column_scatter, column_solve};
    let Some((gpu, k)) = device_with_f64() else { return };
    for epsilon in ["1.0e-2", "1.0e-4"] {
        let ops = operators(epsilon, true);
        let patch = ops.schur_patch.as_ref().unwrap();
        let groups = BlockTables::groups(&ops.blocks, 1 << 22);
        assert!(groups.len() > 1, "several groups share the columns' buffer");
        let (a, b) = (upload(&gpu, &ops.a), upload(&gpu, &ops.b));
        let a_diag = gpu.upload("a inv diag", &ops.a.inverse_diagonal()).unwrap();
        let (dof_group, dof_row) = dof_tables(&groups, &patch.dirichlet);
        let vertices: Vec<u32> = patch.mass_inverse.iter().map(|p| p[0]).collect();
        let pt = pressure_blocks(&ops.b, &vertices, &groups, &dof_group, &dof_row, 1024, 1 << 24);
        let mut results = Vec::new();
        let mut device_tables = Vec::new();
        for band in [false, true] {
            let layout = ClusterLayout::from_tables(&gpu, groups.clone(), Some(pt.clone()), Some(patch), band.then_some(BandColumns { kernels: &k, b: &b })).unwrap();
            assert_eq!(layout.blocks.iter().all(|d| d.band.is_some() && d.inverses.is_none()), band);
            let minv = gpu.upload("minv", &ops.pressure_mass_inverse).unwrap();
            assert_eq!(DeviceSchur::new(&gpu, &k, (&a, &a_diag), &b, &layout, &minv).unwrap().run(&gpu, &k).unwrap(), 0);
            let schur: Vec<f32> = gpu.read(layout.pressure.as_ref().unwrap().1.inverses.as_ref().unwrap(), pt.entries()).unwrap();
            results.push((gpu.read::<f32>(&minv, ops.pressure_mass_inverse.len()).unwrap(), schur, layout.column_entries()));
            device_tables = layout.read_columns(&gpu, ops.b.n_rows()).unwrap();
        }
        // The twins: the factors, then per group its columns, their norms and pair sums.
        let rows = read_rows(patch, Some(&pt));
        let mut s_hat = schur_jacobi(&ops.b, &ops.a.inverse_diagonal(), &dof_group);
        let mut dense = schur_pair_jacobi(&ops.b, &ops.a.inverse_diagonal(), &dof_group, &pt);
        let mut inverse_entries = 0;
        for (g, (t, device)) in groups.iter().zip(&device_tables).enumerate() {
            let (offsets, by_row, _) = twin_band(&ops, t, g, &dof_group, &dof_row);
            let c = &ColumnTables::of_group(&ops.b, &rows, g as u32, t, (&dof_group, &dof_row)).unwrap();
            assert!(!c.columns.is_empty(), "group {g} has columns");
            assert_eq!(device.as_ref(), Some(c), "group {g}: the device's column table is its twins'");
            let mut w = vec![f32::NAN; c.entries];
            column_scatter(&ops.b, g as u32, &dof_group, &dof_row, t, c, &mut w);
            column_solve(t, &offsets, &by_row, c, &mut w);
            assert!(w.iter().all(|v| v.is_finite()), "every entry of W written");
            column_norms(t, c, &w, &mut s_hat);
            column_pairs(t, c, &w, &pt, &mut dense);
            inverse_entries += t.entries();
        }
        let mut twin_minv = ops.pressure_mass_inverse.clone();
        schur_patch(&s_hat, &patch.mass_inverse, true, &mut twin_minv);
        schur_pair_mirror(&pt, &mut dense);
        let failed = schur_pair_invert(&pt, &mut dense);
        assert_eq!(schur_pair_symmetrize(&pt, &mut dense, &failed, &s_hat), 0);
        let ((dense_minv, dense_schur, _), (band_minv, band_schur, w_entries)) = (&results[0], &results[1]);
        let finite = |v: &[f32]| v.iter().map(|x| if x.is_finite() { *x } else { 0.0 }).collect::<Vec<f32>>();
        let (minv_twin, schur_twin) = (max_rel(&finite(band_minv), &finite(&twin_minv)), max_rel(band_schur, &dense));
        let (minv_dense, schur_dense) = (max_rel(&finite(band_minv), &finite(dense_minv)), max_rel(band_schur, dense_schur));
        eprintln!("eps {epsilon}: columns hold {w_entries} entries against the inverses' {inverse_entries}; 1/ŝ within {minv_twin:.1e} of the twin and {minv_dense:.1e} of the inverses', Schur inverses within {schur_twin:.1e} and {schur_dense:.1e}");
        assert!(minv_twin < 1e-5 && schur_twin < 1e-3, "eps {epsilon}: the columns' 1/ŝ {minv_twin:e}, Schur inverses {schur_twin:e} from the twin");
        assert!(minv_dense < 1e-3 && schur_dense < 1e-2, "eps {epsilon}: the columns' 1/ŝ {minv_dense:e}, Schur inverses {schur_dense:e} from the inverses'");
        assert!(4 * w_entries < inverse_entries, "the columns hold a fraction of the inverses: {w_entries} of {inverse_entries}");
    }
}

/// The device lists as many blocks per pressure row as a column table row holds, in block
/// order as its twins do; one more is an error that names the key avoiding the columns, before
/// any column is written.
#[test]
fn a_pressure_row_meeting_too_many_blocks_stops_the_device_columns_clearly() {
    use pipeflow::gpu::schur_columns::ColumnTables;
    use pipeflow::gpu::schur_columns_twins::MAX_ROW_COLUMNS;
    let Some((gpu, k)) = device_with_f64() else { return };
    for count in [MAX_ROW_COLUMNS, MAX_ROW_COLUMNS + 1] {
        // Block j holds unknowns 2j, 2j + 1; B's one row meets each block's second.
        let n = 2 * count as u32;
        let b = Csr32 { row_ptr: vec![0, count as u32], col_idx: (0..count as u32).rev().map(|j| 2 * j + 1).collect(), values: vec![1.0; count] };
        let blocks: Vec<pipeflow::cpu::Block> = (0..count as u32).map(|j| pipeflow::cpu::Block { dofs: vec![2 * j, 2 * j + 1], band: 1, inverse: vec![] }).collect();
        let groups = BlockTables::groups(&blocks, 1 << 20);
        let patch = pipeflow::cpu::SchurPatch { dirichlet: vec![false; n as usize], mass_inverse: vec![[0, 0]], ..Default::default() };
        let bd = upload(&gpu, &b);
        let made = ClusterLayout::from_tables(&gpu, groups.clone(), None, Some(&patch), Some(BandColumns { kernels: &k, b: &bd }));
        if count > MAX_ROW_COLUMNS {
            let message = made.err().expect("too many blocks in one row").to_string();
            assert!(message.contains(&format!("more than {MAX_ROW_COLUMNS} blocks")) && message.contains("gpu_band_factors = false"), "{message}");
            continue;
        }
        let (dof_group, dof_row) = dof_tables(&groups, &patch.dirichlet);
        let twin = ColumnTables::of_group(&b, &[0], 0, &groups[0], (&dof_group, &dof_row)).unwrap();
        assert_eq!(twin.columns.len(), count);
        assert_eq!(made.unwrap().read_columns(&gpu, 1).unwrap(), vec![Some(twin)]);
    }
}

/// The Schur blocks in place of the diagonal ŝ: one GPU step of the 20 disks at 50×20 cells
/// (six clusters) at ε = 1e-4 takes a fraction of the Uzawa iterations and gives the same u,
/// with the blocks built on the device or, as without SHADER_F64, on the host (the same six
/// blocks over the same vertices). Measured (lavapipe): 34 (device) and 36 (host) against 117
/// Uzawa, 430 and 450 against 1,220 inner iterations (580 and 650 against 1,400 before the
/// inner PCG believed its f32 floor at the first check), u within 1.2e-9.
#[test]
fn the_schur_blocks_cut_the_uzawa_count_and_keep_the_answer() {
    use pipeflow::backend::Stages;
    let Some(_) = device_with_f64() else { return };
    let scene = pipeflow::bench::solver::settling_scene(50, 20, 1e-4).unwrap();
    let mut runs = Vec::new();
    for (blocks, on_device) in [(true, true), (true, false), (false, true)] {
        let gpu = pipeflow::gpu::Gpu::open(pipeflow::gpu::AdapterChoice::Any).unwrap();
        let mut g = pipeflow::gpu::fluid::GpuFluid::new(scene.problem.clone(), gpu).unwrap();
        (g.settings.schur_blocks, g.settings.device_blocks) = (blocks, on_device);
        let info = step(&mut g, &mut StageTimes::default()).unwrap();
        eprintln!(
            "Schur blocks {blocks} (device {on_device}): {} Uzawa, {} inner iterations, residual {:.1e}; {}",
            g.last.outer_iterations,
            g.last.inner_iterations,
            info.relative_residual,
            g.solver_description()
        );
        assert!(info.relative_residual <= 1e-9);
        assert_eq!(g.solver_description().contains("Schur blocks over"), blocks);
        assert_eq!(g.solver_description().contains("inverted on the host"), !on_device);
        runs.push((g.last.outer_iterations, g.fields().unwrap().0, g.schur_block_shape()));
    }
    let diff = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt() / b.iter().map(|y| y * y).sum::<f64>().sqrt();
    let (device, host, without) = (&runs[0], &runs[1], &runs[2]);
    assert_eq!(device.2, host.2, "the host lists the device's Schur blocks");
    assert!(device.2 .0 > 1, "several Schur blocks: {:?}", device.2);
    for (place, with) in [("device", device), ("host", host)] {
        let d = diff(&with.1, &without.1);
        assert!(2 * with.0 <= without.0 && d < 2e-8, "with the Schur blocks on the {place} {} Uzawa iterations, without {}; u differs by {d:.1e}", with.0, without.0);
    }
}

/// The twins of the device's band factors of group `g` (by rows, by columns), in its band
/// storage; each block positive definite.
fn twin_band(ops: &StepOperators, t: &BlockTables, g: usize, dof_group: &[u32], dof_row: &[u32]) -> (Vec<u32>, Vec<f32>, Vec<f32>) {
    let (offsets, entries) = band_offsets(t);
    let (mut by_row, mut by_column) = (vec![0.0f32; entries], vec![0.0f32; entries]);
    for (blk, &at) in offsets.iter().enumerate() {
        let (first, end) = (t.block_start[blk] as usize, t.block_start[blk + 1] as usize);
        let local = |c: u32| (dof_group[c as usize] == g as u32 && (first..end).contains(&(dof_row[c as usize] as usize))).then(|| dof_row[c as usize] - first as u32);
        let (row, column, ok) = cluster_factors(&ops.a.row_ptr, &ops.a.col_idx, &ops.a.values, &t.block_dofs[first..end], t.block_band[blk], local);
        assert!(ok, "block {blk} of group {g} is positive definite");
        let at = at as usize;
        by_row[at..at + row.len()].copy_from_slice(&row);
        by_column[at..at + column.len()].copy_from_slice(&column);
    }
    (offsets, by_row, by_column)
}

fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num / den).sqrt()
}

/// The f32 band factors (cluster_band) equal their twins, the sweeps (band_solve.wgsl) equal
/// theirs and solve the same block systems as the dense inverses.
#[test]
fn the_device_band_factors_and_sweeps_match_their_twins_and_the_inverses() {
    let Some((gpu, k)) = device_with_f64() else { return };
    for epsilon in ["1.0e-2", "1.0e-4"] {
        let ops = operators(epsilon, true);
        let patch = ops.schur_patch.as_ref().unwrap();
        let groups = BlockTables::groups(&ops.blocks, 1 << 22);
        assert!(groups.len() > 1, "several groups");
        let (a, b) = (upload(&gpu, &ops.a), upload(&gpu, &ops.b));
        let a_diag = gpu.upload("a inv diag", &ops.a.inverse_diagonal()).unwrap();
        let minv = gpu.upload("minv", &ops.pressure_mass_inverse).unwrap();
        let layout = ClusterLayout::from_tables(&gpu, groups.clone(), None, Some(patch), Some(BandColumns { kernels: &k, b: &b })).unwrap();
        let setup = DeviceSchur::new(&gpu, &k, (&a, &a_diag), &b, &layout, &minv).unwrap();
        assert_eq!(setup.run(&gpu, &k).unwrap(), 0, "no block fell back to point Jacobi");
        let mut twin_groups = groups.clone();
        twin_tables(&ops, &mut twin_groups);
        let (dof_group, dof_row) = dof_tables(&groups, &patch.dirichlet);
        let n = ops.a.n_rows();
        let r: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect();
        let z0: Vec<f32> = (0..n).map(|i| ((i * 104_729) % 997) as f32 / 997.0).collect();
        let in_block: std::collections::HashSet<u32> = groups.iter().flat_map(|t| t.block_dofs.iter().copied()).collect();
        for (g, t) in groups.iter().enumerate() {
            let d = &layout.blocks[g];
            let band = d.band.as_ref().expect("every group has band factors");
            let (offsets, by_row, by_column) = twin_band(&ops, t, g, &dof_group, &dof_row);
            let got_row: Vec<f32> = gpu.read(&band.by_row, by_row.len()).unwrap();
            let got_column: Vec<f32> = gpu.read(&band.by_column, by_column.len()).unwrap();
            let (row_diff, column_diff) = (max_rel(&got_row, &by_row), max_rel(&got_column, &by_column));
            assert!(row_diff < 1e-6 && column_diff < 1e-6, "eps {epsilon} group {g}: factors by row {row_diff:e}, by column {column_diff:e} from the twin");
            let f = BandFactors { tables: t, offsets: &offsets, by_column: &by_column, by_row: &by_row };
            let mut twin_z = z0.clone();
            block_band_solve(&f, &r, &mut twin_z);
            let (rb, zb) = (gpu.upload("r", &r).unwrap(), gpu.upload("z", &z0).unwrap());
            pipeflow::gpu::ops::run(&gpu, &k, &[&[d.apply(&gpu, &k, &rb, &zb)]]);
            let got: Vec<f32> = gpu.read(&zb, n).unwrap();
            let sweep_diff = rel_l2(&got, &twin_z);
            for i in (0..n).filter(|i| !in_block.contains(&(*i as u32))) {
                assert_eq!(got[i], z0[i], "row {i} outside the blocks changed");
            }
            // The dense inverses' application of the same blocks (the twin's: the device's
            // swept groups share one inverses buffer, which the last group's setup wrote).
            let mut dense = z0.clone();
            block_jacobi(&twin_groups[g], &r, &mut dense);
            let dense_diff = rel_l2(&got, &dense);
            eprintln!("eps {epsilon} group {g}: {} blocks, sweeps within {sweep_diff:.1e} of the twin, {dense_diff:.1e} of the dense inverses", t.block_band.len());
            assert!(sweep_diff < 1e-5 && dense_diff < 1e-5, "eps {epsilon} group {g}: sweeps {sweep_diff:e} from the twin, {dense_diff:e} from the inverses");
        }
    }
}

/// The inner PCG through the band factors: one GPU step of the 20 disks takes about the
/// dense inverses' iterations and gives the same u.
#[test]
fn the_gpu_step_through_band_factors_keeps_the_answer() {
    use pipeflow::backend::Stages;
    let Some(_) = device_with_f64() else { return };
    let mut runs = Vec::new();
    for band in [false, true] {
        // The scene's [solver] key sets it.
        let text = common::SETTLING_20.replace("tolerance = 1.0e-6", &format!("tolerance = 1.0e-6\n[solver]\ngpu_band_factors = {band}"));
        let scene = Scene::from_str(&text, Path::new("settling.toml")).unwrap();
        assert_eq!(scene.problem.gpu_band_factors, band);
        let gpu = pipeflow::gpu::Gpu::open(pipeflow::gpu::AdapterChoice::Any).unwrap();
        let mut g = pipeflow::gpu::fluid::GpuFluid::new(scene.problem.clone(), gpu).unwrap();
        assert_eq!(g.settings.band_factors, band);
        let info = step(&mut g, &mut StageTimes::default()).unwrap();
        eprintln!("band factors {band}: {} Uzawa, {} inner iterations, residual {:.1e}", g.last.outer_iterations, g.last.inner_iterations, info.relative_residual);
        assert!(info.relative_residual <= 1e-9, "band factors {band}: residual {:e}", info.relative_residual);
        assert_eq!(g.solver_description().contains("through their band factors"), band);
        runs.push((g.last.inner_iterations, g.fields().unwrap().0));
    }
    let d = runs[1].1.iter().zip(&runs[0].1).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt() / runs[0].1.iter().map(|y| y * y).sum::<f64>().sqrt();
    let (dense, band) = (runs[0].0 as f64, runs[1].0 as f64);
    assert!(d < 1e-6 && band <= 1.2 * dense, "through the band factors u differs by {d:.1e}, {band} inner iterations against {dense}");
}

/// A block of more rows than band_solve.wgsl holds (4,100 > 4,064) keeps its group on the
/// dense inverse; a block of exactly 4,064 rows is swept, and both solve A z = r on their
/// blocks (A tridiagonal: 4 on the diagonal, −1 beside it).
#[test]
fn a_block_beyond_the_sweeps_limits_keeps_its_inverse() {
    let Some((gpu, k)) = device_with_f64() else { return };
    let sizes = [4100usize, pipeflow::gpu::pcg::BAND_ROWS as usize];
    let n: usize = sizes.iter().sum();
    let starts = [0, sizes[0]];
    let mut a = Csr32 { row_ptr: vec![0], col_idx: vec![], values: vec![] };
    for i in 0..n {
        let in_first = i < sizes[0];
        for j in i.saturating_sub(1)..(i + 2).min(n) {
            if (j < sizes[0]) == in_first {
                a.col_idx.push(j as u32);
                a.values.push(if i == j { 4.0 } else { -1.0 });
            }
        }
        a.row_ptr.push(a.col_idx.len() as u32);
    }
    let blocks: Vec<pipeflow::cpu::Block> = sizes.iter().zip(starts).map(|(&m, s)| pipeflow::cpu::Block { dofs: (s as u32..(s + m) as u32).collect(), band: 1, inverse: vec![] }).collect();
    let groups = BlockTables::groups(&blocks, 4 * 4100 * 4100);
    assert_eq!(groups.len(), 2, "one block per group");
    let patch = pipeflow::cpu::SchurPatch { dirichlet: vec![false; n], ..Default::default() };
    let b = Csr32 { row_ptr: vec![0, 1], col_idx: vec![0], values: vec![1.0] };
    let (ad, bd) = (upload(&gpu, &a), upload(&gpu, &b));
    let diag = gpu.upload("a inv diag", &a.inverse_diagonal()).unwrap();
    let minv = gpu.upload("minv", &[0.0f32; 1]).unwrap();
    let layout = ClusterLayout::from_tables(&gpu, groups, None, Some(&patch), Some(BandColumns { kernels: &k, b: &bd })).unwrap();
    assert!(layout.blocks[0].band.is_none() && layout.blocks[1].band.is_some(), "4,100 rows keep the inverse, 4,064 are swept");
    let setup = DeviceSchur::new(&gpu, &k, (&ad, &diag), &bd, &layout, &minv).unwrap();
    assert_eq!(setup.run(&gpu, &k).unwrap(), 0);
    let r: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect();
    let (rb, zb) = (gpu.upload("r", &r).unwrap(), gpu.zeros("z", 4 * n as u64).unwrap());
    let list: Vec<_> = layout.blocks.iter().map(|d| d.apply(&gpu, &k, &rb, &zb)).collect();
    assert_eq!(list.iter().map(|d| d.entry).collect::<Vec<_>>(), ["block_jacobi", "block_band_solve"]);
    pipeflow::gpu::ops::run(&gpu, &k, &[&list]);
    let z: Vec<f32> = gpu.read(&zb, n).unwrap();
    // ‖A z − r‖ / ‖r‖ on each block, in f64.
    for (&m, s) in sizes.iter().zip(starts) {
        let at = |i: usize| if i >= s && i < s + m { z[i] as f64 } else { 0.0 };
        let res: f64 = (s..s + m).map(|i| (4.0 * at(i) - at(i.wrapping_sub(1)) - at(i + 1) - r[i] as f64).powi(2)).sum::<f64>().sqrt();
        let norm: f64 = (s..s + m).map(|i| (r[i] as f64).powi(2)).sum::<f64>().sqrt();
        eprintln!("block of {m} rows: relative residual {:.1e}", res / norm);
        assert!(res / norm < 1e-6, "block of {m} rows: relative residual {:e}", res / norm);
    }
}
