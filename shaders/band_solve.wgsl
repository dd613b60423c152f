// The inner PCG's block-Jacobi blocks applied through their f32 band Cholesky factors
// (cluster.wgsl's cluster_band) instead of their dense inverses: z = L⁻ᵀ L⁻¹ r on each block's
// rows, one workgroup per block, the block's vector in workgroup memory. `block_band_solve`
// solves L t' = r by columns (once row j is final, each lane updates one band entry below it:
// one barrier per row, L read by columns), scales y = t' / diag, then solves Lᵀ x = y by rows from
// the bottom (L read by rows) and writes x into z. At each row adjacent lanes read adjacent
// entries, and the next row's entries are loaded before the barrier. The band is read once
// per sweep (pipe-100: 2 × 2.8M entries against the dense inverses' 19.1M). Every block's rows
// fit `y`; a group with a band too wide for llvmpipe's loop limit keeps its inverses
// (ClusterLayout::upload). Rows outside every block keep the point-Jacobi value written before. CPU twin:
// gpu::twins::block_band_solve.

struct Sweep {
    blocks: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> sweep: Sweep;
// Per block: first row into block_dofs (one extra end), half band, first entry of its band.
@group(0) @binding(1) var<storage, read> block_start: array<u32>;
@group(0) @binding(2) var<storage, read> block_dofs: array<u32>;
@group(0) @binding(3) var<storage, read> block_band: array<u32>;
@group(0) @binding(4) var<storage, read> band_offset: array<u32>;
// Entry j·w + d: L[j + d][j] (by columns), L[j][j − d] (by rows); w = band + 1; at d = 0
// both hold 1 / L[j][j] (`pivot`: the sweeps multiply).
@group(0) @binding(5) var<storage, read> factor_by_column: array<f32>;
@group(0) @binding(6) var<storage, read> factor_by_row: array<f32>;
@group(0) @binding(7) var<storage, read> r: array<f32>;
@group(0) @binding(8) var<storage, read_write> z: array<f32>;

const LANES: u32 = 128u;
// The most rows of a block (cpu::MAX_BLOCK): 16,256 bytes, within WebGPU's guaranteed 16,384
// of workgroup memory beside the two words below.
const ROWS: u32 = 4064u;

var<workgroup> y: array<f32, ROWS>;
var<workgroup> block_rows: u32;
var<workgroup> half_band: u32;

@compute @workgroup_size(128)
fn block_band_solve(@builtin(local_invocation_index) lane: u32, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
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
    let band = workgroupUniformLoad(&half_band);
    if (m == 0u) {
        return;
    }
    let first = block_start[blk];
    let w = band + 1u;
    let base = band_offset[blk];
    for (var i = lane; i < m; i = i + LANES) {
        y[i] = r[block_dofs[first + i]];
    }
    workgroupBarrier();
    // Forward, by columns: this lane's first entry below row j and the diagonal, loaded one
    // row ahead.
    var pivot = factor_by_column[base];
    var entry = 0.0;
    if (1u + lane <= min(band, m - 1u)) {
        entry = factor_by_column[base + 1u + lane];
    }
    for (var j = 0u; j < m; j = j + 1u) {
        let at = base + j * w;
        let yj = y[j] * pivot;
        let last = min(band, m - 1u - j);
        var next_pivot = 1.0;
        var next_entry = 0.0;
        if (j + 1u < m) {
            next_pivot = factor_by_column[at + w];
            if (1u + lane <= min(band, m - 2u - j)) {
                next_entry = factor_by_column[at + w + 1u + lane];
            }
        }
        if (1u + lane <= last) {
            y[j + 1u + lane] = y[j + 1u + lane] - entry * yj;
        }
        for (var d = 1u + LANES + lane; d <= last; d = d + LANES) {
            y[j + d] = y[j + d] - factor_by_column[at + d] * yj;
        }
        pivot = next_pivot;
        entry = next_entry;
        workgroupBarrier();
    }
    for (var i = lane; i < m; i = i + LANES) {
        y[i] = y[i] * factor_by_column[base + i * w];
    }
    workgroupBarrier();
    // Back, by rows from the bottom.
    let bottom = base + (m - 1u) * w;
    pivot = factor_by_row[bottom];
    entry = 0.0;
    if (1u + lane <= min(band, m - 1u)) {
        entry = factor_by_row[bottom + 1u + lane];
    }
    for (var t = 0u; t < m; t = t + 1u) {
        let i = m - 1u - t;
        let at = base + i * w;
        let xi = y[i] * pivot;
        let last = min(band, i);
        var next_pivot = 1.0;
        var next_entry = 0.0;
        if (i > 0u) {
            next_pivot = factor_by_row[at - w];
            if (1u + lane <= min(band, i - 1u)) {
                next_entry = factor_by_row[at - w + 1u + lane];
            }
        }
        if (1u + lane <= last) {
            y[i - 1u - lane] = y[i - 1u - lane] - entry * xi;
        }
        for (var d = 1u + LANES + lane; d <= last; d = d + LANES) {
            y[i - d] = y[i - d] - factor_by_row[at + d] * xi;
        }
        if (lane == 0u) {
            z[block_dofs[first + i]] = xi;
        }
        pivot = next_pivot;
        entry = next_entry;
        workgroupBarrier();
    }
}
