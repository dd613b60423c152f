//! The Cahouet–Chabard Laplacian B D⁻¹ Bᵀ made on the device (laplacian.wgsl) against its CPU
//! twins, the twins against the host's export, and the GPU particle step that makes it from its
//! own cover, on the tests' 20 settling disks.

mod common;

use pipeflow::backend::{step, StageTimes, Stages};
use pipeflow::cpu::{CpuFluid, Csr32, StepOperators};
use pipeflow::gpu::fluid::GpuFluid;
use pipeflow::gpu::laplacian::{DeviceLaplacian, LaplacianTargets};
use pipeflow::gpu::laplacian_twins::{laplacian_inverse_mass, laplacian_rows, CoveredParts, MassTables};
use pipeflow::gpu::locate::MeshTables;
use pipeflow::gpu::ops::run;
use pipeflow::gpu::pcg::DeviceCsr;
use pipeflow::gpu::penalized::{PenalizedMesh, PenalizedSlots};
use pipeflow::gpu::penalized_twins::node_elements;
use pipeflow::scene::Scene;
use std::path::Path;

/// The 20 disks after one step, with the device's assembly's export flags.
fn settled() -> CpuFluid {
    let mut f = CpuFluid::new(Scene::from_str(common::SETTLING_20, Path::new("settling.toml")).unwrap().problem).unwrap();
    step(&mut f, &mut StageTimes::default()).unwrap();
    (f.device_blocks, f.device_assembly) = (true, true);
    f
}

/// The largest difference over the largest entry of `b`.
fn max_rel(a: &[f32], b: &[f32]) -> f64 {
    let scale = b.iter().map(|v| v.abs()).fold(0.0f32, f32::max) as f64;
    a.iter().zip(b).map(|(x, y)| (x - y).abs() as f64).fold(0.0, pipeflow::compare::nan_max) / scale
}

fn upload(gpu: &pipeflow::gpu::Gpu, m: &Csr32) -> DeviceCsr {
    DeviceCsr::upload(gpu, &m.row_ptr, &m.col_idx, &m.values).unwrap()
}

/// The kernels against their twins on the host's covered parts, and the twins against the
/// Laplacian the host's export computes from the same cover.
#[test]
fn the_device_laplacian_matches_its_twins_and_the_host_export() {
    let mut f = settled();
    f.device_laplacian = false;
    let host: StepOperators = f.step_operators(2).unwrap();
    f.device_laplacian = true;
    let ops = f.step_operators(2).unwrap();
    let tables = ops.laplacian_on_device.clone().expect("the export leaves the rows to the device");
    assert!(host.laplacian_on_device.is_none());
    let pen = ops.penalized.as_ref().expect("the device's assembly");
    assert!(!pen.elements.is_empty(), "the disks cover elements");
    let (structure, expected) = (ops.pressure_laplacian.as_ref().unwrap(), host.pressure_laplacian.as_ref().unwrap());
    assert_eq!((&structure.row_ptr, &structure.col_idx), (&expected.row_ptr, &expected.col_idx));
    // The particles change the Laplacian: the particle-free values sent for the structure are
    // far from the host's.
    assert!(max_rel(&structure.values, &expected.values) > 1e-2, "{}", max_rel(&structure.values, &expected.values));

    let nn = f.space.n_velocity_nodes();
    let mesh_tables = MeshTables::new(&f.space, f.locator());
    let dirichlet = &ops.schur_patch.as_ref().unwrap().dirichlet;
    let (node_ptr, node_list) = node_elements(&mesh_tables.tri_nodes, nn);
    let parts: Vec<f64> = pen.parts.iter().flat_map(|p| p.moments.iter().copied().chain([p.mass, p.excess, p.eta])).collect();
    let covered = CoveredParts { slot_of: &pen.slot_of, part_start: &pen.part_start, parts: &parts };
    let mass = MassTables { nodes: nn, dirichlet, node_ptr: &node_ptr, node_elements: &node_list, tri_nodes: &mesh_tables.tri_nodes };
    let twin_inverse = laplacian_inverse_mass(&mass, &tables.particle_free_mass, Some(&covered));
    let twin = laplacian_rows(structure, &ops.b, &ops.bt, dirichlet, &twin_inverse, tables.pinned);
    let twin_vs_host = max_rel(&twin, &expected.values);
    assert!(twin_vs_host < 1e-6, "twin against the host's export: {twin_vs_host:e}");

    let Some((gpu, k)) = common::f64_gpu_or_skip("laplacian_rows") else { return };
    let mesh = PenalizedMesh::new(&gpu, &mesh_tables.tri_nodes, nn, dirichlet, &f.inflow_values()).unwrap();
    let tri_nodes = gpu.upload("tri nodes", &mesh_tables.tri_nodes).unwrap();
    let slots = PenalizedSlots {
        count: pen.elements.len(),
        slot_of: gpu.upload("slot_of", &pen.slot_of).unwrap(),
        density: gpu.upload("density", &pen.density).unwrap(),
        mass_local: gpu.zeros("mass local", 8).unwrap(),
        parts: Some((gpu.upload("part_start", &pen.part_start).unwrap(), gpu.upload("parts", &pen.parts).unwrap())),
    };
    let (b, bt, laplacian) = (upload(&gpu, &ops.b), upload(&gpu, &ops.bt), upload(&gpu, structure));
    let maker = DeviceLaplacian::new(&gpu, &tables, 2 * nn).unwrap();
    assert!(maker.holds(&tables));
    run(&gpu, &k, &[&maker.dispatches(&gpu, &k, &mesh, &tri_nodes, &slots, LaplacianTargets { b: &b, bt: &bt, laplacian: &laplacian })]);
    let inverse: Vec<f64> = gpu.read(maker.inverse_mass(), 2 * nn).unwrap();
    assert!(inverse.iter().all(|v| v.is_finite()), "the inverse mass kernel wrote a non-finite value");
    let worst = inverse.iter().zip(&twin_inverse).map(|(a, b)| ((a - b) / b.abs().max(1e-300)).abs()).filter(|d| d.is_finite()).fold(0.0, f64::max);
    assert!(inverse.iter().zip(&twin_inverse).all(|(a, b)| (*a == 0.0) == (*b == 0.0)), "the same Dirichlet rows");
    assert!(worst < 1e-12, "inverse mass kernel against twin: {worst:e}");
    let values: Vec<f32> = gpu.read(&laplacian.values, structure.col_idx.len()).unwrap();
    let kernel_vs_twin = max_rel(&values, &twin);
    eprintln!("device Laplacian: kernel vs twin {kernel_vs_twin:.1e}, twin vs host export {twin_vs_host:.1e}");
    assert!(kernel_vs_twin < 1e-7, "rows kernel against twin: {kernel_vs_twin:e}");
}

