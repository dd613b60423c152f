// The column table of one swept group (gpu::schur_columns), made on the device from B's
// structure and each velocity unknown's group and row, so the host neither lists the columns
// nor makes the unknowns' table for them. Per read pressure row, its columns are the distinct
// blocks of the group its B row meets, in block order, each from the row's first unknown in
// the block. `column_count` writes each read row's columns and W entries (and the longest
// column), two exclusive scans (scan.wgsl) give each row its first column and first entry,
// `column_totals` copies the totals where the host reads them, and `column_fill` writes the
// columns. Integers only (the longest column and the overflow flag by integer atomics), so the
// table is exact and in a fixed order. CPU twins: gpu::schur_columns_twins, same names.

struct ColumnRows {
    // Read rows (the invocations), the group, pressure rows.
    n: u32,
    group: u32,
    np: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> prm: ColumnRows;
// The pressure rows whose ŝ the setup reads (gpu::schur_columns::read_rows).
@group(0) @binding(1) var<storage, read> rows: array<u32>;
@group(0) @binding(2) var<storage, read> b_row_ptr: array<u32>;
@group(0) @binding(3) var<storage, read> b_col_idx: array<u32>;
@group(0) @binding(4) var<storage, read> dof_group: array<u32>;
@group(0) @binding(5) var<storage, read> dof_row: array<u32>;
// The group's blocks: per row its block, per block its first row (one extra end).
@group(0) @binding(6) var<storage, read> row_block: array<u32>;
@group(0) @binding(7) var<storage, read> block_start: array<u32>;
// Per pressure row its columns and their W entries (zero at the rows not read).
@group(0) @binding(8) var<storage, read_write> row_count: array<u32>;
@group(0) @binding(9) var<storage, read_write> row_entries: array<u32>;
// Per group: columns, W entries, the longest column, 1 where a row met more than
// MAX_ROW_COLUMNS blocks.
@group(0) @binding(10) var<storage, read_write> totals: array<atomic<u32>>;
// The scans of row_count and row_entries (np + 1 entries each).
@group(0) @binding(11) var<storage, read> row_columns: array<u32>;
@group(0) @binding(12) var<storage, read> row_at: array<u32>;
@group(0) @binding(13) var<storage, read_write> columns: array<vec4<u32>>;

// Distinct blocks one pressure row's columns may meet: a vertex's B row spans the P2 nodes of
// its star, whose covered elements fall in a few clusters.
const MAX_ROW_COLUMNS: u32 = 32u;

var<private> row_blk: array<u32, 32>;
var<private> row_first: array<u32, 32>;

fn block_rows(blk: u32) -> u32 {
    return block_start[blk + 1u] - block_start[blk];
}

// Row r's distinct blocks of the group in increasing order, each with its least local row,
// in row_blk / row_first; returns their count, or MAX_ROW_COLUMNS + 1 where there are more.
fn row_blocks(r: u32) -> u32 {
    var n = 0u;
    for (var e = b_row_ptr[r]; e < b_row_ptr[r + 1u]; e = e + 1u) {
        let d = b_col_idx[e];
        if (dof_group[d] != prm.group) {
            continue;
        }
        let q = dof_row[d];
        let blk = row_block[q];
        let first = q - block_start[blk];
        var i = 0u;
        while (i < n && row_blk[i] < blk) {
            i = i + 1u;
        }
        if (i < n && row_blk[i] == blk) {
            row_first[i] = min(row_first[i], first);
            continue;
        }
        if (n == MAX_ROW_COLUMNS) {
            return MAX_ROW_COLUMNS + 1u;
        }
        for (var j = n; j > i; j = j - 1u) {
            row_blk[j] = row_blk[j - 1u];
            row_first[j] = row_first[j - 1u];
        }
        row_blk[i] = blk;
        row_first[i] = first;
        n = n + 1u;
    }
    return n;
}

@compute @workgroup_size(64)
fn column_count(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = index(g, nw);
    if (i >= prm.n) {
        return;
    }
    let r = rows[i];
    let n = row_blocks(r);
    if (n > MAX_ROW_COLUMNS) {
        atomicOr(&totals[4u * prm.group + 3u], 1u);
        return;
    }
    var entries = 0u;
    for (var k = 0u; k < n; k = k + 1u) {
        let len = block_rows(row_blk[k]) - row_first[k];
        entries = entries + len;
        atomicMax(&totals[4u * prm.group + 2u], len);
    }
    row_count[r] = n;
    row_entries[r] = entries;
}

@compute @workgroup_size(1)
fn column_totals() {
    atomicStore(&totals[4u * prm.group], row_columns[prm.np]);
    atomicStore(&totals[4u * prm.group + 1u], row_at[prm.np]);
}

@compute @workgroup_size(64)
fn column_fill(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = index(g, nw);
    if (i >= prm.n) {
        return;
    }
    let r = rows[i];
    let n = row_blocks(r);
    if (n > MAX_ROW_COLUMNS) {
        return;
    }
    var c = row_columns[r];
    var at = row_at[r];
    for (var k = 0u; k < n; k = k + 1u) {
        columns[c] = vec4<u32>(r, row_blk[k], row_first[k], at);
        c = c + 1u;
        at = at + block_rows(row_blk[k]) - row_first[k];
    }
}
