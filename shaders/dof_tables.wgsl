// Per velocity unknown its group of block-Jacobi blocks and its row in the group (the tables
// cluster.wgsl and schur.wgsl read), from the blocks the device made (cluster_tables.wgsl), so
// the host neither computes nor uploads them (pipe-10k: 11M unknowns, two integers each).
// The layout's groups are runs of consecutive clusters, so a row of the device's blocks maps
// to its group's row by one offset per cluster, and a group's own per-row tables are a run of
// the device's (group_rows). CPU twins: gpu::cluster_tables_twins (the host's own tables:
// gpu::cluster::dof_tables, gpu::twins::BlockTables).

struct Dofs {
    n_nodes: u32,
    rows: u32,
    pad0: u32,
    pad1: u32,
}

const NO_GROUP: u32 = 0xffffffffu;
const DIRICHLET: u32 = 0xfffffffeu;

@group(0) @binding(0) var<uniform> dp: Dofs;
// Per node: bit 0 its x unknown is free (not Dirichlet), bit 1 its y unknown.
@group(0) @binding(1) var<storage, read> node_free: array<u32>;
// Per row of the device's blocks: its unknown and its cluster.
@group(0) @binding(2) var<storage, read> block_dofs: array<u32>;
@group(0) @binding(3) var<storage, read> row_block: array<u32>;
// Per cluster: its group, and the device's row where the group starts.
@group(0) @binding(4) var<storage, read> cluster_group: array<vec2<u32>>;
@group(0) @binding(5) var<storage, read_write> dof_group: array<u32>;
@group(0) @binding(6) var<storage, read_write> dof_row: array<u32>;

// One group of the layout: its first cluster and the device's row where it starts, its rows.
struct Group {
    first_cluster: u32,
    first_row: u32,
    rows: u32,
    pad: u32,
}

@group(0) @binding(7) var<uniform> gp: Group;
// Per row of the device's blocks: its place in its block.
@group(0) @binding(8) var<storage, read> row_local: array<u32>;
// The group's per-row tables (BlockTables' layout, blocks and rows numbered from 0).
@group(0) @binding(9) var<storage, read_write> group_block_dofs: array<u32>;
@group(0) @binding(10) var<storage, read_write> group_row_block: array<u32>;
@group(0) @binding(11) var<storage, read_write> group_row_local: array<u32>;

// One invocation per velocity unknown (x unknowns, then y): in no group, or a Dirichlet row.
@compute @workgroup_size(64)
fn dof_clear(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let k = index(g, w);
    if (k >= 2u * dp.n_nodes) {
        return;
    }
    let free = (node_free[k % dp.n_nodes] & (1u << (k / dp.n_nodes))) != 0u;
    dof_group[k] = select(DIRICHLET, NO_GROUP, free);
    dof_row[k] = 0u;
}

// One invocation per row of the device's blocks: its unknown's group and row there (each
// unknown is in one row at most, so no two invocations write the same place).
@compute @workgroup_size(64)
fn dof_scatter(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let q = index(g, w);
    if (q >= dp.rows) {
        return;
    }
    let group = cluster_group[row_block[q]];
    dof_group[block_dofs[q]] = group.x;
    dof_row[block_dofs[q]] = q - group.y;
}

// One invocation per row of one group: the device's rows of its clusters, renumbered from the
// group's first row and first cluster, so the host neither reads nor uploads them (pipe-10k:
// about a million rows, three integers each, at every table step).
@compute @workgroup_size(64)
fn group_rows(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let q = index(g, w);
    if (q >= gp.rows) {
        return;
    }
    let source = gp.first_row + q;
    group_block_dofs[q] = block_dofs[source];
    group_row_block[q] = row_block[source] - gp.first_cluster;
    group_row_local[q] = row_local[source];
}