/// The GPU step covers the disks itself and makes the Laplacian from that cover: it equals the
/// host's export from the host's cover at the same positions, and the step keeps the CPU's
/// answer with the same Uzawa count as with the host's Laplacian.
#[test]
fn the_gpu_step_makes_the_laplacian_from_its_own_cover() {
    let Some((gpu, _)) = common::f64_gpu_or_skip("laplacian_rows") else { return };
    let scene = Scene::from_str(common::SETTLING_20, Path::new("settling.toml")).unwrap();
    let mut dev = GpuFluid::new(scene.problem.clone(), gpu).unwrap();
    dev.begin_step().unwrap();
    assert!(dev.last_laplacian_on_device && dev.last_cover_on_device);
    let made = dev.laplacian_values().unwrap().expect("a Laplacian");
    let mut reference = CpuFluid::new(scene.problem.clone()).unwrap();
    let expected = reference.step_operators(1).unwrap().pressure_laplacian.unwrap();
    let difference = max_rel(&made, &expected.values);
    assert!(difference < 1e-6, "device cover's Laplacian against the host's: {difference:e}");

    let mut counts = Vec::new();
    for on_device in [true, false] {
        let gpu = common::gpu_or_skip().unwrap();
        let settings = pipeflow::gpu::fluid::GpuSolverSettings { device_laplacian: on_device, ..Default::default() };
        let r = pipeflow::compare::compare_with(&scene, 1, gpu, settings).unwrap();
        let s = &r.steps[0];
        eprintln!("Laplacian on the {}: {} Uzawa / {} PCG iterations, u within {:.1e}", if on_device { "device" } else { "host" }, s.gpu_outer_iterations, s.gpu_inner_iterations, s.u_rel_l2);
        assert!(s.u_rel_l2 < 1e-4 && s.gpu_relative_residual <= 1e-9, "{s:?}");
        counts.push(s.gpu_outer_iterations as i64);
    }
    assert!((counts[0] - counts[1]).abs() <= 2, "Uzawa iterations with the device's and the host's Laplacian: {counts:?}");
    eprintln!("device cover's Laplacian against the host's: {difference:.1e}");
}
