//! CPU twins of shaders/cluster_tables.wgsl and shaders/dof_tables.wgsl: the same outputs,
//! integer for integer (the kernels' atomics only change the order in which the same values
//! land).

use super::cluster_twins::{DIRICHLET, NO_GROUP};
use super::contact_twins::exclusive_scan;

pub const NONE: u32 = u32::MAX;
/// Nodes of the largest cluster the device orders (cluster_order's workgroup array).
pub const MAX_NODES: usize = 2048;

/// What the kernels read: the covered elements in element order (the cover's slots), the P2
/// nodes of every element (vertices first, numbered as the pressure vertices), the pressure
/// vertices' count, each node's free unknowns (bit 0: x, bit 1: y), the nodes' places along x
/// and its inverse, and A's and B's structures.
pub struct TablesInputs<'a> {
    pub slot_elements: &'a [u32],
    /// Per slot: 1 where a particle holds some of the element (χ > 0 somewhere in it).
    pub slot_particle: &'a [u32],
    pub tri_nodes: &'a [u32],
    pub n_vertices: usize,
    pub node_free: &'a [u32],
    pub node_place: &'a [u32],
    pub place_node: &'a [u32],
    pub a_row_ptr: &'a [u32],
    pub a_col_idx: &'a [u32],
    pub b_row_ptr: &'a [u32],
    pub b_col_idx: &'a [u32],
}

impl TablesInputs<'_> {
    pub fn n_nodes(&self) -> usize {
        self.node_free.len()
    }
}

/// What they write that the blocks are read from (the counts per cluster are internal).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ClusterTables {
    pub slot_label: Vec<u32>,
    pub node_cluster: Vec<u32>,
    pub node_start: Vec<u32>,
    pub block_start: Vec<u32>,
    pub node_local: Vec<u32>,
    pub block_dofs: Vec<u32>,
    pub row_block: Vec<u32>,
    pub row_local: Vec<u32>,
    pub block_band: Vec<u32>,
    /// Clusters, covered nodes, rows, the largest cluster's nodes and its rows.
    pub summary: [u32; 5],
    /// vertex_marks' bits, and vertex_owners' block per pressure vertex.
    pub vertex_bits: Vec<u32>,
    pub vertex_block: Vec<u32>,
}

impl ClusterTables {
    /// The blocks (without inverses), in cluster order.
    pub fn blocks(&self) -> Vec<crate::cpu::Block> {
        let clusters = self.summary[0] as usize;
        blocks_from(&self.block_start[..=clusters], &self.block_dofs, &self.block_band[..clusters])
    }
}

/// The blocks (without inverses) from their starts (one past the last too), unknowns and bands.
pub fn blocks_from(start: &[u32], dofs: &[u32], band: &[u32]) -> Vec<crate::cpu::Block> {
    band.iter().enumerate().map(|(c, &band)| crate::cpu::Block { dofs: dofs[start[c] as usize..start[c + 1] as usize].to_vec(), band, inverse: Vec::new() }).collect()
}

/// label_init then label_spread to its fixed point: each slot's label is its cluster's first
/// slot, and so is each covered node's (NONE elsewhere).
pub fn label_spread(slot_elements: &[u32], tri_nodes: &[u32], n_nodes: usize) -> (Vec<u32>, Vec<u32>) {
    fn root(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            p[x as usize] = p[p[x as usize] as usize];
            x = p[x as usize];
        }
        x
    }
    let mut parent: Vec<u32> = (0..slot_elements.len() as u32).collect();
    let mut first_slot = vec![NONE; n_nodes];
    for (s, &t) in slot_elements.iter().enumerate() {
        for &a in &tri_nodes[6 * t as usize..6 * t as usize + 6] {
            match first_slot[a as usize] {
                NONE => first_slot[a as usize] = s as u32,
                o => {
                    // The smaller root stays the root: roots are the clusters' first slots.
                    let (ra, rb) = (root(&mut parent, o), root(&mut parent, s as u32));
                    parent[ra.max(rb) as usize] = ra.min(rb);
                }
            }
        }
    }
    let slot_label: Vec<u32> = (0..slot_elements.len() as u32).map(|s| root(&mut parent, s)).collect();
    let node_label = first_slot.iter().map(|&s| if s == NONE { NONE } else { slot_label[s as usize] }).collect();
    (slot_label, node_label)
}

