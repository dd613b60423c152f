//! CPU twins of the WGSL kernels, one function per entry point with the same name, in f32 and in
//! the kernels' own order of operations, so tests can hold each kernel against its twin on the
//! same input (and each twin against the f64 reference where one exists).

use super::locate::{MeshTables, TraceParams};

/// Workgroup size of the reductions (reduce.wgsl).
pub const REDUCE_GROUP: usize = 256;

fn row_times_x(row_ptr: &[u32], col_idx: &[u32], values: &[f32], x: &[f32], i: usize) -> f32 {
    let mut s = 0.0f32;
    for k in row_ptr[i] as usize..row_ptr[i + 1] as usize {
        s += values[k] * x[col_idx[k] as usize];
    }
    s
}

pub fn spmv(row_ptr: &[u32], col_idx: &[u32], values: &[f32], x: &[f32]) -> Vec<f32> {
    (0..row_ptr.len() - 1).map(|i| row_times_x(row_ptr, col_idx, values, x, i)).collect()
}

/// y += A x
pub fn spmv_add(row_ptr: &[u32], col_idx: &[u32], values: &[f32], x: &[f32], y: &mut [f32]) {
    y.iter_mut().enumerate().for_each(|(i, y)| *y += row_times_x(row_ptr, col_idx, values, x, i));
}

pub fn residual(row_ptr: &[u32], col_idx: &[u32], values: &[f32], x: &[f32], b: &[f32]) -> Vec<f32> {
    (0..row_ptr.len() - 1).map(|i| b[i] - row_times_x(row_ptr, col_idx, values, x, i)).collect()
}

pub fn axpy_scalar(y: &mut [f32], sign: f32, scalar: f32, x: &[f32]) {
    y.iter_mut().zip(x).for_each(|(y, x)| *y += sign * scalar * x);
}

pub fn xpay_scalar(y: &mut [f32], x: &[f32], scalar: f32) {
    y.iter_mut().zip(x).for_each(|(y, x)| *y = x + scalar * *y);
}

pub fn mul(x: &[f32], d: &[f32]) -> Vec<f32> {
    x.iter().zip(d).map(|(x, d)| x * d).collect()
}

pub fn copy(x: &[f32]) -> Vec<f32> {
    x.to_vec()
}

/// The workgroup tree of reduce.wgsl: 256 lanes, halving strides.
fn tree_sum(mut lanes: [f32; REDUCE_GROUP]) -> f32 {
    let mut s = REDUCE_GROUP / 2;
    while s > 0 {
        for t in 0..s {
            lanes[t] += lanes[t + s];
        }
        s /= 2;
    }
    lanes[0]
}

/// Partial sums of a·b, one per slice of `per_group` entries.
pub fn dot_partial(a: &[f32], b: &[f32], per_group: usize) -> Vec<f32> {
    let m = a.len().div_ceil(per_group).max(1);
    (0..m)
        .map(|g| {
            let (start, end) = (g * per_group, ((g + 1) * per_group).min(a.len()));
            let mut lanes = [0.0f32; REDUCE_GROUP];
            for (t, lane) in lanes.iter_mut().enumerate() {
                let mut i = start + t;
                while i < end {
                    *lane += a[i] * b[i];
                    i += REDUCE_GROUP;
                }
            }
            tree_sum(lanes)
        })
        .collect()
}

pub fn reduce_partials(partials: &[f32]) -> f32 {
    let mut lanes = [0.0f32; REDUCE_GROUP];
    for (t, lane) in lanes.iter_mut().enumerate() {
        let mut i = t;
        while i < partials.len() {
            *lane += partials[i];
            i += REDUCE_GROUP;
        }
    }
    tree_sum(lanes)
}

/// Maxima of non-negative values, one per slice of `per_group` entries (the same tree as sums).
pub fn max_partial(a: &[f32], per_group: usize) -> Vec<f32> {
    (0..a.len().div_ceil(per_group).max(1)).map(|g| a[g * per_group..((g + 1) * per_group).min(a.len())].iter().fold(0.0f32, |m, &x| m.max(x))).collect()
}

pub fn reduce_max(partials: &[f32]) -> f32 {
    partials.iter().fold(0.0f32, |m, &x| m.max(x))
}

