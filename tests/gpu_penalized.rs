//! The particles' share of the velocity block assembled on the device (penalized.wgsl) onto
//! the particle-free matrix, against its CPU twins and the host's full f64 assembly, on the
//! tests' 20 settling disks; the history's load on the device against its twins and the host's
//! operator; and GPU particle steps that assemble both so.

mod common;

use common::gpu_or_skip;
use pipeflow::backend::{step, StageTimes};
use pipeflow::cpu::{CpuFluid, Csr32, StepOperators};
use pipeflow::gpu::history::{DeviceHistory, HistoryMesh, HistoryScales};
use pipeflow::gpu::history_twins::{history_load, history_points, rule_table, HistoryTables};
use pipeflow::gpu::pcg::DeviceCsr;
use pipeflow::gpu::penalized::{DevicePenalized, PenalizedMesh, PenalizedTargets};
use pipeflow::gpu::penalized_twins::{node_elements, penalized_gather, penalized_local, penalized_mass, GatherTables};
use pipeflow::gpu::refine::DeviceSystem;
use pipeflow::scene::Scene;
use std::path::Path;

/// The second step's operators of the 20-disk scene at 50×20 cells and ε = 1e-4, exported for
/// the device's assembly (`device`) or fully assembled on the host; and the host's P2 elements.
fn operators(device: bool) -> (StepOperators, Vec<u32>, CpuFluid) {
    operators_with(device, "epsilon = 1.0e-4")
}

/// The same with `penalty` in place of the scene's penalty line.
fn operators_with(device: bool, penalty: &str) -> (StepOperators, Vec<u32>, CpuFluid) {
    let text = common::SETTLING_20.replace("epsilon = 1.0e-2", penalty).replace("region = [0.02,", "region = [0.0,").replace("nx = 25", "nx = 50").replace("ny = 10", "ny = 20");
    let mut f = CpuFluid::new(Scene::from_str(&text, Path::new("settling.toml")).unwrap().problem).unwrap();
    step(&mut f, &mut StageTimes::default()).unwrap();
    f.device_blocks = true;
    f.device_assembly = device;
    let tri_nodes = f.space.elements.iter().flat_map(|e| e.map(|n| n as u32)).collect();
    (f.step_operators(2).unwrap(), tri_nodes, f)
}

/// A smooth history field at a point.
fn history_at(p: [f32; 2]) -> [f32; 2] {
    [(40.0 * p[0]).sin() + p[1], (30.0 * p[1]).cos() - 2.0 * p[0]]
}

/// The largest difference between `got` (on the structure of `got_m`) and `want` (on its own,
/// missing entries being zero) in each row, relative to that row's largest `want`.
fn row_difference<T: Copy + Into<f64>>(got_m: &Csr32, got: &[T], want_m: &Csr32, want: &[T]) -> f64 {
    let mut worst = 0.0f64;
    for r in 0..want_m.n_rows() {
        let want_row: std::collections::HashMap<u32, f64> = (want_m.row_ptr[r]..want_m.row_ptr[r + 1]).map(|k| (want_m.col_idx[k as usize], want[k as usize].into())).collect();
        let scale = want_row.values().fold(0.0f64, |m, v| m.max(v.abs()));
        let got_row: Vec<(u32, f64)> = (got_m.row_ptr[r]..got_m.row_ptr[r + 1]).map(|k| (got_m.col_idx[k as usize], got[k as usize].into())).collect();
        assert!(want_row.keys().all(|c| got_row.iter().any(|g| g.0 == *c)), "row {r}: the fixed structure lacks an entry of the host's");
        for (c, v) in got_row {
            let d = (v - want_row.get(&c).copied().unwrap_or(0.0)).abs() / scale.max(f64::MIN_POSITIVE);
            worst = worst.max(d);
        }
    }
    worst
}