/// Bit v % 32 of word v / 32 where pressure vertex v is a vertex of a covered element a
/// particle holds some of.
pub fn vertex_marks(slot_elements: &[u32], slot_particle: &[u32], tri_nodes: &[u32], n_vertices: usize) -> Vec<u32> {
    let mut bits = vec![0u32; n_vertices.div_ceil(32)];
    for (&t, _) in slot_elements.iter().zip(slot_particle).filter(|(_, &held)| held != 0) {
        for &v in &tri_nodes[6 * t as usize..6 * t as usize + 3] {
            bits[v as usize / 32] |= 1 << (v % 32);
        }
    }
    bits
}

/// The vertices whose bits are set, in increasing order.
pub fn marked_vertices(bits: &[u32]) -> Vec<u32> {
    bits.iter().enumerate().flat_map(|(w, &b)| (0..32u32).filter(move |i| b & (1 << i) != 0).map(move |i| 32 * w as u32 + i)).collect()
}

/// Per pressure vertex, a marked one's block: the most frequent cluster among its B row's
/// unknowns that are in one (ties: the smallest); NONE elsewhere.
pub fn vertex_owners(inp: &TablesInputs, node_cluster: &[u32], vertex_bits: &[u32]) -> Vec<u32> {
    let nn = inp.n_nodes();
    let block = |k: u32| {
        let a = k as usize % nn;
        if inp.node_free[a] & (1 << (k as usize / nn)) == 0 {
            NONE
        } else {
            node_cluster[a]
        }
    };
    let mut keys = Vec::new();
    (0..inp.n_vertices)
        .map(|i| {
            if vertex_bits[i / 32] & (1 << (i % 32)) == 0 {
                return NONE;
            }
            keys.clear();
            keys.extend(inp.b_col_idx[inp.b_row_ptr[i] as usize..inp.b_row_ptr[i + 1] as usize].iter().map(|&k| block(k)).filter(|&c| c != NONE));
            super::cluster_twins::most_common(&mut keys).unwrap_or(NONE)
        })
        .collect()
}

pub fn label_roots(slot_label: &[u32]) -> Vec<u32> {
    slot_label.iter().enumerate().map(|(s, &l)| u32::from(l == s as u32)).collect()
}

/// Each covered node's cluster, and per cluster slot its nodes and rows (zero past the last).
pub fn node_clusters(node_label: &[u32], slot_label: &[u32], cluster_index: &[u32], node_free: &[u32]) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
    let mut node_cluster = vec![NONE; node_label.len()];
    let (mut nodes, mut rows) = (vec![0u32; slot_label.len()], vec![0u32; slot_label.len()]);
    for (a, &l) in node_label.iter().enumerate() {
        if l != NONE {
            let c = cluster_index[slot_label[l as usize] as usize];
            node_cluster[a] = c;
            nodes[c as usize] += 1;
            rows[c as usize] += (node_free[a] & 3).count_ones();
        }
    }
    (node_cluster, nodes, rows)
}

/// node_scatter then cluster_order: per cluster (within MAX_NODES) its nodes by place, their
/// free unknowns numbered in that order (x before y); writes node_local and the row tables.
pub fn cluster_order(inp: &TablesInputs, node_cluster: &[u32], node_start: &[u32], block_start: &[u32], n_clusters: usize) -> (Vec<u32>, Vec<u32>, Vec<u32>, Vec<u32>) {
    let nn = inp.n_nodes();
    let mut places: Vec<Vec<u32>> = vec![Vec::new(); n_clusters];
    for a in 0..nn {
        if node_cluster[a] != NONE {
            places[node_cluster[a] as usize].push(inp.node_place[a]);
        }
    }
    let rows = block_start[n_clusters] as usize;
    let mut node_local = vec![0u32; nn];
    let (mut dofs, mut row_block, mut row_local) = (vec![0u32; rows], vec![0u32; rows], vec![0u32; rows]);
    for (c, mut keys) in places.into_iter().enumerate() {
        if keys.len() > MAX_NODES {
            continue;
        }
        assert_eq!(keys.len(), (node_start[c + 1] - node_start[c]) as usize);
        keys.sort_unstable();
        let mut local = 0u32;
        for k in keys {
            let a = inp.place_node[k as usize];
            node_local[a as usize] = local;
            for comp in 0..2 {
                if inp.node_free[a as usize] & (1 << comp) != 0 {
                    let q = (block_start[c] + local) as usize;
                    (dofs[q], row_block[q], row_local[q]) = (a + comp * nn as u32, c as u32, local);
                    local += 1;
                }
            }
        }
    }
    (node_local, dofs, row_block, row_local)
}

