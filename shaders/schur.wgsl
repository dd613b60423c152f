// The Cahouet–Chabard tables' Schur diagonal ŝ_i = b_iᵀ Â⁻¹ b_i (b_i = Bᵀe_i, Â⁻¹ the inner
// PCG's block-Jacobi preconditioner) from the device's block inverses, one invocation per
// pressure row: `schur_jacobi` writes the point-Jacobi part, `schur_blocks` adds one group of
// blocks (groups run one after the other, so each row's sum has one fixed order), and
// `schur_patch` writes ŝ or 1/ŝ into the tables. CPU twins: gpu::cluster_twins, same names.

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

const NO_GROUP: u32 = 0xffffffffu;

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

@compute @workgroup_size(64)
fn schur_blocks(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let r = index(g, w);
    if (r >= rows.n) {
        return;
    }
    let lo = b_row_ptr[r];
    let hi = b_row_ptr[r + 1u];
    var s = 0.0;
    for (var e = lo; e < hi; e = e + 1u) {
        let k = b_col_idx[e];
        if (dof_group[k] != rows.which) {
            continue;
        }
        let q = dof_row[k];
        let blk = row_block[q];
        let first = block_start[blk];
        let m = block_start[blk + 1u] - first;
        let row = block_entries[blk] + (q - first) * m;
        for (var e2 = lo; e2 < hi; e2 = e2 + 1u) {
            let k2 = b_col_idx[e2];
            if (dof_group[k2] != rows.which) {
                continue;
            }
            let q2 = dof_row[k2];
            if (q2 >= first && q2 < first + m) {
                s = s + b_values[e] * inverses[row + q2 - first] * b_values[e2];
            }
        }
    }
    s_hat[r] = s_hat[r] + s;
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