/// The twins' assembly onto the device export `dev`: K in f64, A and its inverse diagonal, and
/// the velocity rows' inflow lift with the particles' share (`inflow`: each velocity row's value
/// at full inflow).
type TwinAssembly = (Vec<f64>, Vec<f32>, Vec<f32>, Vec<f32>);
fn twin_assembly(dev: &StepOperators, tri_nodes: &[u32], inflow: &[f64]) -> TwinAssembly {
    let pen = dev.penalized.as_ref().expect("exported for the device's assembly");
    let nn = dev.n_velocity / 2;
    let (node_ptr, node_elems) = node_elements(tri_nodes, nn);
    let dirichlet = &dev.schur_patch.as_ref().expect("exported with the device's blocks").dirichlet;
    let tables = GatherTables {
        n_nodes: nn,
        dirichlet,
        node_ptr: &node_ptr,
        node_elements: &node_elems,
        tri_nodes,
        system_row_ptr: &dev.system.row_ptr,
        system_col_idx: &dev.system.col_idx,
        a_row_ptr: &dev.a.row_ptr,
        inflow,
    };
    let delta: Vec<f64> = (0..pen.elements.len()).flat_map(|s| penalized_local(pen, s)).collect();
    let (mut k, mut a, mut inv, mut lift) = (dev.system_f64.to_vec(), dev.a.values.clone(), dev.a.inverse_diagonal(), dev.inflow_lift[..dev.n_velocity].to_vec());
    penalized_gather(&tables, &pen.slot_of, &delta, &mut k, &mut a, &mut inv, &mut lift);
    (k, a, inv, lift)
}

fn max_rel(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| ((x - y).abs() / y.abs().max(f32::MIN_POSITIVE)) as f64).fold(0.0, pipeflow::compare::nan_max)
}

