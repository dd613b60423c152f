// The inner PCG's block-Jacobi blocks applied through their f32 band Cholesky factors
// (cluster.wgsl's cluster_band) instead of their dense inverses: z = L⁻ᵀ L⁻¹ r on each block's
// rows, one workgroup per block. `block_band_forward` solves L y = r by columns (once y_j is
// known each lane updates one band entry below it: one barrier per row), reading L by columns;
// `block_band_back` solves Lᵀ x = y by rows from the bottom, reading L by rows, and writes x
// into z. At each row adjacent lanes read adjacent entries. Each sweep reads the band once
// (pipe-100: 2.8M entries against the dense inverses' 19.1M). Each dispatch runs `rows` rows of
// every block from `start` (llvmpipe ends any invocation's loops after 65,535 iterations in
// all); y stays in `scratch` (the group's rows in order) between them. Rows outside every block
// keep the point-Jacobi value written before. CPU twins: gpu::twins::block_band_forward,
// block_band_back.

struct Sweep {
    blocks: u32,
    // The first row (forward) or row from the bottom (back) of this dispatch, and how many.
    start: u32,
    rows: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> sweep: Sweep;
// Per block: first row into block_dofs (one extra end), half band, first entry of its band.
@group(0) @binding(1) var<storage, read> block_start: array<u32>;
@group(0) @binding(2) var<storage, read> block_dofs: array<u32>;
@group(0) @binding(3) var<storage, read> block_band: array<u32>;
@group(0) @binding(4) var<storage, read> band_offset: array<u32>;
// Entry j·w + d: L[j + d][j] (by columns), L[j][j − d] (by rows); w = band + 1.
@group(0) @binding(5) var<storage, read> factor_by_column: array<f32>;
@group(0) @binding(6) var<storage, read> factor_by_row: array<f32>;
@group(0) @binding(7) var<storage, read> r: array<f32>;
@group(0) @binding(8) var<storage, read_write> z: array<f32>;
@group(0) @binding(9) var<storage, read_write> scratch: array<f32>;

const LANES: u32 = 128u;

var<workgroup> block_rows: u32;
var<workgroup> half_band: u32;

// This workgroup's block: its size (0 past the last block), first row, band width and first
// band entry. Lane 0 loads the size and band; every lane reads them after a barrier.
struct Block {
    m: u32,
    first: u32,
    w: u32,
    base: u32,
}

fn workgroup_block(lane: u32, wg: vec3<u32>, nw: vec3<u32>) -> Block {
    let blk = wg.x + wg.y * nw.x;
    if (lane == 0u) {
        block_rows = 0u;
        half_band = 0u;
        if (blk < sweep.blocks) {
            block_rows = block_start[blk + 1u] - block_start[blk];
            half_band = block_band[blk];
        }
    }
    let m = workgroupUniformLoad(&block_rows);
    let w = workgroupUniformLoad(&half_band) + 1u;
    if (m == 0u) {
        return Block(0u, 0u, w, 0u);
    }
    return Block(m, block_start[blk], w, band_offset[blk]);
}

@compute @workgroup_size(128)
fn block_band_forward(@builtin(local_invocation_index) lane: u32, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let b = workgroup_block(lane, wg, nw);
    if (b.m == 0u) {
        return;
    }
    if (sweep.start == 0u) {
        for (var i = lane; i < b.m; i = i + LANES) {
            scratch[b.first + i] = r[block_dofs[b.first + i]];
        }
        storageBarrier();
    }
    let end = min(sweep.start + sweep.rows, b.m);
    for (var j = sweep.start; j < end; j = j + 1u) {
        let at = b.base + j * b.w;
        let yj = scratch[b.first + j] / factor_by_column[at];
        let last = min(b.w - 1u, b.m - 1u - j);
        for (var d = 1u + lane; d <= last; d = d + LANES) {
            scratch[b.first + j + d] = scratch[b.first + j + d] - factor_by_column[at + d] * yj;
        }
        // Every lane has read row j before lane 0 overwrites it.
        storageBarrier();
        if (lane == 0u) {
            scratch[b.first + j] = yj;
        }
    }
}

@compute @workgroup_size(128)
fn block_band_back(@builtin(local_invocation_index) lane: u32, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let b = workgroup_block(lane, wg, nw);
    if (b.m == 0u) {
        return;
    }
    let end = min(sweep.start + sweep.rows, b.m);
    for (var t = sweep.start; t < end; t = t + 1u) {
        let i = b.m - 1u - t;
        let at = b.base + i * b.w;
        let xi = scratch[b.first + i] / factor_by_row[at];
        let last = min(b.w - 1u, i);
        for (var d = 1u + lane; d <= last; d = d + LANES) {
            scratch[b.first + i - d] = scratch[b.first + i - d] - factor_by_row[at + d] * xi;
        }
        storageBarrier();
        if (lane == 0u) {
            z[block_dofs[b.first + i]] = xi;
        }
    }
}
