// Block-Jacobi preconditioner over connected clusters of penalized elements (DESIGN.md §3):
// z[dof] = Σ_j inv_b[i][j] r[dof_j] for the rows of each block, one invocation per block row;
// rows outside every block keep the point-Jacobi value written before. Every inverse is exactly
// symmetric (cluster_mirror, schur_pair_symmetrize, the host's spd_inverse), so row i is read
// as column i: at each j adjacent invocations read adjacent entries, one coalesced load where
// row reads would be m entries apart. CPU twin: gpu::twins::block_jacobi.

struct Blocks {
    rows: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> blocks: Blocks;
// Per block row: its block, and the row's position inside the block.
@group(0) @binding(1) var<storage, read> row_block: array<u32>;
@group(0) @binding(2) var<storage, read> row_local: array<u32>;
// Per block: first row (into block_dofs) and first entry of its dense inverse; one extra end.
@group(0) @binding(3) var<storage, read> block_start: array<u32>;
@group(0) @binding(4) var<storage, read> block_entries: array<u32>;
@group(0) @binding(5) var<storage, read> block_dofs: array<u32>;
@group(0) @binding(6) var<storage, read> inverses: array<f32>;
@group(0) @binding(7) var<storage, read> r: array<f32>;
@group(0) @binding(8) var<storage, read_write> z: array<f32>;

@compute @workgroup_size(64)
fn block_jacobi(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let q = g.x + g.y * w.x * 64u;
    if (q >= blocks.rows) {
        return;
    }
    let b = row_block[q];
    let i = row_local[q];
    let first = block_start[b];
    let m = block_start[b + 1u] - first;
    let column = block_entries[b] + i;
    var s = 0.0;
    for (var j = 0u; j < m; j = j + 1u) {
        s = s + inverses[column + j * m] * r[block_dofs[first + j]];
    }
    z[block_dofs[q]] = s;
}
