//! The block-Jacobi blocks made on the device (cluster_tables.wgsl) against their CPU twins
//! (integer for integer), and the twins against the host's blocks (cpu/blocks.rs): the same
//! clusters in the same order, the same unknowns in the same order, the same bands; the
//! particle vertices they mark, with the blocks their Schur blocks join, against those of the
//! host's Cahouet–Chabard tables and block listing; and each unknown's group and row made from
//! them (dof_tables.wgsl) against the host's, with each group's own rows copied from them.

mod common;

use pipeflow::cpu::{Block, CpuFluid, MAX_BLOCK};
use pipeflow::gpu::cluster::{dof_tables, MAX_SCHUR_BLOCK};
use pipeflow::gpu::cluster_tables::{cluster_groups, fits, node_free, DeviceClusterTables, Structures, TablesMesh};
use pipeflow::gpu::cluster_tables_twins::{cluster_tables, dof_clear, dof_scatter, group_rows, marked_vertices, TablesInputs, NONE};
use pipeflow::gpu::cluster_twins::{pressure_blocks, pressure_blocks_of, vertex_blocks};
use pipeflow::gpu::twins::BlockTables;
use pipeflow::gpu::Kernels;
use pipeflow::scene::Scene;
use std::path::Path;

/// The 20 settling disks at 50×20 cells (some within an element of each other, so clusters
/// join disks), and two disks touching each other and the box's floor (Dirichlet nodes in the
/// cluster).
fn scenes() -> Vec<(&'static str, CpuFluid)> {
    let settling = common::SETTLING_20.replace("nx = 25", "nx = 50").replace("ny = 10", "ny = 20");
    [("settling", settling), ("contacts", common::CONTACTS.to_string())]
        .into_iter()
        .map(|(name, text)| (name, CpuFluid::new(Scene::from_str(&text, Path::new("tables.toml")).unwrap().problem).unwrap()))
        .collect()
}

/// The host's inputs: covered elements, element nodes, free unknowns, places, A's and B's
/// structures; and the export's Schur patch.
struct Inputs {
    slots: Vec<u32>,
    held: Vec<u32>,
    tri_nodes: Vec<u32>,
    dirichlet: Vec<bool>,
    free: Vec<u32>,
    a: pipeflow::cpu::Csr32,
    b: pipeflow::cpu::Csr32,
    patch: pipeflow::cpu::SchurPatch,
}

fn inputs(f: &mut CpuFluid) -> Inputs {
    f.device_blocks = true;
    let ops = f.step_operators(1).unwrap();
    let (a, _) = f.velocity_operator();
    let dirichlet = f.dirichlet_rows(f.t);
    Inputs {
        slots: f.cover.covered_elements().iter().map(|&t| t as u32).collect(),
        held: f.cover.covered_elements().iter().map(|&t| u32::from(f.cover.held(t, 0))).collect(),
        tri_nodes: f.space.elements.iter().flat_map(|e| e.iter().map(|&a| a as u32)).collect(),
        free: node_free(&dirichlet),
        dirichlet,
        a,
        b: (*ops.b).clone(),
        patch: ops.schur_patch.unwrap(),
    }
}

fn twin_inputs<'a>(f: &'a CpuFluid, i: &'a Inputs) -> TablesInputs<'a> {
    let (order, place) = f.nodes_along_x();
    TablesInputs {
        slot_elements: &i.slots,
        slot_particle: &i.held,
        tri_nodes: &i.tri_nodes,
        n_vertices: f.space.n_vertices,
        node_free: &i.free,
        node_place: place,
        place_node: order,
        a_row_ptr: &i.a.row_ptr,
        a_col_idx: &i.a.col_idx,
        b_row_ptr: &i.b.row_ptr,
        b_col_idx: &i.b.col_idx,
    }
}

fn same_blocks(name: &str, ours: &[Block], host: &[Block]) {
    assert_eq!(ours.len(), host.len(), "{name}: clusters");
    for (b, (x, y)) in ours.iter().zip(host).enumerate() {
        assert_eq!(x.dofs, y.dofs, "{name}: block {b}'s unknowns");
        assert_eq!(x.band, y.band, "{name}: block {b}'s band");
    }
}