/// Slots of the CG scalar buffer (pcg.wgsl).
pub mod slot {
    pub const RZ: usize = 0;
    pub const PAP: usize = 1;
    pub const ALPHA: usize = 2;
    pub const RZ_NEW: usize = 3;
    pub const BETA: usize = 4;
    pub const TRUE_RR: usize = 5;
    pub const BB: usize = 6;
    /// PCG only: the recurrence residual r·r at a convergence check.
    pub const RECURRENCE_RR: usize = 7;
    pub const COUNT: usize = 8;
    /// PCG's gate (pcg.wgsl): tol², done, iterations, best true r·r, iterations since it,
    /// converged; a PCG's scalars hold PCG_COUNT.
    pub const TOL_RR: usize = 8;
    pub const DONE: usize = 9;
    pub const ITERATIONS: usize = 10;
    pub const BEST_RR: usize = 11;
    pub const SINCE_BEST: usize = 12;
    pub const CONVERGED: usize = 13;
    pub const PCG_COUNT: usize = 14;
}

pub fn cg_alpha(s: &mut [f32]) {
    let d = s[slot::PAP];
    s[slot::ALPHA] = if d != 0.0 { s[slot::RZ] / d } else { 0.0 };
}

pub fn cg_beta(s: &mut [f32]) {
    let d = s[slot::RZ];
    s[slot::BETA] = if d != 0.0 { s[slot::RZ_NEW] / d } else { 0.0 };
    s[slot::RZ] = s[slot::RZ_NEW];
}

/// pcg.wgsl's stall rule: the f32 floor's squared gap and the iterations before it is
/// believed, the squared gap of a stall, and iterations without a 1% fall.
pub const FLOOR_GAP2: f32 = 1e-4;
pub const FLOOR_AFTER: f32 = 10.0;
pub const STALL_GAP2: f32 = 1e-2;
pub const STALL_ITERATIONS: f32 = 30.0;
pub const GIVE_UP_ITERATIONS: f32 = 1000.0;

pub fn cg_open(s: &mut [f32], args: &mut [u32], full: &[u32]) {
    args.copy_from_slice(full);
    s[slot::DONE] = 0.0;
    s[slot::ITERATIONS] = 0.0;
    s[slot::BEST_RR] = -1.0;
    s[slot::SINCE_BEST] = 0.0;
    s[slot::CONVERGED] = 0.0;
}

pub fn cg_check(s: &mut [f32], every: u32, args: &mut [u32]) {
    if s[slot::DONE] != 0.0 {
        return;
    }
    let bb = if s[slot::BB] > 0.0 { s[slot::BB] } else { 1.0 };
    let (rel2, rec2) = (s[slot::TRUE_RR] / bb, s[slot::RECURRENCE_RR] / bb);
    let improved = s[slot::BEST_RR] < 0.0 || rel2 < 0.9801 * s[slot::BEST_RR];
    let since = if improved { 0.0 } else { s[slot::SINCE_BEST] + every as f32 };
    let best = if improved { rel2 } else { s[slot::BEST_RR] };
    let converged = rel2 <= s[slot::TOL_RR];
    let iterations = s[slot::ITERATIONS] + every as f32;
    let stop = converged
        || !rel2.is_finite()
        || (rec2 < FLOOR_GAP2 * rel2 && iterations >= FLOOR_AFTER)
        || (since >= STALL_ITERATIONS && best < 1e-4 && rec2 < STALL_GAP2 * rel2)
        || since >= GIVE_UP_ITERATIONS;
    s[slot::ITERATIONS] = iterations;
    s[slot::BEST_RR] = best;
    s[slot::SINCE_BEST] = since;
    s[slot::CONVERGED] = if converged { 1.0 } else { 0.0 };
    s[slot::DONE] = if stop { 1.0 } else { 0.0 };
    if stop {
        args.fill(0);
    }
}

struct Loc {
    tri: usize,
    bary: [f32; 3],
}