/// The twins on the particle-free export give the host's full assembly; the kernels give the
/// twins (f64 system, f32 A and its inverse diagonal).
#[test]
fn the_device_assembly_of_the_particles_share_matches_its_twins_and_the_host() {
    let (full, tri_nodes, _) = operators(false);
    let (dev, _, host) = operators(true);
    let pen = dev.penalized.as_ref().expect("the export leaves the particles' share to the device");
    assert!(full.penalized.is_none());
    let runs = pen.parts.iter().filter(|p| p.eta > 0.0).count();
    let parts = pen.parts.len();
    assert!(runs > 0 && pen.elements.len() > 100, "{} covered elements, {runs} mean-form parts", pen.elements.len());
    let dirichlet = &dev.schur_patch.as_ref().unwrap().dirichlet;
    let nn = dev.n_velocity / 2;
    let (node_ptr, node_elems) = node_elements(&tri_nodes, nn);
    let inflow = host.inflow_values();
    let (k_twin, a_twin, inv_twin, lift_twin) = twin_assembly(&dev, &tri_nodes, &inflow);
    let k_vs_host = row_difference(&dev.system, &k_twin, &full.system, &full.system_f64);
    let a_vs_host = row_difference(&dev.a, &a_twin, &full.a, &full.a.values);
    let inv_vs_host = max_rel(&inv_twin, &full.a.inverse_diagonal());
    eprintln!("twins vs host ({} covered elements, {parts} parts, {runs} of the mean form): K {k_vs_host:.1e}, A {a_vs_host:.1e}, 1/diag(A) {inv_vs_host:.1e}", pen.elements.len());
    assert!(k_vs_host < 1e-12 && a_vs_host < 3e-7 && inv_vs_host < 3e-7);
    // The particles' share of the eliminated inflow columns goes into the lift on the device;
    // without it the export's lift is the particle-free one.
    let lift_scale = full.inflow_lift.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let nv = dev.n_velocity;
    let lift = lift_twin.iter().zip(&full.inflow_lift[..nv]).map(|(x, y)| (x - y).abs() / lift_scale).fold(0.0, f32::max);
    assert!(dev.inflow_lift[nv..] == full.inflow_lift[nv..], "the pressure rows' lift has no particle share");
    let without = dev.inflow_lift.iter().zip(full.inflow_lift.iter()).map(|(x, y)| (x - y).abs() / lift_scale).fold(0.0, f32::max);
    assert!(without > 1e-2, "the particles' share of the lift is {without:.1e}: the test would not see it missing");
    // f₀'s velocity load (the buoyancy) is the device's (below); the rest is the host's.
    assert!(dev.rhs_fixed[..nv].iter().all(|&v| v == 0.0) && dev.rhs_fixed[nv..] == full.rhs_fixed[nv..]);
    eprintln!("exported right-hand side with the twins' share of the inflow lift: within {lift:.1e} ({without:.1e} without it)");
    assert!(lift < 1e-6);
    // Where the device covers the particles, the export lists none of them, only their count,
    // and the same particle-free lift.
    let text = common::SETTLING_20.replace("epsilon = 1.0e-2", "epsilon = 1.0e-4").replace("region = [0.02,", "region = [0.0,").replace("nx = 25", "nx = 50").replace("ny = 10", "ny = 20");
    let mut f = CpuFluid::new(Scene::from_str(&text, Path::new("settling.toml")).unwrap().problem).unwrap();
    step(&mut f, &mut StageTimes::default()).unwrap();
    (f.device_blocks, f.device_assembly, f.device_cover) = (true, true, true);
    let inflow_only = f.step_operators(2).unwrap();
    let listed = inflow_only.penalized.as_ref().unwrap();
    assert!(listed.covered == pen.elements.len() && listed.elements.is_empty() && listed.parts.is_empty());
    assert_eq!(inflow_only.inflow_lift, dev.inflow_lift);

    // The history's load: the host's operator on its compact points, the twins on seven points
    // per element, the same smooth history at each.
    assert!(dev.history_on_device && dev.trace_points.is_empty() && !full.history_on_device);
    let hist_host: Vec<[f32; 2]> = full.trace_points.iter().map(|&p| history_at(p)).collect();
    let h = &full.history_load;
    let load_host: Vec<f32> = (0..h.n_rows())
        .map(|r| (h.row_ptr[r]..h.row_ptr[r + 1]).map(|k| h.values[k as usize] as f64 * hist_host[h.col_idx[k as usize] as usize / 2][h.col_idx[k as usize] as usize % 2] as f64).sum::<f64>() as f32)
        .collect();
    let mass_local: Vec<f64> = (0..pen.elements.len()).flat_map(|s| penalized_mass(pen, s)).collect();
    let mesh_of = &host.space.mesh;
    let corners: Vec<f64> = mesh_of.triangles.iter().flat_map(|t| t.iter().flat_map(|&i| mesh_of.points[i])).collect();
    let areas: Vec<f64> = (0..mesh_of.triangles.len()).map(|t| mesh_of.area(t)).collect();
    let rule = rule_table();
    let pb = &host.problem;
    let history_tables = HistoryTables {
        rule: &rule,
        corners: &corners,
        areas: &areas,
        slot_of: &pen.slot_of,
        slot_density: &pen.density,
        mass_local: &mass_local,
        dirichlet,
        node_ptr: &node_ptr,
        node_elements: &node_elems,
        tri_nodes: &tri_nodes,
        n_nodes: nn,
        rho: pb.density,
        inv_dt: 1.0 / pb.dt,
        excess_scale: 1.0 / dev.mass_factor,
        gravity: pb.gravity,
    };
    let points_twin = history_points(&history_tables);
    let hist_twin: Vec<[f32; 2]> = points_twin.iter().map(|&p| history_at(p)).collect();
    let load_twin = history_load(&history_tables, &hist_twin);
    let relative = |a: &[f32], b: &[f32]| {
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        a.iter().zip(b).map(|(x, y)| (x - y).abs() / scale).fold(0.0, common::nan_max32)
    };
    let buoyancy_vs_host = relative(&history_load(&history_tables, &vec![[0.0; 2]; hist_twin.len()]), &full.rhs_fixed[..nv]);
    let with_f0: Vec<f32> = load_host.iter().zip(full.rhs_fixed.iter()).map(|(h, f)| h + f).collect();
    let load_vs_host = relative(&load_twin, &with_f0);
    eprintln!(
        "history load with buoyancy: twins ({} points) vs host ({} points) within {load_vs_host:.1e}; the buoyancy alone within {buoyancy_vs_host:.1e}",
        points_twin.len(),
        full.trace_points.len()
    );
    assert!(load_vs_host < 1e-6 && buoyancy_vs_host < 1e-6);

    let Some((gpu, k)) = common::f64_gpu_or_skip("penalized_local") else { return };
    // Once with K in one storage binding, once split over two (as on meshes above 2 GiB).
    let tri = gpu.upload("tri", &tri_nodes).unwrap();
    let mesh = PenalizedMesh::new(&gpu, &tri_nodes, nn, dirichlet, &inflow).unwrap();
    let assemble = |per_binding: usize| {
        let a = DeviceCsr::upload(&gpu, &dev.a.row_ptr, &dev.a.col_idx, &dev.a.values).unwrap();
        let system = DeviceSystem::upload(&gpu, &dev.system.row_ptr, &dev.system.col_idx, &dev.system_f64, per_binding).unwrap();
        let inv = gpu.upload("inv", &dev.a.inverse_diagonal()).unwrap();
        let lift_buf = gpu.upload("lift", &dev.inflow_lift[..dev.n_velocity]).unwrap();
        let targets = PenalizedTargets { system_row_ptr: &system.row_ptr, system_col_idx: &system.col_idx, system_values: &system.values, a: &a, inv_diag: &inv, lift: &lift_buf };
        let assembly = DevicePenalized::new(&gpu, &k, pen, &mesh, &tri, targets).unwrap();
        assembly.run(&gpu, &k);
        let read = (
            system.values.read(&gpu).unwrap(),
            gpu.read::<f32>(&a.values, a_twin.len()).unwrap(),
            gpu.read::<f32>(&inv, inv_twin.len()).unwrap(),
            gpu.read::<f32>(&lift_buf, lift_twin.len()).unwrap(),
        );
        (assembly.slots, system.values.split as usize, read)
    };
    let (slots, whole_split, (k_dev, a_dev, inv_dev, lift_dev)) = assemble(usize::MAX);
    let (_, half_split, split_read) = assemble(k_twin.len().div_ceil(2));
    assert!(whole_split == k_twin.len() && half_split < k_twin.len(), "splits {whole_split} and {half_split} of {}", k_twin.len());
    assert!(split_read == (k_dev.clone(), a_dev.clone(), inv_dev.clone(), lift_dev.clone()), "K split over two bindings assembles differently");
    assert_eq!(slots.count, pen.elements.len());
    assert!(lift_dev == lift_twin, "penalized_gather's share of the lift differs from its twin's");
    let k_vs_twin = k_dev.iter().zip(&k_twin).map(|(x, y)| (x - y).abs() / y.abs().max(f64::MIN_POSITIVE)).fold(0.0, pipeflow::compare::nan_max);
    let a_vs_twin = max_rel(&a_dev, &a_twin);
    let inv_vs_twin = max_rel(&inv_dev, &inv_twin);
    eprintln!(
        "kernels vs twins on `{}`: K {k_vs_twin:.1e}, A {a_vs_twin:.1e}, 1/diag(A) {inv_vs_twin:.1e}; K split at {half_split} of {} values: the same bit for bit",
        gpu.adapter.name,
        k_twin.len()
    );
    assert!(k_vs_twin < 1e-13 && a_vs_twin < 3e-7 && inv_vs_twin < 3e-7);

    let scales = HistoryScales { rho: pb.density, dt: pb.dt, mass_factor: dev.mass_factor, gravity: pb.gravity };
    let rhs_v = gpu.zeros("rhs v", 4 * nn as u64 * 2).unwrap();
    let dh = DeviceHistory::new(&gpu, &k, &HistoryMesh::new(&gpu, &host.space).unwrap(), &mesh, &slots, &tri, scales, &rhs_v).unwrap();
    let points_dev: Vec<[f32; 2]> = gpu.read(&dh.points, dh.n_points).unwrap();
    gpu.queue.write_buffer(&dh.history, 0, bytemuck::cast_slice(&hist_twin));
    pipeflow::gpu::ops::run(&gpu, &k, &[std::slice::from_ref(&dh.load)]);
    let load_dev: Vec<f32> = gpu.read(&rhs_v, 2 * nn).unwrap();
    let mass_dev: Vec<f64> = gpu.read(&slots.mass_local, mass_local.len()).unwrap();
    let load_vs_twin = relative(&load_dev, &load_twin);
    eprintln!("history kernels vs twins: points equal {}, excess mass equal {}, load within {load_vs_twin:.1e}", points_dev == points_twin, mass_dev == mass_local);
    assert!(points_dev == points_twin && mass_dev == mass_local && load_vs_twin < 1e-6);
}

