// The block-Jacobi blocks' tables from the covered elements, on the device (DESIGN.md §3):
// connected clusters of covered elements (sharing a P2 node), each cluster's free velocity
// unknowns ordered along x (both components per node), and the half band of A on them. The
// same blocks as the host's (cpu/blocks.rs) for clusters within the device's limits; the
// host splits larger ones. Integers only: every output is exact and deterministic, whatever
// order the atomics land in. CPU twins: gpu::cluster_tables_twins.
//
// Clusters by label propagation: each covered element (a slot of the cover's list, in element
// order) starts labelled with its slot; a spread lowers each slot's label to the least label of
// its nodes (and that label's own label), and each node's to its slots'. At the fixed point
// every slot of a cluster holds the cluster's first slot; clusters are numbered in that order,
// the host's order.
//
// Beside the blocks, the particle vertices of the Cahouet–Chabard tables: the pressure
// vertices of the covered elements a particle holds some of (vertex_marks), one bit each; and
// the block each one's Schur block joins (vertex_owners): the block holding most of its B
// row's unknowns, ties to the first (gpu::cluster_twins::pressure_blocks).

struct Tables {
    n_slots: u32,
    n_nodes: u32,
    // Words of the vertex bits (32 pressure vertices each), and the pressure vertices.
    n_vertex_words: u32,
    n_vertices: u32,
}

const NONE: u32 = 0xffffffffu;
// Nodes of the largest cluster ordered here: its places fill one workgroup's array.
const MAX_NODES: u32 = 2048u;

@group(0) @binding(0) var<uniform> tp: Tables;
@group(0) @binding(1) var<storage, read> slot_elements: array<u32>;
@group(0) @binding(2) var<storage, read> tri_nodes: array<u32>;
@group(0) @binding(3) var<storage, read> place_node: array<u32>;
@group(0) @binding(4) var<storage, read> node_place: array<u32>;
// Per node: bit 0 its x unknown is free (not Dirichlet), bit 1 its y unknown.
@group(0) @binding(5) var<storage, read> node_free: array<u32>;
@group(0) @binding(6) var<storage, read> a_row_ptr: array<u32>;
@group(0) @binding(7) var<storage, read> a_col_idx: array<u32>;
@group(0) @binding(8) var<storage, read_write> slot_label: array<atomic<u32>>;
@group(0) @binding(9) var<storage, read_write> node_label: array<atomic<u32>>;
@group(0) @binding(10) var<storage, read_write> changed: array<atomic<u32>>;
@group(0) @binding(11) var<storage, read_write> root_flag: array<u32>;
@group(0) @binding(12) var<storage, read> cluster_index: array<u32>;
@group(0) @binding(13) var<storage, read_write> node_cluster: array<u32>;
@group(0) @binding(14) var<storage, read_write> cluster_nodes: array<atomic<u32>>;
@group(0) @binding(15) var<storage, read_write> cluster_rows: array<atomic<u32>>;
@group(0) @binding(16) var<storage, read> node_start: array<u32>;
@group(0) @binding(17) var<storage, read> block_start: array<u32>;
@group(0) @binding(18) var<storage, read_write> cluster_fill: array<atomic<u32>>;
@group(0) @binding(19) var<storage, read_write> cluster_places: array<u32>;
@group(0) @binding(20) var<storage, read_write> node_local: array<u32>;
@group(0) @binding(21) var<storage, read_write> block_dofs: array<u32>;
@group(0) @binding(22) var<storage, read_write> row_block: array<u32>;
@group(0) @binding(23) var<storage, read_write> row_local: array<u32>;
@group(0) @binding(24) var<storage, read_write> block_band: array<atomic<u32>>;
// [clusters, covered nodes, rows, largest cluster's nodes, its rows]
@group(0) @binding(25) var<storage, read_write> summary: array<u32>;
// Bit v % 32 of word v / 32: pressure vertex v is a vertex of a covered element.
@group(0) @binding(26) var<storage, read_write> vertex_bits: array<atomic<u32>>;
// Per slot: whether a particle holds some of the element (the cover's slot_particle).
@group(0) @binding(27) var<storage, read> slot_particle: array<u32>;
// B's structure (pressure rows, velocity unknowns as columns), and per pressure vertex the
// block its Schur block joins (vertex_owners).
@group(0) @binding(28) var<storage, read> b_row_ptr: array<u32>;
@group(0) @binding(29) var<storage, read> b_col_idx: array<u32>;
@group(0) @binding(30) var<storage, read_write> vertex_block: array<u32>;

var<workgroup> keys: array<u32, 2048>;
var<workgroup> sums: array<u32, 256>;
var<workgroup> shared_count: u32;