#[test]
fn the_twins_make_the_hosts_blocks() {
    for (name, mut f) in scenes() {
        let i = inputs(&mut f);
        let tables = cluster_tables(&twin_inputs(&f, &i));
        let host = f.cluster_blocks(&i.dirichlet, &i.a);
        assert!(fits(&tables.summary, MAX_BLOCK), "{name}: {:?}", tables.summary);
        same_blocks(name, &tables.blocks(), &host);
        let joined = host.iter().map(|b| b.dofs.len()).max().unwrap();
        eprintln!("{name}: {} disks, {} covered elements, {} clusters, largest {joined} unknowns", f.particles.len(), i.slots.len(), host.len());
        // Not one block per disk: the clusters join disks (and the contacts' holds Dirichlet
        // nodes, which it leaves out).
        assert!(host.len() < f.particles.len(), "{name}: {} clusters of {} disks", host.len(), f.particles.len());
        assert!(i.slots.iter().any(|&t| f.space.elements[t as usize].iter().any(|&a| i.dirichlet[a])) || name == "settling");
        // The marked vertices are the export's particle vertices (where 1/ŝ goes), with the
        // pinned one, which the export leaves out.
        let patch = &i.patch;
        let exported: Vec<u32> = patch.mass_inverse.iter().map(|p| p[0]).collect();
        let marked: Vec<u32> = marked_vertices(&tables.vertex_bits).into_iter().filter(|&v| Some(v) != patch.pinned).collect();
        assert!(!exported.is_empty() && marked == exported, "{name}: {} marked vertices, {} exported", marked.len(), exported.len());
        // Their blocks are the listing's, in one group and in one per block, and so are the Schur blocks.
        for bytes in [u64::MAX, 4 * (host[0].dofs.len() as u64).pow(2) + 1] {
            let groups = BlockTables::groups(&host, bytes);
            let (dof_group, dof_row) = dof_tables(&groups, &i.dirichlet);
            let listed = vertex_blocks(&i.b, &exported, &groups, &dof_group, &dof_row);
            let ours: Vec<u32> = exported.iter().map(|&v| tables.vertex_block[v as usize]).collect();
            assert!(ours == listed && listed.iter().all(|&o| o != NONE), "{name}, {} group(s): the vertices' blocks", groups.len());
            let (x, y) = (pressure_blocks_of(&exported, &ours, MAX_SCHUR_BLOCK, usize::MAX), pressure_blocks(&i.b, &exported, &groups, &dof_group, &dof_row, MAX_SCHUR_BLOCK, usize::MAX));
            assert!(x.block_start == y.block_start && x.block_dofs == y.block_dofs && x.block_start.len() > 1, "{name}: the Schur blocks");
        }
        assert!((0..f.space.n_vertices).all(|v| (tables.vertex_block[v] == NONE) == (tables.vertex_bits[v / 32] & (1 << (v % 32)) == 0)), "{name}: a block for the marked vertices only");
    }
}

#[test]
fn the_device_tables_match_their_twins() {
    let Some(gpu) = common::gpu_or_skip() else { return };
    let k = Kernels::new(&gpu).unwrap();
    for (name, mut f) in scenes() {
        let i = inputs(&mut f);
        let twin = cluster_tables(&twin_inputs(&f, &i));
        let (order, place) = f.nodes_along_x();
        let (tri_nodes, row_ptr, col_idx) = (gpu.upload("tri nodes", &i.tri_nodes).unwrap(), gpu.upload("row ptr", &i.a.row_ptr).unwrap(), gpu.upload("col idx", &i.a.col_idx).unwrap());
        let b = (gpu.upload("b row ptr", &i.b.row_ptr).unwrap(), gpu.upload("b col idx", &i.b.col_idx).unwrap());
        let mesh = TablesMesh { tri_nodes: &tri_nodes, n_vertices: f.space.n_vertices, dirichlet: &i.dirichlet, place_node: order, node_place: place };
        let mut device = DeviceClusterTables::new(&gpu, &mesh).unwrap();
        let (slots, held) = (gpu.upload("slots", &i.slots).unwrap(), gpu.upload("held", &i.held).unwrap());
        // Twice: the second run starts from the first one's buffers, which it must clear.
        for _ in 0..2 {
            let summary = device.run(&gpu, &k, (&slots, &held), i.slots.len(), Structures { a: (&row_ptr, &col_idx), b: (&b.0, &b.1) }, MAX_BLOCK).unwrap();
            assert_eq!(summary, twin.summary, "{name}");
            assert_eq!(device.read(&gpu, i.slots.len(), &summary).unwrap(), twin, "{name}");
            same_blocks(name, &device.blocks(&gpu, &summary).unwrap(), &twin.blocks());
        }
        // Each unknown's group and row for the layout's groups of these blocks, in one group and
        // in one per block: the device's, the twins' and the host's are the same.
        let blocks = twin.blocks();
        for bytes in [u64::MAX, 4 * (blocks[0].dofs.len() as u64).pow(2) + 1] {
            let groups = BlockTables::groups(&blocks, bytes);
            let host = dof_tables(&groups, &i.dirichlet);
            let mut ours = dof_clear(&i.free);
            dof_scatter(&twin.block_dofs, &twin.row_block, &cluster_groups(&groups), &mut ours.0, &mut ours.1);
            assert!(ours == host, "{name}, {} group(s): the twins' unknown groups and rows", groups.len());
            let (group, row) = device.dof_tables(&gpu, &k, &twin.summary, &groups).unwrap();
            let n = i.dirichlet.len();
            assert!((gpu.read::<u32>(&group, n).unwrap(), gpu.read::<u32>(&row, n).unwrap()) == host, "{name}, {} group(s): the device's unknown groups and rows", groups.len());
            assert_eq!(host.0.iter().filter(|&&g| (g as usize) < groups.len()).count(), twin.summary[2] as usize, "{name}: an unknown in a group per row");
            assert!((bytes == u64::MAX || blocks.len() == 1) == (groups.len() == 1), "{name}: {} group(s) of {} blocks", groups.len(), blocks.len());
            // The same groups listed by the blocks' shape, their rows copied on the device
            // (group_rows): the groups' own tables.
            let (start, band) = device.block_shape(&gpu, &twin.summary).unwrap();
            let (shaped, first): (Vec<BlockTables>, Vec<[u32; 2]>) = BlockTables::shape_groups(&start, &band, bytes).into_iter().unzip();
            let made = device.group_blocks(&gpu, &k, &shaped, &first).unwrap();
            assert_eq!((shaped.len(), made.len()), (groups.len(), groups.len()), "{name}: groups by shape");
            for (g, ((t, d), &at)) in groups.iter().zip(&made).zip(&first).enumerate() {
                let rows = t.rows();
                let twin_rows = group_rows((&twin.block_dofs, &twin.row_block, &twin.row_local), at, rows);
                assert!(twin_rows == (t.block_dofs.clone(), t.row_block.clone(), t.row_local.clone()), "{name}, group {g}: the twin's rows");
                let read = |b: &wgpu::Buffer, n: usize| gpu.read::<u32>(b, n).unwrap();
                assert!((read(&d.block_dofs, rows), read(&d.row_block, rows), read(&d.row_local, rows)) == twin_rows, "{name}, group {g}: the device's rows");
                let n_blocks = t.block_band.len();
                assert!(read(&d.block_start, n_blocks + 1) == t.block_start && read(&d.block_entries, n_blocks + 1) == t.block_entries && d.rows == rows, "{name}, group {g}: the per-block tables");
            }
        }
        // Groups that are not the device's blocks are refused.
        let err = device.dof_tables(&gpu, &k, &twin.summary, &BlockTables::groups(&blocks[1..], u64::MAX)).expect_err("a block short");
        assert!(err.to_string().contains("the device made"), "{err}");
        // A cluster above the caller's block is left to the host: the summary says so.
        let largest = twin.summary[4] as usize;
        let summary = device.run(&gpu, &k, (&slots, &held), i.slots.len(), Structures { a: (&row_ptr, &col_idx), b: (&b.0, &b.1) }, largest - 1).unwrap();
        assert!(!fits(&summary, largest - 1) && summary == twin.summary, "{name}: {summary:?}");
    }
}