/// The half band of A on each block (super::cluster_twins::block_band's, from the tables).
pub fn block_bands(inp: &TablesInputs, node_cluster: &[u32], node_local: &[u32], block_dofs: &[u32], row_block: &[u32], row_local: &[u32], n_clusters: usize) -> Vec<u32> {
    let nn = inp.n_nodes() as u32;
    let mut band = vec![0u32; n_clusters];
    for q in 0..block_dofs.len() {
        let (d, b, i) = (block_dofs[q] as usize, row_block[q], row_local[q]);
        for &col in &inp.a_col_idx[inp.a_row_ptr[d] as usize..inp.a_row_ptr[d + 1] as usize] {
            let (comp, a) = (col / nn, (col % nn) as usize);
            let free = inp.node_free[a];
            if node_cluster[a] == b && free & (1 << comp) != 0 {
                let j = node_local[a] + u32::from(comp == 1 && free & 1 != 0);
                if j <= i {
                    band[b as usize] = band[b as usize].max(i - j);
                }
            }
        }
    }
    band
}

pub fn tables_summary(cluster_nodes: &[u32], cluster_rows: &[u32], node_start: &[u32], block_start: &[u32], n_clusters: usize) -> [u32; 5] {
    let n = cluster_nodes.len();
    let largest = |v: &[u32]| v[..n_clusters].iter().copied().max().unwrap_or(0);
    [n_clusters as u32, node_start[n], block_start[n], largest(cluster_nodes), largest(cluster_rows)]
}

/// The whole chain, as the device runs it (the bands only where every cluster was ordered).
pub fn cluster_tables(inp: &TablesInputs) -> ClusterTables {
    let (slot_label, node_label) = label_spread(inp.slot_elements, inp.tri_nodes, inp.n_nodes());
    let cluster_index = exclusive_scan(&label_roots(&slot_label));
    let n_clusters = *cluster_index.last().expect("a scan ends with its total") as usize;
    let (node_cluster, cluster_nodes, cluster_rows) = node_clusters(&node_label, &slot_label, &cluster_index, inp.node_free);
    let (node_start, block_start) = (exclusive_scan(&cluster_nodes), exclusive_scan(&cluster_rows));
    let summary = tables_summary(&cluster_nodes, &cluster_rows, &node_start, &block_start, n_clusters);
    let (node_local, block_dofs, row_block, row_local) = cluster_order(inp, &node_cluster, &node_start, &block_start, n_clusters);
    let block_band = match summary[3] as usize <= MAX_NODES {
        true => block_bands(inp, &node_cluster, &node_local, &block_dofs, &row_block, &row_local, n_clusters),
        false => vec![0; n_clusters],
    };
    let vertex_bits = vertex_marks(inp.slot_elements, inp.slot_particle, inp.tri_nodes, inp.n_vertices);
    let vertex_block = vertex_owners(inp, &node_cluster, &vertex_bits);
    ClusterTables { slot_label, node_cluster, node_start, block_start, node_local, block_dofs, row_block, row_local, block_band, summary, vertex_bits, vertex_block }
}

/// dof_clear: per velocity unknown (x unknowns, then y) NO_GROUP where it is free, DIRICHLET
/// where not, row 0.
pub fn dof_clear(node_free: &[u32]) -> (Vec<u32>, Vec<u32>) {
    let nn = node_free.len();
    let group = (0..2 * nn).map(|k| if node_free[k % nn] & (1 << (k / nn)) != 0 { NO_GROUP } else { DIRICHLET }).collect();
    (group, vec![0; 2 * nn])
}

/// group_rows: one group's per-row tables (unknowns, blocks, places in the blocks) from the
/// device's, whose rows `first_row..first_row + rows` and clusters from `first_cluster` on it
/// holds.
pub fn group_rows((block_dofs, row_block, row_local): (&[u32], &[u32], &[u32]), [first_cluster, first_row]: [u32; 2], rows: usize) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
    let run = first_row as usize..first_row as usize + rows;
    (block_dofs[run.clone()].to_vec(), row_block[run.clone()].iter().map(|&c| c - first_cluster).collect(), row_local[run].to_vec())
}

/// dof_scatter: each row's unknown gets its cluster's group and its row there
/// (`cluster_group`: per cluster its group and the row where the group starts).
pub fn dof_scatter(block_dofs: &[u32], row_block: &[u32], cluster_group: &[[u32; 2]], dof_group: &mut [u32], dof_row: &mut [u32]) {
    for (q, (&d, &c)) in block_dofs.iter().zip(row_block).enumerate() {
        let [group, first] = cluster_group[c as usize];
        dof_group[d as usize] = group;
        dof_row[d as usize] = q as u32 - first;
    }
}
