// The inner PCG's block-Jacobi blocks, factorized on the device (DESIGN.md §3), all blocks of a
// group at once: `cluster_gather` copies A's f32 entries on each block's unknowns into band
// storage (one workgroup per block), `cluster_factor` runs `steps` columns of a right-looking
// banded Cholesky in f64 per dispatch (one workgroup per block), and `cluster_forward` and
// `cluster_back` solve L Lᵀ x = e_c for every column c of every block, `steps` rows per
// dispatch (one invocation per column), into the f32 inverse, whose row c holds first L⁻¹e_c
// and then the column of A⁻¹ (A is symmetric) from row c on; `cluster_mirror` fills the rest
// of the row from the other columns' solves (A⁻¹ is symmetric), so the back solves stop at
// the diagonal (a third of the solves' work) and the inverse is exactly symmetric, as CG's
// preconditioner should be. `cluster_advance` moves the shared row counter
// on between dispatches, so no invocation loops long (llvmpipe ends any invocation's loops after
// 65,535 iterations in all). A block with a pivot that is not positive gets 1 / diag(A) on its
// diagonal (`cluster_fallback`, counted in `failures` by an integer atomic). `cluster_band`
// writes the factor in f32 by rows and by columns for band_solve.wgsl, which applies the
// blocks without their inverses (with its diagonal inverted; a failed block gets
// L = diag(√A_ii), and is counted there, since such a group has no cluster_fallback); for
// such a group `column_scatter` and `column_solve` make the columns W = L⁻¹ B_Pᵀ that ŝ and
// the Schur blocks are summed from (gpu::schur_columns) instead of the inverses. Compiled only where
// the device has SHADER_F64. CPU twins: gpu::cluster_twins, same names, composed by
// cluster_inverse.

struct Factor {
    blocks: u32,
    // Rows of all blocks of the group (the invocations of cluster_forward, cluster_back).
    rows: u32,
    // This group of blocks (one storage binding of inverses), and columns or rows per dispatch.
    group: u32,
    steps: u32,
}

@group(0) @binding(0) var<uniform> prm: Factor;
@group(0) @binding(1) var<storage, read> row_ptr: array<u32>;
@group(0) @binding(2) var<storage, read> col_idx: array<u32>;
@group(0) @binding(3) var<storage, read> values: array<f32>;
// Per block: first row into block_dofs (one extra end), first entry of its inverse, half band,
// first entry of its band in `work`, and 1 once a pivot was not positive.
@group(0) @binding(4) var<storage, read> block_start: array<u32>;
@group(0) @binding(5) var<storage, read> block_entries: array<u32>;
@group(0) @binding(6) var<storage, read> block_dofs: array<u32>;
@group(0) @binding(7) var<storage, read> block_band: array<u32>;
@group(0) @binding(8) var<storage, read> band_offset: array<u32>;
@group(0) @binding(9) var<storage, read_write> block_failed: array<u32>;
// Per velocity unknown: its group and its row in the group's block_dofs; per row its block.
@group(0) @binding(10) var<storage, read> dof_group: array<u32>;
@group(0) @binding(11) var<storage, read> dof_row: array<u32>;
@group(0) @binding(12) var<storage, read> row_block: array<u32>;
@group(0) @binding(13) var<storage, read_write> work: array<f64>;
@group(0) @binding(14) var<storage, read_write> inverses: array<f32>;
// [0]: the first column (factor) or row (solves) of the next dispatch.
@group(0) @binding(15) var<storage, read_write> counter: array<u32>;
@group(0) @binding(16) var<storage, read_write> failures: array<atomic<u32>>;
// cluster_band: entry j·w + d of a block's band holds L[j + d][j] (by columns) and L[j][j − d]
// (by rows), zero outside the block, but 1 / L[j][j] at d = 0 (the sweeps multiply: f32
// division need not be correctly rounded on a GPU, a product is).
@group(0) @binding(17) var<storage, read_write> factor_by_column: array<f32>;
@group(0) @binding(18) var<storage, read_write> factor_by_row: array<f32>;
// A swept group's columns W = L⁻¹ B_Pᵀ (gpu::schur_columns): B, per column its pressure row,
// block, first local row and first entry of W, and W.
@group(0) @binding(19) var<storage, read> b_row_ptr: array<u32>;
@group(0) @binding(20) var<storage, read> b_col_idx: array<u32>;
@group(0) @binding(21) var<storage, read> b_values: array<f32>;
@group(0) @binding(22) var<storage, read> columns: array<vec4<u32>>;
@group(0) @binding(23) var<storage, read_write> w_columns: array<f32>;

const LANES: u32 = 64u;

var<workgroup> block_rows: u32;
var<workgroup> half_band: u32;
var<workgroup> first_column: u32;

fn block_index(wg: vec3<u32>, nw: vec3<u32>) -> u32 {
    return wg.x + wg.y * nw.x;
}

// Lane 0 publishes the block's size (0 past the last block) and band to the workgroup.
fn load_block(lane: u32, blk: u32) {
    if (lane == 0u) {
        block_rows = 0u;
        if (blk < prm.blocks) {
            block_rows = block_start[blk + 1u] - block_start[blk];
            half_band = block_band[blk];
        }
        first_column = counter[0];
    }
}