@compute @workgroup_size(64)
fn tables_clear(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i < tp.n_nodes) {
        atomicStore(&node_label[i], NONE);
        node_cluster[i] = NONE;
        node_local[i] = 0u;
    }
    if (i < tp.n_slots) {
        atomicStore(&cluster_nodes[i], 0u);
        atomicStore(&cluster_rows[i], 0u);
        atomicStore(&cluster_fill[i], 0u);
        atomicStore(&block_band[i], 0u);
    }
    if (i < tp.n_vertex_words) {
        atomicStore(&vertex_bits[i], 0u);
    }
}

@compute @workgroup_size(64)
fn label_init(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let s = index(g, w);
    if (s >= tp.n_slots) {
        return;
    }
    atomicStore(&slot_label[s], s);
    let t = slot_elements[s];
    for (var a = 0u; a < 6u; a++) {
        atomicMin(&node_label[tri_nodes[6u * t + a]], s);
    }
}

// The three vertices (its first three nodes, numbered as pressure vertices) of a covered
// element a particle holds some of.
@compute @workgroup_size(64)
fn vertex_marks(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let s = index(g, w);
    if (s >= tp.n_slots || slot_particle[s] == 0u) {
        return;
    }
    let t = slot_elements[s];
    for (var a = 0u; a < 3u; a++) {
        let v = tri_nodes[6u * t + a];
        atomicOr(&vertex_bits[v / 32u], 1u << (v % 32u));
    }
}

@compute @workgroup_size(64)
fn label_spread(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let s = index(g, w);
    if (s >= tp.n_slots) {
        return;
    }
    let t = slot_elements[s];
    var m = atomicLoad(&slot_label[s]);
    for (var a = 0u; a < 6u; a++) {
        m = min(m, atomicLoad(&node_label[tri_nodes[6u * t + a]]));
    }
    // A label is a slot of the same cluster: its own label is as good, and often far less.
    m = min(m, atomicLoad(&slot_label[m]));
    var lowered = atomicMin(&slot_label[s], m) > m;
    for (var a = 0u; a < 6u; a++) {
        lowered = (atomicMin(&node_label[tri_nodes[6u * t + a]], m) > m) || lowered;
    }
    if (lowered) {
        atomicStore(&changed[0], 1u);
    }
}

@compute @workgroup_size(64)
fn label_roots(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let s = index(g, w);
    if (s >= tp.n_slots) {
        return;
    }
    root_flag[s] = u32(atomicLoad(&slot_label[s]) == s);
}

// Each covered node's cluster, and each cluster's nodes and free unknowns (its rows).
@compute @workgroup_size(64)
fn node_clusters(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let a = index(g, w);
    if (a >= tp.n_nodes) {
        return;
    }
    let l = atomicLoad(&node_label[a]);
    if (l == NONE) {
        return;
    }
    let c = cluster_index[atomicLoad(&slot_label[l])];
    node_cluster[a] = c;
    atomicAdd(&cluster_nodes[c], 1u);
    atomicAdd(&cluster_rows[c], countOneBits(node_free[a] & 3u));
}

// The nodes' places along x in their cluster's run, in any order (cluster_order sorts them).
@compute @workgroup_size(64)
fn node_scatter(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let a = index(g, w);
    if (a >= tp.n_nodes) {
        return;
    }
    let c = node_cluster[a];
    if (c == NONE) {
        return;
    }
    cluster_places[node_start[c] + atomicAdd(&cluster_fill[c], 1u)] = node_place[a];
}

// One workgroup per cluster: its places sorted (bitonic, in workgroup memory), then its free
// unknowns numbered in that order, x before y per node. Larger clusters are left to the host.
@compute @workgroup_size(256)
fn cluster_order(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>, @builtin(local_invocation_id) l: vec3<u32>) {
    let c = wg.x + wg.y * nw.x;
    if (l.x == 0u) {
        var count = 0u;
        if (c < cluster_index[tp.n_slots]) {
            count = node_start[c + 1u] - node_start[c];
        }
        shared_count = select(count, 0u, count > MAX_NODES);
    }
    let count = workgroupUniformLoad(&shared_count);
    if (count == 0u) {
        return;
    }
    var size = 1u;
    while (size < count) {
        size = size << 1u;
    }
    let first = node_start[c];
    for (var i = l.x; i < size; i += 256u) {
        keys[i] = select(NONE, cluster_places[first + i], i < count);
    }
    for (var k = 2u; k <= size; k = k << 1u) {
        for (var j = k >> 1u; j > 0u; j = j >> 1u) {
            workgroupBarrier();
            for (var i = l.x; i < size; i += 256u) {
                let p = i ^ j;
                if (p > i) {
                    let ascending = (i & k) == 0u;
                    let x = keys[i];
                    let y = keys[p];
                    if ((x > y) == ascending) {
                        keys[i] = y;
                        keys[p] = x;
                    }
                }
            }
        }
    }
    workgroupBarrier();
    // Each lane numbers a run of nodes; the runs' row counts are scanned by lane 0.
    let per = (count + 255u) / 256u;
    let start = min(l.x * per, count);
    let end = min(start + per, count);
    var rows = 0u;
    for (var i = start; i < end; i++) {
        rows += countOneBits(node_free[place_node[keys[i]]] & 3u);
    }
    sums[l.x] = rows;
    workgroupBarrier();
    if (l.x == 0u) {
        var total = 0u;
        for (var i = 0u; i < 256u; i++) {
            let r = sums[i];
            sums[i] = total;
            total += r;
        }
    }
    workgroupBarrier();
    let base = block_start[c];
    var local = sums[l.x];
    for (var i = start; i < end; i++) {
        let a = place_node[keys[i]];
        let free = node_free[a];
        node_local[a] = local;
        for (var comp = 0u; comp < 2u; comp++) {
            if ((free & (1u << comp)) != 0u) {
                block_dofs[base + local] = a + comp * tp.n_nodes;
                row_block[base + local] = c;
                row_local[base + local] = local;
                local++;
            }
        }
    }
}

