// The Cahouet–Chabard tables' Schur diagonal ŝ_i = b_iᵀ Â⁻¹ b_i (b_i = Bᵀe_i, Â⁻¹ the inner
// PCG's block-Jacobi preconditioner) from the device's block inverses, one invocation per
// pressure row: `schur_jacobi` writes the point-Jacobi part, `schur_blocks` adds one group of
// blocks (groups run one after the other, so each row's sum has one fixed order), and
// `schur_patch` writes ŝ or 1/ŝ into the tables. CPU twins: gpu::cluster_twins, same names.
//
// The Schur blocks: the same estimate B Â⁻¹ Bᵀ, dense over each cluster's particle vertices
// (pressure blocks), one invocation per block entry: `schur_pair_jacobi` writes the point-Jacobi
// part, `schur_pair_blocks` adds one group of velocity blocks, both on and above the diagonal
// only, `schur_pair_mirror` copies those below it (the estimate is symmetric: half the sums),
// and `schur_pair_invert` inverts each pressure block in place (one workgroup per block) and
// `schur_pair_symmetrize` averages it with its transpose, for precond.wgsl's block_jacobi.

struct Rows {
    n: u32,
    // schur_blocks: the group this pass adds; schur_patch: 1 to write 1/ŝ.
    which: u32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<uniform> rows: Rows;
@group(0) @binding(1) var<storage, read> b_row_ptr: array<u32>;
@group(0) @binding(2) var<storage, read> b_col_idx: array<u32>;
@group(0) @binding(3) var<storage, read> b_values: array<f32>;
@group(0) @binding(4) var<storage, read> inv_diag: array<f32>;
// Per velocity unknown: its group of blocks, NO_GROUP, or DIRICHLET; and its row in the group.
@group(0) @binding(5) var<storage, read> dof_group: array<u32>;
@group(0) @binding(6) var<storage, read> dof_row: array<u32>;
@group(0) @binding(7) var<storage, read> row_block: array<u32>;
@group(0) @binding(8) var<storage, read> block_start: array<u32>;
@group(0) @binding(9) var<storage, read> block_entries: array<u32>;
@group(0) @binding(10) var<storage, read> inverses: array<f32>;
@group(0) @binding(11) var<storage, read_write> s_hat: array<f32>;
// schur_patch: (target, source) pairs and the table written.
@group(0) @binding(12) var<storage, read> pairs: array<vec2<u32>>;
@group(0) @binding(13) var<storage, read_write> table: array<f32>;

// Pressure blocks: their first row in p_block_rows, their first entry in p_dense (row-major).
@group(0) @binding(14) var<storage, read> p_block_start: array<u32>;
@group(0) @binding(15) var<storage, read> p_block_entries: array<u32>;
@group(0) @binding(16) var<storage, read> p_block_rows: array<u32>;
@group(0) @binding(17) var<storage, read_write> p_dense: array<f32>;
// Per pressure block: whether a pivot was not positive (it falls back to the diagonal 1/ŝ),
// and how many blocks fell back (cluster.wgsl's count of the velocity blocks that did).
@group(0) @binding(18) var<storage, read_write> p_failed: array<u32>;
@group(0) @binding(19) var<storage, read_write> failures: array<atomic<u32>>;
// A swept group's columns W = L⁻¹ B_Pᵀ (cluster.wgsl's column_solve): per column its pressure
// row, block, first local row and first entry of W; per pressure row its first column; W.
@group(0) @binding(20) var<storage, read> columns: array<vec4<u32>>;
@group(0) @binding(21) var<storage, read> row_columns: array<u32>;
@group(0) @binding(22) var<storage, read> w_columns: array<f32>;

const NO_GROUP: u32 = 0xffffffffu;

// The pressure block of dense entry e, over rows.pad0 blocks (binary search).
fn block_of(e: u32) -> u32 {
    var lo = 0u;
    var hi = rows.pad0;
    while (hi - lo > 1u) {
        let mid = (lo + hi) / 2u;
        if (p_block_entries[mid] <= e) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    return lo;
}

// The local row and column of dense entry e of pressure block blk.
fn local_of(blk: u32, e: u32) -> vec2<u32> {
    let m = p_block_start[blk + 1u] - p_block_start[blk];
    let local = e - p_block_entries[blk];
    return vec2<u32>(local / m, local % m);
}

fn below_diagonal(blk: u32, e: u32) -> bool {
    let ij = local_of(blk, e);
    return ij.x > ij.y;
}

// The pressure rows (i, j) of dense entry e of pressure block blk.
fn pair_of(blk: u32, e: u32) -> vec2<u32> {
    let ab = local_of(blk, e);
    let first = p_block_start[blk];
    return vec2<u32>(p_block_rows[first + ab.x], p_block_rows[first + ab.y]);
}

@compute @workgroup_size(64)
fn schur_jacobi(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let r = index(g, w);
    if (r >= rows.n) {
        return;
    }
    var s = 0.0;
    for (var e = b_row_ptr[r]; e < b_row_ptr[r + 1u]; e = e + 1u) {
        let k = b_col_idx[e];
        if (dof_group[k] == NO_GROUP) {
            s = s + b_values[e] * b_values[e] * inv_diag[k];
        }
    }
    s_hat[r] = s;
}

// Σ b_ik inv[l][l'] b_jk' over the pairs of row i's and row j's unknowns in one block of
// group rows.which, in row i's then row j's order.
fn block_pair_sum(i: u32, j: u32) -> f32 {
    var s = 0.0;
    for (var e1 = b_row_ptr[i]; e1 < b_row_ptr[i + 1u]; e1 = e1 + 1u) {
        let k = b_col_idx[e1];
        if (dof_group[k] != rows.which) {
            continue;
        }
        let q = dof_row[k];
        let blk = row_block[q];
        let first = block_start[blk];
        let m = block_start[blk + 1u] - first;
        let row = block_entries[blk] + (q - first) * m;
        for (var e2 = b_row_ptr[j]; e2 < b_row_ptr[j + 1u]; e2 = e2 + 1u) {
            let k2 = b_col_idx[e2];
            if (dof_group[k2] != rows.which) {
                continue;
            }
            let q2 = dof_row[k2];
            if (q2 >= first && q2 < first + m) {
                s = s + b_values[e1] * inverses[row + q2 - first] * b_values[e2];
            }
        }
    }
    return s;
}

@compute @workgroup_size(64)
fn schur_blocks(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let r = index(g, w);
    if (r >= rows.n) {
        return;
    }
    s_hat[r] = s_hat[r] + block_pair_sum(r, r);
}

@compute @workgroup_size(64)
fn schur_patch(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let e = index(g, w);
    if (e >= rows.n) {
        return;
    }
    let s = s_hat[pairs[e].y];
    table[pairs[e].x] = select(s, 1.0 / s, rows.which == 1u);
}

@compute @workgroup_size(64)
fn schur_pair_jacobi(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let e = index(g, w);
    if (e >= rows.n) {
        return;
    }
    let blk = block_of(e);
    let ij = pair_of(blk, e);
    if (e == p_block_entries[blk]) {
        p_failed[blk] = 0u;
    }
    var s = 0.0;
    if (below_diagonal(blk, e)) {
        p_dense[e] = s;
        return;
    }
    for (var e1 = b_row_ptr[ij.x]; e1 < b_row_ptr[ij.x + 1u]; e1 = e1 + 1u) {
        let k = b_col_idx[e1];
        if (dof_group[k] != NO_GROUP) {
            continue;
        }
        for (var e2 = b_row_ptr[ij.y]; e2 < b_row_ptr[ij.y + 1u]; e2 = e2 + 1u) {
            if (b_col_idx[e2] == k) {
                s = s + b_values[e1] * inv_diag[k] * b_values[e2];
            }
        }
    }
    p_dense[e] = s;
}

@compute @workgroup_size(64)
fn schur_pair_blocks(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let e = index(g, w);
    if (e >= rows.n) {
        return;
    }
    let blk = block_of(e);
    if (below_diagonal(blk, e)) {
        return;
    }
    let ij = pair_of(blk, e);
    p_dense[e] = p_dense[e] + block_pair_sum(ij.x, ij.y);
}

// Entries below the diagonal from their transposes, once every group is summed.
@compute @workgroup_size(64)
fn schur_pair_mirror(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let e = index(g, w);
    if (e >= rows.n) {
        return;
    }
    let blk = block_of(e);
    if (below_diagonal(blk, e)) {
        let ij = local_of(blk, e);
        let m = p_block_start[blk + 1u] - p_block_start[blk];
        p_dense[e] = p_dense[p_block_entries[blk] + ij.y * m + ij.x];
    }
}

// Gauss–Jordan without pivoting (the estimate is SPD), in place: pivots rows.which to
// rows.which + INVERT_STEPS of every pressure block, one workgroup per block (llvmpipe ends an
// invocation's loops after 65,535 iterations in all, so a block takes n / INVERT_STEPS
// dispatches). Each invocation owns rows t, t + 256, ...
const INVERT_STEPS: u32 = 8u;

@compute @workgroup_size(256)
fn schur_pair_invert(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>, @builtin(local_invocation_index) t: u32) {
    let blk = wid.x + wid.y * nw.x;
    if (blk >= rows.pad0) {
        return;
    }
    let first = p_block_start[blk];
    let n = p_block_start[blk + 1u] - first;
    let at = p_block_entries[blk];
    for (var p = rows.which; p < min(rows.which + INVERT_STEPS, n); p = p + 1u) {
        let pivot = p_dense[at + p * n + p];
        if (t == 0u && !(pivot > 0.0 && pivot <= 3.4e38)) {
            p_failed[blk] = 1u;
        }
        storageBarrier();
        for (var j = t; j < n; j = j + 256u) {
            let a = select(p_dense[at + p * n + j], 1.0, j == p);
            p_dense[at + p * n + j] = a / pivot;
        }
        storageBarrier();
        for (var i = t; i < n; i = i + 256u) {
            if (i != p) {
                let f = p_dense[at + i * n + p];
                for (var j = 0u; j < n; j = j + 1u) {
                    let a = select(p_dense[at + i * n + j], 0.0, j == p);
                    p_dense[at + i * n + j] = a - f * p_dense[at + p * n + j];
                }
            }
        }
        storageBarrier();
    }
}

// Then each inverse symmetrized, one invocation per entry above the diagonal, so the
// Cahouet–Chabard preconditioner stays symmetric; a block that failed gets the diagonal 1/ŝ
// (every entry written by its own invocation) and is counted once.
@compute @workgroup_size(64)
fn schur_pair_symmetrize(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let e = index(g, w);
    if (e >= rows.n) {
        return;
    }
    let blk = block_of(e);
    let m = p_block_start[blk + 1u] - p_block_start[blk];
    let at = p_block_entries[blk];
    let ij = local_of(blk, e);
    let i = ij.x;
    let j = ij.y;
    if (p_failed[blk] != 0u) {
        p_dense[e] = select(0.0, 1.0 / s_hat[p_block_rows[p_block_start[blk] + i]], i == j);
        if (e == at) {
            atomicAdd(&failures[0], 1u);
        }
    } else if (i < j) {
        let v = 0.5 * (p_dense[at + i * m + j] + p_dense[at + j * m + i]);
        p_dense[at + i * m + j] = v;
        p_dense[at + j * m + i] = v;
    }
}

// A column's entries: its block's rows from its first row on.
fn column_length(col: vec4<u32>) -> u32 {
    return block_start[col.y + 1u] - block_start[col.y] - col.z;
}

// In place of schur_blocks for a group applied through its band factors: ŝ_r += Σ |w|² over
// row r's columns of the group.
@compute @workgroup_size(64)
fn column_norms(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let r = index(g, w);
    if (r >= rows.n) {
        return;
    }
    var s = 0.0;
    for (var c = row_columns[r]; c < row_columns[r + 1u]; c = c + 1u) {
        let col = columns[c];
        let len = column_length(col);
        for (var k = 0u; k < len; k = k + 1u) {
            let v = w_columns[col.w + k];
            s = s + v * v;
        }
    }
    s_hat[r] = s_hat[r] + s;
}

// In place of schur_pair_blocks for such a group: entry (i, j) on or above the diagonal
// += Σ over the blocks both rows' columns share of w_i · w_j, from the later first row on.
@compute @workgroup_size(64)
fn column_pairs(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let e = index(g, w);
    if (e >= rows.n) {
        return;
    }
    let blk = block_of(e);
    if (below_diagonal(blk, e)) {
        return;
    }
    let ij = pair_of(blk, e);
    var s = 0.0;
    for (var ci = row_columns[ij.x]; ci < row_columns[ij.x + 1u]; ci = ci + 1u) {
        let a = columns[ci];
        for (var cj = row_columns[ij.y]; cj < row_columns[ij.y + 1u]; cj = cj + 1u) {
            let c = columns[cj];
            if (c.y != a.y) {
                continue;
            }
            let m = block_start[a.y + 1u] - block_start[a.y];
            for (var k = max(a.z, c.z); k < m; k = k + 1u) {
                s = s + w_columns[a.w + k - a.z] * w_columns[c.w + k - c.z];
            }
        }
    }
    p_dense[e] = p_dense[e] + s;
}
