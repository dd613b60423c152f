//! The block-Jacobi blocks made on the device from its cover (shaders/cluster_tables.wgsl): the
//! clusters of covered elements, their free unknowns ordered along x and their bands, so the
//! host no longer clusters the covered elements (pipe-10k: 0.46 s of its share per table step,
//! `bench scale`). A cluster above the device's limits (MAX_NODES nodes, or more rows than the
//! caller's largest block) is left to the host, which splits it between whole bodies: `run`
//! says so from the summary, before the blocks are ordered. Beside them it marks the
//! particle vertices of the Cahouet–Chabard tables (the covered elements' pressure vertices),
//! so the host covers the particles for none of a table step's tables; and for the layout's
//! groups of its blocks each velocity unknown's group and row and each group's own rows
//! (shaders/dof_tables.wgsl), which the host neither computes, reads nor uploads: it lists the
//! groups from each block's start and band.

use super::cluster_tables_twins::{blocks_from, marked_vertices, ClusterTables, MAX_NODES};
use super::kernels::{Dispatch, Kernels};
use super::ops::{run, run_repeated, scan};
use super::pcg::DeviceBlocks;
use super::twins::BlockTables;
use super::Gpu;
use crate::cpu::Block;
use anyhow::{bail, ensure, Result};

/// label_spread dispatches between two reads of the `changed` flag.
const SPREAD_BATCH: usize = 8;

/// Uniform of cluster_tables.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Tables {
    n_slots: u32,
    n_nodes: u32,
    n_vertex_words: u32,
    n_vertices: u32,
}

/// Uniform of dof_tables.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Dofs {
    n_nodes: u32,
    rows: u32,
    pad: [u32; 2],
}

/// Uniform of dof_tables.wgsl's group_rows.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GroupRows {
    first_cluster: u32,
    first_row: u32,
    rows: u32,
    pad: u32,
}

/// Per cluster of the layout's `groups` (runs of consecutive clusters, in order): its group and
/// the row where that group starts.
pub fn cluster_groups(groups: &[BlockTables]) -> Vec<[u32; 2]> {
    let mut out = Vec::new();
    let mut first = 0u32;
    for (g, t) in groups.iter().enumerate() {
        out.extend(std::iter::repeat_n([g as u32, first], t.block_band.len()));
        first += t.rows() as u32;
    }
    out
}

/// What the kernels read that is fixed for a mesh and its Dirichlet rows.
pub struct TablesMesh<'a> {
    pub tri_nodes: &'a wgpu::Buffer,
    /// Pressure vertices (the first nodes).
    pub n_vertices: usize,
    /// Per velocity unknown whether it is a Dirichlet row (x unknowns, then y).
    pub dirichlet: &'a [bool],
    /// The nodes in order along x, and each node's place in it.
    pub place_node: &'a [u32],
    pub node_place: &'a [u32],
}

/// The structures (row pointers, columns) the kernels read: A's for the bands, B's for the
/// vertices' blocks.
pub struct Structures<'a> {
    pub a: (&'a wgpu::Buffer, &'a wgpu::Buffer),
    pub b: (&'a wgpu::Buffer, &'a wgpu::Buffer),
}

/// Per velocity node bit 0 (x) and bit 1 (y) where the unknown is free.
pub fn node_free(dirichlet: &[bool]) -> Vec<u32> {
    (0..dirichlet.len() / 2).map(|a| free_bits(dirichlet, a)).collect()
}

fn free_bits(dirichlet: &[bool], a: usize) -> u32 {
    let nn = dirichlet.len() / 2;
    u32::from(!dirichlet[a]) | (u32::from(!dirichlet[nn + a]) << 1)
}

/// The kernels' buffers: the mesh's, per node, and per slot (made again for more slots).
pub struct DeviceClusterTables {
    n_nodes: usize,
    tri_nodes: wgpu::Buffer,
    place_node: wgpu::Buffer,
    node_place: wgpu::Buffer,
    /// node_free's values, which the tables hold for.
    free: Vec<u32>,
    node_free: wgpu::Buffer,
    node_label: wgpu::Buffer,
    node_cluster: wgpu::Buffer,
    node_local: wgpu::Buffer,
    changed: wgpu::Buffer,
    summary: wgpu::Buffer,
    n_vertices: usize,
    vertex_bits: wgpu::Buffer,
    vertex_block: wgpu::Buffer,
    staging: wgpu::Buffer,
    slots: Option<SlotBuffers>,
    /// label_spread rounds of the last run (a multiple of the batch).
    pub rounds: usize,
}