fn bary_of(m: &MeshTables, t: usize, p: [f32; 2]) -> [f32; 3] {
    let [a, b, c] = [0, 1, 2].map(|k| m.vertices[m.tri_vertices[3 * t + k] as usize]);
    let det = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]);
    let l1 = ((p[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (p[1] - a[1])) / det;
    let l2 = ((b[0] - a[0]) * (p[1] - a[1]) - (p[0] - a[0]) * (b[1] - a[1])) / det;
    [1.0 - l1 - l2, l1, l2]
}

fn closest(m: &MeshTables, t: usize, p: [f32; 2]) -> ([f32; 3], f32) {
    let b = bary_of(m, t, p);
    if b.iter().all(|&x| x >= 0.0) {
        return (b, 0.0);
    }
    let mut best = ([0.0; 3], 3.0e38f32);
    for k in 0..3 {
        let a = m.vertices[m.tri_vertices[3 * t + k] as usize];
        let c = m.vertices[m.tri_vertices[3 * t + (k + 1) % 3] as usize];
        let e = [c[0] - a[0], c[1] - a[1]];
        let s = (((p[0] - a[0]) * e[0] + (p[1] - a[1]) * e[1]) / (e[0] * e[0] + e[1] * e[1])).clamp(0.0, 1.0);
        let q = [a[0] + s * e[0], a[1] + s * e[1]];
        let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
        if d < best.1 {
            let mut bb = [0.0; 3];
            bb[k] = 1.0 - s;
            bb[(k + 1) % 3] = s;
            best = (bb, d);
        }
    }
    best
}

fn min3(b: [f32; 3]) -> f32 {
    b[0].min(b[1]).min(b[2])
}

fn locate(m: &MeshTables, tp: &TraceParams, p0: [f32; 2]) -> Loc {
    let p = if tp.period > 0.0 { [p0[0] - tp.period * (p0[0] / tp.period).floor(), p0[1]] } else { p0 };
    let cell = |x: f32, k: usize, n: u32| ((((x - tp.lo[k]) / tp.cell[k]).floor().max(0.0)) as u32).min(n - 1);
    if tp.structured != 0 {
        let hi = [tp.lo[0] + tp.cell[0] * tp.grid_nx as f32, tp.lo[1] + tp.cell[1] * tp.grid_ny as f32];
        let q = [p[0].clamp(tp.lo[0], hi[0]), p[1].clamp(tp.lo[1], hi[1])];
        let t = (2 * (cell(q[1], 1, tp.grid_ny) * tp.grid_nx + cell(q[0], 0, tp.grid_nx))) as usize;
        let (b0, b1) = (bary_of(m, t, q), bary_of(m, t + 1, q));
        return if min3(b0) >= min3(b1) { Loc { tri: t, bary: b0 } } else { Loc { tri: t + 1, bary: b1 } };
    }
    let (ci, cj) = (cell(p[0], 0, tp.grid_nx), cell(p[1], 1, tp.grid_ny));
    let inside = p[0] >= tp.lo[0] && p[1] >= tp.lo[1] && (p[0] - tp.lo[0]) / tp.cell[0] < tp.grid_nx as f32 && (p[1] - tp.lo[1]) / tp.cell[1] < tp.grid_ny as f32;
    if inside {
        let c = (cj * tp.grid_nx + ci) as usize;
        for k in m.cell_start[c]..m.cell_start[c + 1] {
            let t = m.cell_items[k as usize] as usize;
            let b = bary_of(m, t, p);
            if b.iter().all(|&x| x >= -1e-6) {
                return Loc { tri: t, bary: b };
            }
        }
    }
    let (mut best, mut best_t) = (([0.0f32; 3], 3.0e38f32), 0usize);
    let cmin = tp.cell[0].min(tp.cell[1]);
    for ring in 0..tp.max_rings {
        let (i0, i1) = (ci.saturating_sub(ring), (ci + ring).min(tp.grid_nx - 1));
        let (j0, j1) = (cj.saturating_sub(ring), (cj + ring).min(tp.grid_ny - 1));
        for j in j0..=j1 {
            for i in i0..=i1 {
                if ring > 0 && i != i0 && i != i1 && j != j0 && j != j1 {
                    continue;
                }
                let c = (j * tp.grid_nx + i) as usize;
                for k in m.cell_start[c]..m.cell_start[c + 1] {
                    let t = m.cell_items[k as usize] as usize;
                    let q = closest(m, t, p);
                    if q.1 < best.1 {
                        best = q;
                        best_t = t;
                    }
                }
            }
        }
        if best.1 <= ring as f32 * cmin {
            break;
        }
    }
    Loc { tri: best_t, bary: best.0 }
}

fn velocity(m: &MeshTables, u: &[f32], at: &Loc) -> [f32; 2] {
    let l = at.bary;
    let w = [l[0] * (2.0 * l[0] - 1.0), l[1] * (2.0 * l[1] - 1.0), l[2] * (2.0 * l[2] - 1.0), 4.0 * l[0] * l[1], 4.0 * l[1] * l[2], 4.0 * l[2] * l[0]];
    let nn = m.n_nodes as usize;
    let mut out = [0.0f32; 2];
    for (k, wk) in w.iter().enumerate() {
        let a = m.tri_nodes[6 * at.tri + k] as usize;
        out[0] += wk * u[a];
        out[1] += wk * u[nn + a];
    }
    out
}

/// History velocity u^n ∘ X^n (BDF1) or ½(4 u^n ∘ X¹ − u^{n−1} ∘ X²) (BDF2) at each point.
pub fn trace_feet(tp: &TraceParams, m: &MeshTables, points: &[[f32; 2]], u_now: &[f32], u_prev: &[f32]) -> Vec<[f32; 2]> {
    let blend = |at: &Loc, a: f32, b: f32| {
        let (u, w) = (velocity(m, u_now, at), velocity(m, u_prev, at));
        [a * u[0] + b * w[0], a * u[1] + b * w[1]]
    };
    let trace_back = |x: [f32; 2], a: f32, b: f32| {
        let u0 = blend(&locate(m, tp, x), a, b);
        let xm = [x[0] - 0.5 * tp.dt * u0[0], x[1] - 0.5 * tp.dt * u0[1]];
        let um = blend(&locate(m, tp, xm), a, b);
        [x[0] - tp.dt * um[0], x[1] - tp.dt * um[1]]
    };
    points
        .iter()
        .map(|&x| {
            if tp.bdf2 != 0 {
                let x1 = trace_back(x, 1.5, -0.5);
                let x2 = trace_back(x1, 0.5, 0.5);
                let a = velocity(m, u_now, &locate(m, tp, x1));
                let b = velocity(m, u_prev, &locate(m, tp, x2));
                [0.5 * (4.0 * a[0] - b[0]), 0.5 * (4.0 * a[1] - b[1])]
            } else {
                velocity(m, u_now, &locate(m, tp, trace_back(x, 1.0, 0.0)))
            }
        })
        .collect()
}

/// Dense blocks of a block-Jacobi preconditioner, in the layout precond.wgsl reads (and
/// cluster.wgsl writes: `inverses` is empty where the device computes them). A group the
/// device listed from its own blocks (`BlockTables::shape`) holds the per-block tables only:
/// its per-row tables (`row_block`, `row_local`, `block_dofs`) are on the device alone.
#[derive(Clone, Debug, Default)]
pub struct BlockTables {
    pub row_block: Vec<u32>,
    pub row_local: Vec<u32>,
    pub block_start: Vec<u32>,
    pub block_entries: Vec<u32>,
    pub block_dofs: Vec<u32>,
    pub block_band: Vec<u32>,
    pub inverses: Vec<f32>,
}

impl BlockTables {
    /// From the blocks, all with inverses or all without.
    pub fn new(blocks: &[crate::cpu::Block]) -> BlockTables {
        let mut t = BlockTables { block_start: vec![0], block_entries: vec![0], ..Default::default() };
        let with_inverses = blocks.iter().any(|b| !b.inverse.is_empty());
        for (b, block) in blocks.iter().enumerate() {
            let m = block.dofs.len();
            assert_eq!(block.inverse.len(), if with_inverses { m * m } else { 0 });
            for i in 0..m {
                t.row_block.push(b as u32);
                t.row_local.push(i as u32);
            }
            t.block_dofs.extend(&block.dofs);
            t.block_band.push(block.band);
            t.inverses.extend(&block.inverse);
            t.block_start.push(t.block_dofs.len() as u32);
            t.block_entries.push(t.block_entries[b] + (m * m) as u32);
        }
        t
    }

    /// Entries of all the dense inverses.
    pub fn entries(&self) -> usize {
        *self.block_entries.last().expect("block_entries ends with the total") as usize
    }

    /// Rows of all the blocks (also where the per-row tables are the device's).
    pub fn rows(&self) -> usize {
        self.block_start.last().map_or(0, |&r| r as usize)
    }

    /// The per-block tables of the blocks whose rows start at `block_start` (the device's
    /// numbering, from any row) and whose half bands are `block_band`, renumbered from row 0;
    /// no per-row tables and no inverses.
    pub fn shape(block_start: &[u32], block_band: &[u32]) -> BlockTables {
        let first = block_start[0];
        let sizes = block_start.windows(2).map(|w| w[1] - w[0]);
        let block_entries = std::iter::once(0).chain(sizes.scan(0, |e, m| {
            *e += m * m;
            Some(*e)
        }));
        BlockTables { block_start: block_start.iter().map(|&r| r - first).collect(), block_entries: block_entries.collect(), block_band: block_band.to_vec(), ..Default::default() }
    }

    /// The blocks in consecutive groups whose inverses, and the f64 bands the device factorizes
    /// them in, each fit `max_bytes` (one storage binding): pipe-10k's inverses are about 7 GB,
    /// more than any binding holds. The groups cover disjoint rows, so their dispatches run in
    /// any order.
    pub fn groups(blocks: &[crate::cpu::Block], max_bytes: u64) -> Vec<BlockTables> {
        let starts = group_starts(blocks.iter().map(|b| (b.dofs.len() as u64, b.band)), max_bytes);
        starts.windows(2).map(|w| BlockTables::new(&blocks[w[0]..w[1]])).collect()
    }

    /// `groups`' groups of the blocks whose rows start at `block_start` (one more entry than
    /// blocks) with half bands `block_band`, as per-block tables (`shape`), each with its first
    /// block and first row in that numbering.
    pub fn shape_groups(block_start: &[u32], block_band: &[u32], max_bytes: u64) -> Vec<(BlockTables, [u32; 2])> {
        let sizes = block_start.windows(2).zip(block_band).map(|(w, &band)| ((w[1] - w[0]) as u64, band));
        let starts = group_starts(sizes, max_bytes);
        starts.windows(2).map(|w| (BlockTables::shape(&block_start[w[0]..=w[1]], &block_band[w[0]..w[1]]), [w[0] as u32, block_start[w[0]]])).collect()
    }
}

/// Where each group of `groups` starts over blocks of (rows, half band), and the end: a block
/// joins its group while the group's inverses and f64 bands stay within `max_bytes` (a block
/// beyond it alone has a group of its own).
fn group_starts(blocks: impl Iterator<Item = (u64, u32)>, max_bytes: u64) -> Vec<usize> {
    let mut starts = vec![0];
    let (mut count, mut bytes) = (0, 0u64);
    for (k, (m, band)) in blocks.enumerate() {
        let b = (4 * m * m).max(8 * m * (band as u64 + 1));
        if bytes + b > max_bytes && k > *starts.last().expect("starts at 0") {
            starts.push(k);
            bytes = 0;
        }
        bytes += b;
        count = k + 1;
    }
    if count > 0 {
        starts.push(count);
    }
    starts
}

/// z at the block rows = the block inverse times r on the block (z elsewhere unchanged); the
/// inverses are symmetric, so row i is read as column i, as the kernel reads it.
pub fn block_jacobi(t: &BlockTables, r: &[f32], z: &mut [f32]) {
    for q in 0..t.rows() {
        let (b, i) = (t.row_block[q] as usize, t.row_local[q] as usize);
        let first = t.block_start[b] as usize;
        let m = t.block_start[b + 1] as usize - first;
        let column = t.block_entries[b] as usize + i;
        let mut s = 0.0f32;
        for j in 0..m {
            s += t.inverses[column + j * m] * r[t.block_dofs[first + j] as usize];
        }
        z[t.block_dofs[q] as usize] = s;
    }
}

/// Each block's first entry in a group's band storage (m · (band + 1) entries per block, in
/// order), and the entries of all.
pub fn band_offsets(t: &BlockTables) -> (Vec<u32>, usize) {
    let mut entries = 0usize;
    let offsets = (0..t.block_band.len())
        .map(|b| {
            let at = entries as u32;
            entries += (t.block_start[b + 1] - t.block_start[b]) as usize * (t.block_band[b] as usize + 1);
            at
        })
        .collect();
    (offsets, entries)
}

/// The group's f32 band factors as band_solve.wgsl reads them (cluster_band's two copies).
pub struct BandFactors<'a> {
    pub tables: &'a BlockTables,
    pub offsets: &'a [u32],
    pub by_column: &'a [f32],
    pub by_row: &'a [f32],
}