@compute @workgroup_size(64)
fn cluster_gather(@builtin(local_invocation_index) lane: u32, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let blk = block_index(wg, nw);
    load_block(lane, blk);
    let m = workgroupUniformLoad(&block_rows);
    if (m == 0u) {
        return;
    }
    let band = workgroupUniformLoad(&half_band);
    let w = band + 1u;
    let first = block_start[blk];
    let base = band_offset[blk];
    for (var e = lane; e < m * w; e = e + LANES) {
        work[base + e] = 0.0;
    }
    storageBarrier();
    for (var i = lane; i < m; i = i + LANES) {
        let d = block_dofs[first + i];
        for (var k = row_ptr[d]; k < row_ptr[d + 1u]; k = k + 1u) {
            let c = col_idx[k];
            let q = dof_row[c];
            if (dof_group[c] == prm.group && q >= first && q < first + m) {
                let j = q - first;
                if (j <= i && i - j <= band) {
                    work[base + i * w + (i - j)] = f64(values[k]);
                }
            }
        }
    }
    if (lane == 0u) {
        block_failed[blk] = 0u;
    }
}

@compute @workgroup_size(64)
fn cluster_factor(@builtin(local_invocation_index) lane: u32, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let blk = block_index(wg, nw);
    load_block(lane, blk);
    let m = workgroupUniformLoad(&block_rows);
    let j0 = workgroupUniformLoad(&first_column);
    if (j0 >= m) {
        return;
    }
    let band = workgroupUniformLoad(&half_band);
    let w = band + 1u;
    let base = band_offset[blk];
    let end = min(j0 + prm.steps, m);
    for (var j = j0; j < end; j = j + 1u) {
        let pivot = work[base + j * w];
        var d = f64(1.0);
        if (pivot > 0.0) {
            d = sqrt(pivot);
        } else if (lane == 0u) {
            block_failed[blk] = 1u;
        }
        let last = min(j + band, m - 1u);
        for (var i = j + 1u + lane; i <= last; i = i + LANES) {
            work[base + i * w + (i - j)] = work[base + i * w + (i - j)] / d;
        }
        storageBarrier();
        if (lane == 0u) {
            work[base + j * w] = d;
        }
        for (var i = j + 1u + lane; i <= last; i = i + LANES) {
            let lij = work[base + i * w + (i - j)];
            for (var l = j + 1u; l <= i; l = l + 1u) {
                work[base + i * w + (i - l)] = work[base + i * w + (i - l)] - lij * work[base + l * w + (l - j)];
            }
        }
        storageBarrier();
    }
}

// Group row q as column c of its block: the block's size and half band, where its band starts
// in `work`, and where row c of its inverse starts.
struct Column {
    m: u32,
    c: u32,
    band: u32,
    base: u32,
    out: u32,
}

fn column_of(q: u32) -> Column {
    let blk = row_block[q];
    let first = block_start[blk];
    let m = block_start[blk + 1u] - first;
    let c = q - first;
    return Column(m, c, block_band[blk], band_offset[blk], block_entries[blk] + c * m);
}

// Row i of y = L⁻¹ e_c, for rows counter..counter+steps (0 above the diagonal).
@compute @workgroup_size(64)
fn cluster_forward(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let q = index(g, nw);
    if (q >= prm.rows) {
        return;
    }
    let col = column_of(q);
    let m = col.m;
    let c = col.c;
    let band = col.band;
    let w = band + 1u;
    let base = col.base;
    let out = col.out;
    let i0 = counter[0];
    let end = min(i0 + prm.steps, m);
    for (var i = i0; i < end; i = i + 1u) {
        if (i < c) {
            inverses[out + i] = 0.0;
            continue;
        }
        var t = select(f64(0.0), f64(1.0), i == c);
        var k = c;
        if (i > band && i - band > c) {
            k = i - band;
        }
        for (; k < i; k = k + 1u) {
            t = t - work[base + i * w + (i - k)] * f64(inverses[out + k]);
        }
        inverses[out + i] = f32(t / work[base + i * w]);
    }
}

// Row m − 1 − t of x = L⁻ᵀ y, for t = counter..counter+steps, down to row c.
@compute @workgroup_size(64)
fn cluster_back(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let q = index(g, nw);
    if (q >= prm.rows) {
        return;
    }
    let col = column_of(q);
    let m = col.m;
    let c = col.c;
    let band = col.band;
    let w = band + 1u;
    let base = col.base;
    let out = col.out;
    let t0 = counter[0];
    let end = min(t0 + prm.steps, m);
    for (var t = t0; t < end; t = t + 1u) {
        let i = m - 1u - t;
        if (i < c) {
            break;
        }
        var s = f64(inverses[out + i]);
        let last = min(i + band, m - 1u);
        for (var k = i + 1u; k <= last; k = k + 1u) {
            s = s - work[base + k * w + (k - i)] * f64(inverses[out + k]);
        }
        inverses[out + i] = f32(s / work[base + i * w]);
    }
}

