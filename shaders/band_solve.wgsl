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

// Lane 0 publishes the block's size (0 past the last block) and half band to the workgroup.
fn load_block(lane: u32, blk: u32) {
    if (lane == 0u) {
        block_rows = 0u;
        half_band = 0u;
        if (blk < sweep.blocks) {
            block_rows = block_start[blk + 1u] - block_start[blk];
            half_band = block_band[blk];
        }
    }
}

@compute @workgroup_size(128)
fn block_band_forward(@builtin(local_invocation_index) lane: u32, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let blk = wg.x + wg.y * nw.x;
    load_block(lane, blk);
    let m = workgroupUniformLoad(&block_rows);
    let band = workgroupUniformLoad(&half_band);
    if (m == 0u) {
        return;
    }
    let first = block_start[blk];
    let w = band + 1u;
    let base = band_offset[blk];
    if (sweep.start == 0u) {
        for (var i = lane; i < m; i = i + LANES) {
            scratch[first + i] = r[block_dofs[first + i]];
        }
        storageBarrier();
    }
    let end = min(sweep.start + sweep.rows, m);
    for (var j = sweep.start; j < end; j = j + 1u) {
        let yj = scratch[first + j] / factor_by_column[base + j * w];
        let last = min(band, m - 1u - j);
        for (var d = 1u + lane; d <= last; d = d + LANES) {
            scratch[first + j + d] = scratch[first + j + d] - factor_by_column[base + j * w + d] * yj;
        }
        // Every lane has read row j before lane 0 overwrites it.
        storageBarrier();
        if (lane == 0u) {
            scratch[first + j] = yj;
        }
    }
}

@compute @workgroup_size(128)
fn block_band_back(@builtin(local_invocation_index) lane: u32, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let blk = wg.x + wg.y * nw.x;
    load_block(lane, blk);
    let m = workgroupUniformLoad(&block_rows);
    let band = workgroupUniformLoad(&half_band);
    if (m == 0u) {
        return;
    }
    let first = block_start[blk];
    let w = band + 1u;
    let base = band_offset[blk];
    let end = min(sweep.start + sweep.rows, m);
    for (var t = sweep.start; t < end; t = t + 1u) {
        let i = m - 1u - t;
        let xi = scratch[first + i] / factor_by_row[base + i * w];
        let last = min(band, i);
        for (var d = 1u + lane; d <= last; d = d + LANES) {
            scratch[first + i - d] = scratch[first + i - d] - factor_by_row[base + i * w + d] * xi;
        }
        storageBarrier();
        if (lane == 0u) {
            z[block_dofs[first + i]] = xi;
        }
    }
}