/// z at the blocks' rows = L⁻ᵀ L⁻¹ r on every block (z elsewhere unchanged), as the kernel
/// sweeps: L t = r by columns (each row's t times its inverse pivot, the band's entry d = 0,
/// for the updates below it), y = t / diag, then Lᵀ x = y by rows from the bottom.
pub fn block_band_solve(f: &BandFactors, r: &[f32], z: &mut [f32]) {
    let t = f.tables;
    for b in 0..t.block_band.len() {
        let (first, m, w, base) = band_block(f, b);
        let mut y: Vec<f32> = (0..m).map(|i| r[t.block_dofs[first + i] as usize]).collect();
        for j in 0..m {
            let yj = y[j] * f.by_column[base + j * w];
            for d in 1..=(w - 1).min(m - 1 - j) {
                y[j + d] -= f.by_column[base + j * w + d] * yj;
            }
        }
        (0..m).for_each(|i| y[i] *= f.by_column[base + i * w]);
        for i in (0..m).rev() {
            let xi = y[i] * f.by_row[base + i * w];
            for d in 1..=(w - 1).min(i) {
                y[i - d] -= f.by_row[base + i * w + d] * xi;
            }
            z[t.block_dofs[first + i] as usize] = xi;
        }
    }
}

/// Block b's first row, size, band width and first band entry.
fn band_block(f: &BandFactors, b: usize) -> (usize, usize, usize, usize) {
    let t = f.tables;
    let first = t.block_start[b] as usize;
    (first, t.block_start[b + 1] as usize - first, t.block_band[b] as usize + 1, f.offsets[b] as usize)
}