/// Per slot (cluster) and per covered node, for up to `capacity` slots.
struct SlotBuffers {
    capacity: usize,
    slot_label: wgpu::Buffer,
    root_flag: wgpu::Buffer,
    cluster_index: wgpu::Buffer,
    cluster_nodes: wgpu::Buffer,
    cluster_rows: wgpu::Buffer,
    node_start: wgpu::Buffer,
    block_start: wgpu::Buffer,
    cluster_fill: wgpu::Buffer,
    block_band: wgpu::Buffer,
    cluster_places: wgpu::Buffer,
    block_dofs: wgpu::Buffer,
    row_block: wgpu::Buffer,
    row_local: wgpu::Buffer,
}

impl SlotBuffers {
    fn new(gpu: &Gpu, capacity: usize, n_nodes: usize) -> Result<SlotBuffers> {
        let per_slot = |name: &str, extra: usize| gpu.zeros(name, 4 * (capacity + extra) as u64);
        // A slot's element has six nodes; every covered node has at most two rows.
        let nodes = (6 * capacity).min(n_nodes) as u64;
        Ok(SlotBuffers {
            capacity,
            slot_label: per_slot("slot labels", 0)?,
            root_flag: per_slot("cluster roots", 0)?,
            cluster_index: per_slot("cluster index", 1)?,
            cluster_nodes: per_slot("cluster nodes", 0)?,
            cluster_rows: per_slot("cluster rows", 0)?,
            node_start: per_slot("cluster node starts", 1)?,
            block_start: per_slot("block starts", 1)?,
            cluster_fill: per_slot("cluster fill", 0)?,
            block_band: per_slot("block bands", 0)?,
            cluster_places: gpu.zeros("cluster places", 4 * nodes)?,
            block_dofs: gpu.zeros("block unknowns", 8 * nodes)?,
            row_block: gpu.zeros("row blocks", 8 * nodes)?,
            row_local: gpu.zeros("row locals", 8 * nodes)?,
        })
    }
}

impl DeviceClusterTables {
    pub fn new(gpu: &Gpu, mesh: &TablesMesh) -> Result<DeviceClusterTables> {
        gpu.outside_step(|| {
            let n_nodes = mesh.node_place.len();
            let per_node = |name: &str| gpu.zeros(name, 4 * n_nodes as u64);
            let free = node_free(mesh.dirichlet);
            Ok(DeviceClusterTables {
                n_nodes,
                tri_nodes: mesh.tri_nodes.clone(),
                place_node: gpu.upload("nodes along x", mesh.place_node)?,
                node_place: gpu.upload("node places", mesh.node_place)?,
                node_free: gpu.upload("free node unknowns", &free)?,
                free,
                node_label: per_node("node labels")?,
                node_cluster: per_node("node clusters")?,
                node_local: per_node("node locals")?,
                changed: gpu.zeros("labels changed", 4)?,
                summary: gpu.zeros("cluster summary", 32)?,
                n_vertices: mesh.n_vertices,
                vertex_bits: gpu.zeros("particle vertex bits", 4 * mesh.n_vertices.div_ceil(32).max(1) as u64)?,
                vertex_block: gpu.zeros("particle vertex blocks", 4 * mesh.n_vertices.max(1) as u64)?,
                staging: gpu.staging(32),
                slots: None,
                rounds: 0,
            })
        })
    }

    /// Whether these tables were made for these Dirichlet rows.
    pub fn holds(&self, dirichlet: &[bool]) -> bool {
        dirichlet.len() == 2 * self.free.len() && self.free.iter().enumerate().all(|(a, &f)| f == free_bits(dirichlet, a))
    }