// The half band of A on each block: the largest i − j over its entries A_ij, j ≤ i, with both
// unknowns in the block (one invocation per row, an integer atomicMax per block).
@compute @workgroup_size(64)
fn block_bands(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let q = index(g, w);
    if (q >= summary[2]) {
        return;
    }
    let d = block_dofs[q];
    let b = row_block[q];
    let i = row_local[q];
    var band = 0u;
    for (var e = a_row_ptr[d]; e < a_row_ptr[d + 1u]; e++) {
        let col = a_col_idx[e];
        let comp = col / tp.n_nodes;
        let a = col - comp * tp.n_nodes;
        let free = node_free[a];
        if (node_cluster[a] == b && (free & (1u << comp)) != 0u) {
            let j = node_local[a] + select(0u, 1u, comp == 1u && (free & 1u) != 0u);
            if (j <= i) {
                band = max(band, i - j);
            }
        }
    }
    atomicMax(&block_band[b], band);
}

// One workgroup: the totals and the largest cluster, for the host's allocations and checks.
@compute @workgroup_size(256)
fn tables_summary(@builtin(local_invocation_id) l: vec3<u32>) {
    let clusters = cluster_index[tp.n_slots];
    var nodes = 0u;
    var rows = 0u;
    for (var c = l.x; c < clusters; c += 256u) {
        nodes = max(nodes, atomicLoad(&cluster_nodes[c]));
        rows = max(rows, atomicLoad(&cluster_rows[c]));
    }
    keys[l.x] = nodes;
    keys[256u + l.x] = rows;
    for (var half = 128u; half > 0u; half = half >> 1u) {
        workgroupBarrier();
        if (l.x < half) {
            keys[l.x] = max(keys[l.x], keys[l.x + half]);
            keys[256u + l.x] = max(keys[256u + l.x], keys[256u + l.x + half]);
        }
    }
    workgroupBarrier();
    if (l.x == 0u) {
        summary[0] = clusters;
        summary[1] = node_start[tp.n_slots];
        summary[2] = block_start[tp.n_slots];
        summary[3] = keys[0];
        summary[4] = keys[256];
    }
}

// The block of velocity unknown k (its cluster), NONE where it is in none (a Dirichlet row or
// an uncovered node).
fn unknown_block(k: u32) -> u32 {
    let a = k % tp.n_nodes;
    if ((node_free[a] & (1u << (k / tp.n_nodes))) == 0u) {
        return NONE;
    }
    return node_cluster[a];
}

// One invocation per pressure vertex: a marked one's block, the most frequent among its B
// row's unknowns (ties: the smallest); NONE for the others and where no unknown has a block.
@compute @workgroup_size(64)
fn vertex_owners(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let i = index(g, w);
    if (i >= tp.n_vertices) {
        return;
    }
    var best = NONE;
    var best_count = 0u;
    if ((atomicLoad(&vertex_bits[i / 32u]) & (1u << (i % 32u))) != 0u) {
        let start = b_row_ptr[i];
        let end = b_row_ptr[i + 1u];
        for (var e = start; e < end; e++) {
            let key = unknown_block(b_col_idx[e]);
            if (key == NONE) {
                continue;
            }
            var count = 0u;
            for (var f = start; f < end; f++) {
                count += u32(unknown_block(b_col_idx[f]) == key);
            }
            if (count > best_count || (count == best_count && key < best)) {
                best = key;
                best_count = count;
            }
        }
    }
    vertex_block[i] = best;
}