/// outlet_backflow: each entry's term Σ coef · (u^n·n)⁻ in table order, and A's value there.
pub fn outlet_backflow(table: &crate::cpu::BackflowTable, base: &[f32], u: &[f32], n_nodes: usize) -> (Vec<f32>, Vec<f32>) {
    let inflow = |p: &crate::cpu::BackflowPoint| {
        let mut un = 0.0f32;
        for a in 0..3 {
            let node = p.nodes[a] as usize;
            un += p.phi[a] * (u[node] * p.normal[0] + u[n_nodes + node] * p.normal[1]);
        }
        (-un).max(0.0)
    };
    let term: Vec<f32> = (0..table.a_index.len())
        .map(|e| {
            let mut s = 0.0f32;
            for t in table.term_ptr[e] as usize..table.term_ptr[e + 1] as usize {
                s += table.term_coef[t] * inflow(&table.points[table.term_point[t] as usize]);
            }
            s
        })
        .collect();
    let values = base.iter().zip(&term).map(|(b, t)| b + t).collect();
    (term, values)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Blocks of 3, 5, 2 and 4 rows (half bands 1, 4, 1, 2) from row 0, split by several
    /// binding sizes: the groups by shape are the groups' per-block tables, each with its first
    /// block and row.
    #[test]
    fn groups_by_shape_are_the_groups_of_the_blocks() {
        let sizes = [3u32, 5, 2, 4];
        let bands = [1u32, 4, 1, 2];
        let mut start = vec![0u32];
        let blocks: Vec<crate::cpu::Block> = sizes
            .iter()
            .zip(bands)
            .map(|(&m, band)| {
                let first = *start.last().unwrap();
                start.push(first + m);
                crate::cpu::Block { dofs: (first..first + m).map(|d| 2 * d + 1).collect(), band, inverse: vec![] }
            })
            .collect();
        // Bytes per block: 48, 200, 32, 96. Every block alone, the last two together, the first
        // two and the last two, all in one.
        for (bytes, count) in [(1u64, 4), (200, 3), (256, 2), (u64::MAX, 1)] {
            let groups = BlockTables::groups(&blocks, bytes);
            let shaped = BlockTables::shape_groups(&start, &bands, bytes);
            assert_eq!((groups.len(), shaped.len()), (count, count), "{bytes} bytes per binding");
            let mut first = [0u32, 0];
            for (t, (s, at)) in groups.iter().zip(&shaped) {
                assert_eq!((&s.block_start, &s.block_entries, &s.block_band), (&t.block_start, &t.block_entries, &t.block_band));
                assert_eq!((s.rows(), *at), (t.rows(), first));
                assert!(s.row_block.is_empty() && s.block_dofs.is_empty(), "the rows are the device's");
                first = [first[0] + t.block_band.len() as u32, first[1] + t.rows() as u32];
            }
        }
        assert!(BlockTables::shape_groups(&[0], &[], 1 << 20).is_empty(), "no blocks, no groups");
    }
}