// Row c's entries left of the diagonal: row i's entry c (i < c), which the back solve of
// column i computed. Reads only right of the diagonal, writes only left of it.
@compute @workgroup_size(64)
fn cluster_mirror(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let q = index(g, nw);
    if (q >= prm.rows) {
        return;
    }
    let col = column_of(q);
    let first = col.out - col.c * col.m;
    for (var i = 0u; i < col.c; i = i + 1u) {
        inverses[col.out + i] = inverses[first + i * col.m + col.c];
    }
}

fn diagonal(d: u32) -> f32 {
    for (var k = row_ptr[d]; k < row_ptr[d + 1u]; k = k + 1u) {
        if (col_idx[k] == d) {
            return values[k];
        }
    }
    return 1.0;
}

// Rows of blocks whose factorization failed: 1 / diag(A) on the diagonal, zeros elsewhere.
@compute @workgroup_size(64)
fn cluster_fallback(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let q = index(g, nw);
    if (q >= prm.rows) {
        return;
    }
    let blk = row_block[q];
    if (block_failed[blk] == 0u) {
        return;
    }
    let first = block_start[blk];
    let m = block_start[blk + 1u] - first;
    let c = q - first;
    let out = block_entries[blk] + c * m;
    for (var i = 0u; i < m; i = i + 1u) {
        inverses[out + i] = 0.0;
    }
    inverses[out + c] = 1.0 / diagonal(block_dofs[q]);
    if (c == 0u) {
        atomicAdd(&failures[0], 1u);
    }
}

// Row q's band entries of both f32 copies of the factor, one invocation per row.
@compute @workgroup_size(64)
fn cluster_band(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let q = index(g, nw);
    if (q >= prm.rows) {
        return;
    }
    let blk = row_block[q];
    let first = block_start[blk];
    let m = block_start[blk + 1u] - first;
    let i = q - first;
    let w = block_band[blk] + 1u;
    let base = band_offset[blk];
    let failed = block_failed[blk] != 0u;
    let inverse_root = f32(1.0 / sqrt(f64(diagonal(block_dofs[q]))));
    let inverse_pivot = f32(1.0 / work[base + i * w]);
    if (failed && i == 0u) {
        atomicAdd(&failures[0], 1u);
    }
    factor_by_row[base + i * w] = select(inverse_pivot, inverse_root, failed);
    factor_by_column[base + i * w] = select(inverse_pivot, inverse_root, failed);
    for (var d = 1u; d < w; d = d + 1u) {
        var by_row = f32(work[base + i * w + d]);
        var by_column = 0.0;
        if (i + d < m) {
            by_column = f32(work[base + (i + d) * w + d]);
        }
        if (failed) {
            by_row = 0.0;
            by_column = 0.0;
        }
        factor_by_row[base + i * w + d] = by_row;
        factor_by_column[base + i * w + d] = by_column;
    }
}

// Column c of W: its pressure row, block, first local row, first entry and entries.
struct ColumnAt {
    row: u32,
    blk: u32,
    first: u32,
    at: u32,
    len: u32,
}

fn column_at(c: u32) -> ColumnAt {
    let col = columns[c];
    return ColumnAt(col.x, col.y, col.z, col.w, block_start[col.y + 1u] - block_start[col.y] - col.z);
}

// One column of W per invocation (prm.rows columns): zeros, then its B row's values at its
// block's rows, from its first row on.
@compute @workgroup_size(64)
fn column_scatter(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let c = index(g, nw);
    if (c >= prm.rows) {
        return;
    }
    let col = column_at(c);
    for (var s = 0u; s < col.len; s = s + 1u) {
        w_columns[col.at + s] = 0.0;
    }
    for (var e = b_row_ptr[col.row]; e < b_row_ptr[col.row + 1u]; e = e + 1u) {
        let d = b_col_idx[e];
        if (dof_group[d] == prm.group && row_block[dof_row[d]] == col.blk) {
            w_columns[col.at + dof_row[d] - block_start[col.blk] - col.first] = b_values[e];
        }
    }
}

// w ← L⁻¹ w on each column, rows counter..counter+steps from its first, with the f32 factor
// by rows the sweeps apply (a failed block's is diag(√A_ii)).
@compute @workgroup_size(64)
fn column_solve(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let c = index(g, nw);
    if (c >= prm.rows) {
        return;
    }
    let col = column_at(c);
    let band = block_band[col.blk];
    let w = band + 1u;
    let base = band_offset[col.blk];
    let s0 = counter[0];
    let end = min(s0 + prm.steps, col.len);
    for (var s = s0; s < end; s = s + 1u) {
        let k = col.first + s;
        var v = w_columns[col.at + s];
        let reach = min(band, s);
        for (var d = 1u; d <= reach; d = d + 1u) {
            v = v - factor_by_row[base + k * w + d] * w_columns[col.at + s - d];
        }
        w_columns[col.at + s] = v * factor_by_row[base + k * w];
    }
}

@compute @workgroup_size(1)
fn cluster_advance() {
    counter[0] = counter[0] + prm.steps;
}

@compute @workgroup_size(1)
fn cluster_reset() {
    counter[0] = 0u;
}