/// The pointwise cut form (χ η_in on every point of a cut element, no runs) through the twins
/// gives the host's full assembly too.
#[test]
fn the_pointwise_cut_form_assembles_as_on_the_host() {
    let (full, tri_nodes, _) = operators_with(false, "epsilon = 1.0e-4\ncut_form = \"pointwise\"");
    let (dev, _, host) = operators_with(true, "epsilon = 1.0e-4\ncut_form = \"pointwise\"");
    let pen = dev.penalized.as_ref().unwrap();
    assert!(pen.parts.iter().all(|p| p.eta == 0.0) && pen.parts.iter().any(|p| p.excess > 0.0));
    let (k_twin, _, _, _) = twin_assembly(&dev, &tri_nodes, &host.inflow_values());
    let k_vs_host = row_difference(&dev.system, &k_twin, &full.system, &full.system_f64);
    eprintln!("pointwise cut form: twins vs host K {k_vs_host:.1e}");
    assert!(k_vs_host < 1e-12);
}

/// GPU steps that assemble the particles' share on the device (BDF1, then BDF2 with the
/// particle-free matrix split again) stay at the CPU's answer.
#[test]
fn the_gpu_particle_step_assembles_the_particles_share_on_the_device() {
    let Some((gpu, _)) = common::f64_gpu_or_skip("penalized_local") else { return };
    let scene = Scene::from_str(common::SETTLING_20, Path::new("settling.toml")).unwrap();
    let r = pipeflow::compare::compare(&scene, 3, gpu).unwrap();
    for s in &r.steps {
        eprintln!(
            "step {}: {} elements covered and assembled on the device, u within {:.1e}, positions within {:.1e} R, {} Uzawa / {} PCG iterations, {} read-backs",
            s.step, s.gpu_assembled_elements, s.u_rel_l2, s.pos_max_over_r, s.gpu_outer_iterations, s.gpu_inner_iterations, s.gpu_read_backs
        );
        // Convergence is read every few iterations, never inside one: a few reads per Uzawa
        // iteration (its inner solve's checks and its own), plus the step's.
        // Measured: 65, 54 and 50 for 21, 17 and 15 Uzawa iterations (71, 58 and 56 for 24, 19
        // and 18 before the Schur blocks).
        assert!(s.gpu_read_backs > 0 && s.gpu_read_backs as usize <= 4 * s.gpu_outer_iterations + 30, "{} read-backs for {} Uzawa iterations", s.gpu_read_backs, s.gpu_outer_iterations);
        assert!(s.gpu_assembled_elements > 0 && s.gpu_cover_place == "device", "{s:?}");
        assert!(s.u_rel_l2 < 1e-4 && s.gpu_relative_residual <= 1e-9, "{s:?}");
    }
}