/// GPU steps of the 20 settling disks with the blocks made on the device, with the host's, and
/// with the device's limit below the largest cluster (the host makes them after the device's
/// summary): the same blocks, so the same iterations and the same fields, bit for bit. With the
/// device's blocks the host covers the particles only for the first export (before its layout
/// says the device makes the Laplacian): the later tables come from the device's cover.
#[test]
fn gpu_steps_with_the_device_blocks_are_those_with_the_hosts() {
    use pipeflow::backend::{step, StageTimes, Stages};
    let Some(gpu) = common::gpu_or_skip() else { return };
    let problem = Scene::from_str(common::SETTLING_20, Path::new("settling-20.toml")).unwrap().problem;
    let (mut runs, mut first) = (Vec::new(), Some(gpu));
    for (device_clusters, limit) in [(true, MAX_BLOCK), (false, MAX_BLOCK), (true, 100)] {
        let gpu = first.take().unwrap_or_else(|| common::gpu_or_skip().unwrap());
        let mut g = pipeflow::gpu::fluid::GpuFluid::new(problem.clone(), gpu).unwrap();
        (g.settings.device_clusters, g.settings.device_block_rows) = (device_clusters, limit);
        let mut iterations = Vec::new();
        for _ in 0..3 {
            step(&mut g, &mut StageTimes::default()).unwrap();
            iterations.push((g.last.outer_iterations, g.last.inner_iterations));
        }
        eprintln!(
            "device blocks {device_clusters}: made by the device at {} of {} table steps, the host covering at {}; iterations {iterations:?}",
            g.device_cluster_steps, g.table_exports, g.host_covers
        );
        let expected = match device_clusters && g.last_cover_on_device && limit == MAX_BLOCK {
            true => g.table_exports,
            false => 0,
        };
        assert!(limit == MAX_BLOCK || !g.last_cover_on_device || g.last_cluster_summary.is_some_and(|(s, _)| s[4] as usize > limit), "the device's summary came first");
        assert_eq!(g.device_cluster_steps, expected);
        let host_covers = if expected > 0 { 1 } else { g.table_exports };
        assert_eq!((g.table_exports, g.host_covers), (3, host_covers), "table steps, and those the host covered for");
        runs.push((g.fields().unwrap(), iterations, g.last_cover_on_device));
    }
    for other in &runs[1..] {
        assert_eq!(runs[0].1, other.1, "iterations");
        assert!(runs[0].0 == other.0, "the fields differ");
    }
    if common::on_ci() {
        assert!(runs[0].2, "CI's software adapter covers on the device");
    }
}