    /// Marks the pressure vertices of the `n_slots` covered elements of `slot_elements` (in
    /// element order) that a particle holds some of (`slot_particle`), clusters those
    /// elements; where every cluster has at most MAX_NODES nodes and `max_rows` rows, orders
    /// them, writes their bands in `a`'s structure (row pointers, columns) and gives each
    /// marked vertex its block from `b`'s structure. Returns the summary: clusters,
    /// covered nodes, rows, the largest cluster's nodes and rows (the blocks are made only
    /// where `fits`).
    pub fn run(&mut self, gpu: &Gpu, k: &Kernels, (slot_elements, slot_particle): (&wgpu::Buffer, &wgpu::Buffer), n_slots: usize, structures: Structures, max_rows: usize) -> Result<[u32; 5]> {
        let Structures { a: (a_row_ptr, a_col_idx), b: (b_row_ptr, b_col_idx) } = structures;
        if self.slots.as_ref().is_none_or(|s| s.capacity < n_slots) {
            self.slots = None;
            self.slots = Some(gpu.outside_step(|| SlotBuffers::new(gpu, n_slots + n_slots / 4 + 64, self.n_nodes))?);
        }
        let s = self.slots.as_ref().expect("made above");
        let words = self.n_vertices.div_ceil(32);
        let uniform = gpu.uniform("cluster tables", &Tables { n_slots: n_slots as u32, n_nodes: self.n_nodes as u32, n_vertex_words: words as u32, n_vertices: self.n_vertices as u32 });
        let d = |entry: &'static str, items: usize, binds: &[(u32, &wgpu::Buffer)]| {
            let mut all = vec![(0, &uniform)];
            all.extend_from_slice(binds);
            Dispatch { entry, bind: k.bind(gpu, entry, &all), groups: k.groups(items as u32, 64) }
        };
        let nn = self.n_nodes;
        let start = [
            d(
                "tables_clear",
                nn.max(n_slots),
                &[
                    (9, &self.node_label),
                    (13, &self.node_cluster),
                    (20, &self.node_local),
                    (14, &s.cluster_nodes),
                    (15, &s.cluster_rows),
                    (18, &s.cluster_fill),
                    (24, &s.block_band),
                    (26, &self.vertex_bits),
                ],
            ),
            d("vertex_marks", n_slots, &[(1, slot_elements), (2, &self.tri_nodes), (26, &self.vertex_bits), (27, slot_particle)]),
            d("label_init", n_slots, &[(1, slot_elements), (2, &self.tri_nodes), (8, &s.slot_label), (9, &self.node_label)]),
        ];
        run(gpu, k, &[&start]);
        let spread = [d("label_spread", n_slots, &[(1, slot_elements), (2, &self.tri_nodes), (8, &s.slot_label), (9, &self.node_label), (10, &self.changed)])];
        // Each round with a change lowers a label, which starts at most n_slots above its end.
        let mut rounds = 0;
        loop {
            gpu.queue.write_buffer(&self.changed, 0, bytemuck::bytes_of(&0u32));
            run_repeated(gpu, k, &[&spread], SPREAD_BATCH);
            rounds += SPREAD_BATCH;
            if gpu.read_via::<u32>(&self.staging, &self.changed, 1)?[0] == 0 {
                break;
            }
            if rounds > n_slots + SPREAD_BATCH {
                bail!("the device's cluster labels did not settle in {rounds} rounds over {n_slots} covered elements");
            }
        }
        let mut count = vec![d("label_roots", n_slots, &[(8, &s.slot_label), (11, &s.root_flag)])];
        count.extend(scan(gpu, k, n_slots, &s.root_flag, &s.cluster_index)?);
        count.push(d(
            "node_clusters",
            nn,
            &[(5, &self.node_free), (8, &s.slot_label), (9, &self.node_label), (12, &s.cluster_index), (13, &self.node_cluster), (14, &s.cluster_nodes), (15, &s.cluster_rows)],
        ));
        count.extend(scan(gpu, k, n_slots, &s.cluster_nodes, &s.node_start)?);
        count.extend(scan(gpu, k, n_slots, &s.cluster_rows, &s.block_start)?);
        count.push(Dispatch {
            groups: (1, 1),
            ..d("tables_summary", 1, &[(12, &s.cluster_index), (14, &s.cluster_nodes), (15, &s.cluster_rows), (16, &s.node_start), (17, &s.block_start), (25, &self.summary)])
        });
        self.rounds = rounds;
        run(gpu, k, &[&count]);
        let summary: [u32; 5] = gpu.read_via::<u32>(&self.staging, &self.summary, 5)?.try_into().expect("five totals");
        if !fits(&summary, max_rows) {
            return Ok(summary);
        }
        let (clusters, rows) = (summary[0] as usize, summary[2] as usize);
        let order = [
            d("node_scatter", nn, &[(4, &self.node_place), (13, &self.node_cluster), (16, &s.node_start), (18, &s.cluster_fill), (19, &s.cluster_places)]),
            Dispatch {
                groups: k.groups(clusters as u32, 1),
                ..d(
                    "cluster_order",
                    1,
                    &[
                        (3, &self.place_node),
                        (5, &self.node_free),
                        (12, &s.cluster_index),
                        (16, &s.node_start),
                        (17, &s.block_start),
                        (19, &s.cluster_places),
                        (20, &self.node_local),
                        (21, &s.block_dofs),
                        (22, &s.row_block),
                        (23, &s.row_local),
                    ],
                )
            },
            d(
                "block_bands",
                rows,
                &[
                    (5, &self.node_free),
                    (6, a_row_ptr),
                    (7, a_col_idx),
                    (13, &self.node_cluster),
                    (20, &self.node_local),
                    (21, &s.block_dofs),
                    (22, &s.row_block),
                    (23, &s.row_local),
                    (24, &s.block_band),
                    (25, &self.summary),
                ],
            ),
            // The Schur blocks join the device's blocks: only where it makes them.
            d("vertex_owners", self.n_vertices, &[(5, &self.node_free), (13, &self.node_cluster), (26, &self.vertex_bits), (28, b_row_ptr), (29, b_col_idx), (30, &self.vertex_block)]),
        ];
        run(gpu, k, &[&order]);
        Ok(summary)
    }

    /// After a `run` whose summary fits: the blocks, in cluster order (their unknowns, starts
    /// and bands read back; no inverses).
    pub fn blocks(&self, gpu: &Gpu, summary: &[u32; 5]) -> Result<Vec<Block>> {
        let s = self.slots.as_ref().expect("run first");
        let (clusters, rows) = (summary[0] as usize, summary[2] as usize);
        Ok(blocks_from(&gpu.read(&s.block_start, clusters + 1)?, &gpu.read(&s.block_dofs, rows)?, &gpu.read(&s.block_band, clusters)?))
    }

    /// After a `run` whose summary fits: where each block's rows start (one more entry than
    /// blocks) and its half band, in cluster order (two integers per block read back).
    pub fn block_shape(&self, gpu: &Gpu, summary: &[u32; 5]) -> Result<(Vec<u32>, Vec<u32>)> {
        let s = self.slots.as_ref().expect("run first");
        let clusters = summary[0] as usize;
        Ok((gpu.read(&s.block_start, clusters + 1)?, gpu.read(&s.block_band, clusters)?))
    }

    /// After a `run` whose summary fits: the layout's groups of its blocks on the device
    /// (`BlockTables::shape_groups`: each group's per-block tables, and its first block and
    /// row in `first`), their per-row tables copied from the device's (group_rows), their per-block tables
    /// uploaded; no inverses, which the layout adds.
    pub fn group_blocks(&self, gpu: &Gpu, k: &Kernels, groups: &[BlockTables], first: &[[u32; 2]]) -> Result<Vec<DeviceBlocks>> {
        let s = self.slots.as_ref().expect("run first");
        let mut made = Vec::with_capacity(groups.len());
        let mut dispatches = Vec::with_capacity(groups.len());
        for (t, [first_cluster, first_row]) in groups.iter().zip(first) {
            let rows = t.rows();
            let per_row = |name: &str| gpu.zeros(name, 4 * rows.max(1) as u64);
            let d = DeviceBlocks {
                rows,
                row_block: per_row("row_block")?,
                row_local: per_row("row_local")?,
                block_start: gpu.upload("block_start", &t.block_start)?,
                block_entries: gpu.upload("block_entries", &t.block_entries)?,
                block_dofs: per_row("block_dofs")?,
                inverses: None,
                band: None,
            };
            let uniform = gpu.uniform("group rows", &GroupRows { first_cluster: *first_cluster, first_row: *first_row, rows: rows as u32, pad: 0 });
            let bind = k.bind(gpu, "group_rows", &[(2, &s.block_dofs), (3, &s.row_block), (7, &uniform), (8, &s.row_local), (9, &d.block_dofs), (10, &d.row_block), (11, &d.row_local)]);
            dispatches.push(Dispatch { entry: "group_rows", bind, groups: k.groups(rows as u32, 64) });
            made.push(d);
        }
        run(gpu, k, &[&dispatches]);
        Ok(made)
    }

    /// After a `run` whose summary fits, for the layout's `groups` of its blocks (in cluster
    /// order): per velocity unknown its group (NO_GROUP, DIRICHLET) and its row there, in new
    /// buffers (cluster::dof_tables' values).
    pub fn dof_tables(&self, gpu: &Gpu, k: &Kernels, summary: &[u32; 5], groups: &[BlockTables]) -> Result<(wgpu::Buffer, wgpu::Buffer)> {
        let s = self.slots.as_ref().expect("run first");
        let cluster_group = cluster_groups(groups);
        let rows: usize = groups.iter().map(BlockTables::rows).sum();
        ensure!(
            cluster_group.len() == summary[0] as usize && rows == summary[2] as usize,
            "the layout's groups hold {} blocks over {rows} rows where the device made {} over {}",
            cluster_group.len(),
            summary[0],
            summary[2]
        );
        let unknowns = 2 * self.n_nodes;
        let (dof_group, dof_row) = (gpu.zeros("dof group", 4 * unknowns as u64)?, gpu.zeros("dof row", 4 * unknowns as u64)?);
        let table = gpu.upload("cluster groups", &cluster_group)?;
        let uniform = gpu.uniform("dof tables", &Dofs { n_nodes: self.n_nodes as u32, rows: rows as u32, pad: [0; 2] });
        let d = |entry: &'static str, items: usize, binds: &[(u32, &wgpu::Buffer)]| {
            let mut all = vec![(0, &uniform), (5, &dof_group), (6, &dof_row)];
            all.extend_from_slice(binds);
            Dispatch { entry, bind: k.bind(gpu, entry, &all), groups: k.groups(items as u32, 64) }
        };
        run(gpu, k, &[&[d("dof_clear", unknowns, &[(1, &self.node_free)]), d("dof_scatter", rows, &[(2, &s.block_dofs), (3, &s.row_block), (4, &table)])]]);
        Ok((dof_group, dof_row))
    }

    /// After a `run`: the particle vertices, in increasing order (their bits read back, one
    /// per vertex).
    pub fn particle_vertices(&self, gpu: &Gpu) -> Result<Vec<u32>> {
        Ok(marked_vertices(&self.read_vertex_bits(gpu)?))
    }

    fn read_vertex_bits(&self, gpu: &Gpu) -> Result<Vec<u32>> {
        gpu.read(&self.vertex_bits, self.n_vertices.div_ceil(32))
    }

    /// After a `run` whose summary fits: each pressure vertex's block for its Schur block
    /// (NONE: none).
    pub fn vertex_blocks(&self, gpu: &Gpu) -> Result<Vec<u32>> {
        gpu.read(&self.vertex_block, self.n_vertices)
    }

    /// After a `run` over `n_slots` whose summary fits: everything the twins compare.
    pub fn read(&self, gpu: &Gpu, n_slots: usize, summary: &[u32; 5]) -> Result<ClusterTables> {
        let s = self.slots.as_ref().expect("run first");
        let (clusters, rows, nn) = (summary[0] as usize, summary[2] as usize, self.n_nodes);
        Ok(ClusterTables {
            slot_label: gpu.read(&s.slot_label, n_slots)?,
            node_cluster: gpu.read(&self.node_cluster, nn)?,
            node_start: gpu.read(&s.node_start, n_slots + 1)?,
            block_start: gpu.read(&s.block_start, n_slots + 1)?,
            node_local: gpu.read(&self.node_local, nn)?,
            block_dofs: gpu.read(&s.block_dofs, rows)?,
            row_block: gpu.read(&s.row_block, rows)?,
            row_local: gpu.read(&s.row_local, rows)?,
            block_band: gpu.read(&s.block_band, clusters)?,
            summary: *summary,
            vertex_bits: self.read_vertex_bits(gpu)?,
            vertex_block: self.vertex_blocks(gpu)?,
        })
    }
}

/// Whether the device made every cluster's block: each within MAX_NODES nodes and `max_rows`.
pub fn fits(summary: &[u32; 5], max_rows: usize) -> bool {
    summary[3] as usize <= MAX_NODES && summary[4] as usize <= max_rows
}