/// With the f64 system split over two storage bindings (as pipe-10k's 3.0 GB must be), the GPU
/// particle steps are the same bit for bit: the assembly onto the split values and the refinement from them.
#[test]
fn a_system_split_over_two_bindings_steps_as_one() {
    use pipeflow::backend::Stages;
    use pipeflow::gpu::fluid::{GpuFluid, GpuSolverSettings};
    let Some((gpu, _)) = common::f64_gpu_or_skip("penalized_local") else { return };
    let scene = Scene::from_str(common::SETTLING_20, Path::new("settling.toml")).unwrap();
    let steps = |gpu, per_binding: Option<usize>| {
        let mut g = GpuFluid::new(scene.problem.clone(), gpu).unwrap();
        g.settings = GpuSolverSettings { system_binding_values: per_binding, ..Default::default() };
        for _ in 0..2 {
            step(&mut g, &mut StageTimes::default()).unwrap();
            assert!(g.last.on_device && g.last_penalized_elements > 0 && g.last_cover_on_device, "{}", g.solver_description());
        }
        g.sync_host().unwrap();
        let (first, nnz) = g.system_split().expect("refined on the device");
        assert_eq!(first, per_binding.map_or(nnz, |c| c.min(nnz)), "values in K's first binding");
        (g.fields().unwrap(), g.host().particles.iter().map(|p| p.x).collect::<Vec<_>>(), nnz, g.host().pattern.col_idx.len())
    };
    let (whole, whole_positions, nnz, pattern) = steps(gpu, None);
    // The device assembles where the whole pattern (K's bound) fits the two bindings.
    let cap = pattern.div_ceil(2);
    assert!(cap < nnz, "the cap {cap} splits K's {nnz} values");
    let (split, split_positions, _, _) = steps(gpu_or_skip().unwrap(), Some(cap));
    eprintln!(
        "2 GPU steps with K's {nnz} f64 values in one binding and split at {cap}: u equal {}, p equal {}, positions equal {}",
        whole.0 == split.0,
        whole.1 == split.1,
        whole_positions == split_positions
    );
    assert!(whole == split && whole_positions == split_positions);
}
