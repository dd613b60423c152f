//! CPU twins of broad_phase.wgsl, contact.wgsl and scan.wgsl: the same arithmetic in f32 and
//! the same order, so tests hold each kernel to its twin on the same input. Kernels that use
//! integer atomics are twinned by their result after the per-list sort, which is unique.

use super::contact::{cslot, ContactParams, FIRST_WALL_KEY, MAX_WALLS, NO_PARTNER};
use crate::particles::contact::Method;

pub fn exclusive_scan(counts: &[u32]) -> Vec<u32> {
    let mut out = Vec::with_capacity(counts.len() + 1);
    let mut run = 0u32;
    for &c in counts {
        out.push(run);
        run += c;
    }
    out.push(run);
    out
}

/// scan_tile_sums: the sum of each tile of `tile` counts (the last one maybe short).
pub fn scan_tile_sums(counts: &[u32], tile: usize) -> Vec<u32> {
    counts.chunks(tile).map(|c| c.iter().sum()).collect()
}

/// scan_tiles: each tile's exclusive sums from its offset (`tile_offsets`: the tile sums'
/// exclusive scan, with the total after them), and the total after all.
pub fn scan_tiles(counts: &[u32], tile: usize, tile_offsets: &[u32]) -> Vec<u32> {
    let mut out: Vec<u32> = counts.chunks(tile).zip(tile_offsets).flat_map(|(c, &start)| exclusive_scan(c)[..c.len()].iter().map(|x| x + start).collect::<Vec<_>>()).collect();
    out.push(tile_offsets[counts.len().div_ceil(tile)]);
    out
}

fn cell_at(prm: &ContactParams, p: [f32; 2]) -> u32 {
    let cx = (((p[0] - prm.lo[0]) / prm.cell).floor().max(0.0) as u32).min(prm.grid_nx - 1);
    let cy = (((p[1] - prm.lo[1]) / prm.cell).floor().max(0.0) as u32).min(prm.grid_ny - 1);
    cy * prm.grid_nx + cx
}

/// The particle grid: each particle's cell, the cell starts, and the particles sorted by cell
/// (by index within a cell).
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    pub cell_of: Vec<u32>,
    pub cell_start: Vec<u32>,
    pub sorted: Vec<u32>,
}

/// Twin of grid_clear, grid_count, exclusive_scan, grid_fill and grid_sort.
pub fn grid(prm: &ContactParams, shape: &[[f32; 4]]) -> Grid {
    let n_cells = (prm.grid_nx * prm.grid_ny) as usize;
    let cell_of: Vec<u32> = shape.iter().map(|s| if s[2] <= 0.0 { NO_PARTNER } else { cell_at(prm, [s[0], s[1]]) }).collect();
    let mut count = vec![0u32; n_cells];
    for &c in cell_of.iter().filter(|&&c| c != NO_PARTNER) {
        count[c as usize] += 1;
    }
    let cell_start = exclusive_scan(&count);
    let mut fill = vec![0u32; n_cells];
    let mut sorted = vec![0u32; *cell_start.last().unwrap() as usize];
    for (i, &c) in cell_of.iter().enumerate().filter(|(_, &c)| c != NO_PARTNER) {
        sorted[(cell_start[c as usize] + fill[c as usize]) as usize] = i as u32;
        fill[c as usize] += 1;
    }
    Grid { cell_of, cell_start, sorted }
}

/// The inputs of the constraint kernels.
pub struct ConstraintInputs<'a> {
    pub prm: &'a ContactParams,
    pub shape: &'a [[f32; 4]],
    pub grid: &'a Grid,
    pub solids: &'a [[f32; 4]],
    pub wall_cells: &'a [u32],
    pub vmax: f32,
    /// The previous step's (start, pairs, λ), for the warm start.
    #[allow(clippy::type_complexity)] // a one-off tuple, named where it is used
    pub prev: Option<(&'a [u32], &'a [[u32; 2]], &'a [f32])>,
}

/// The constraints of all particles, grouped by first particle.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Constraints {
    pub owned_start: Vec<u32>,
    pub pairs: Vec<[u32; 2]>,
    pub geometry: Vec<[f32; 4]>,
    pub lambda: Vec<f32>,
}

fn wall_key(n: [f32; 2]) -> u32 {
    NO_PARTNER - (((n[1].atan2(n[0]) / std::f32::consts::TAU * 64.0 + 64.5).floor() as u32) % 64)
}

fn len2(d: [f32; 2]) -> f32 {
    (d[0] * d[0] + d[1] * d[1]).sqrt()
}

/// Twin of contact_common.wgsl's periodic_dx: the shortest offset along x.
pub fn periodic_dx(dx: f32, period: f32) -> f32 {
    if period > 0.0 {
        dx - period * (dx / period + 0.5).floor()
    } else {
        dx
    }
}

/// Twin of contact_common.wgsl's column_span: the first column within k of cx and how many.
pub fn column_span(cx: i32, k: i32, nx: u32, period: f32) -> (i32, i32) {
    if period > 0.0 {
        return if 2 * k + 1 >= nx as i32 { (0, nx as i32) } else { (cx - k, 2 * k + 1) };
    }
    let x0 = (cx - k).max(0);
    (x0, (cx + k).min(nx as i32 - 1) - x0 + 1)
}

/// Twin of contact_common.wgsl's column: a column index wrapped into the grid.
pub fn column(x: i32, nx: u32) -> u32 {
    x.rem_euclid(nx as i32) as u32
}

/// Particle i's constraints (key, gap, normal), in the kernel's order.
fn visit(t: &ConstraintInputs, i: usize) -> Vec<(u32, f32, [f32; 2])> {
    let (prm, s) = (t.prm, t.shape[i]);
    let mut out = Vec::new();
    if s[2] <= 0.0 {
        return out;
    }
    let m = 2.0 * prm.dt * t.vmax + prm.safety_rmin;
    let k = ((2.0 * prm.r_max + m) / prm.cell).ceil() as i32;
    let c = t.grid.cell_of[i];
    let (cx, cy) = ((c % prm.grid_nx) as i32, (c / prm.grid_nx) as i32);
    let (x_first, x_count) = column_span(cx, k, prm.grid_nx, prm.period);
    let ys = (cy - k).max(0)..=(cy + k).min(prm.grid_ny as i32 - 1);
    let cells = || ys.clone().flat_map(move |y| (0..x_count).map(move |dx| (y as u32 * prm.grid_nx + column(x_first + dx, prm.grid_nx)) as usize));
    for c in cells() {
        for &j in &t.grid.sorted[t.grid.cell_start[c] as usize..t.grid.cell_start[c + 1] as usize] {
            if j as usize <= i {
                continue;
            }
            let q = t.shape[j as usize];
            let d = [periodic_dx(q[0] - s[0], prm.period), q[1] - s[1]];
            let len = len2(d).max(1e-30);
            let gap = len - s[2] - q[2];
            if gap < m {
                out.push((j, gap, [d[0] / len, d[1] / len]));
            }
        }
    }
    let mut walls: Vec<(f32, [f32; 2])> = Vec::new();
    for c in cells() {
        for &w in &t.wall_cells[t.wall_cells[c] as usize..t.wall_cells[c + 1] as usize] {
            let seg = t.solids[w as usize];
            let e = [seg[2] - seg[0], seg[3] - seg[1]];
            let tt = (((s[0] - seg[0]) * e[0] + (s[1] - seg[1]) * e[1]) / (e[0] * e[0] + e[1] * e[1])).clamp(0.0, 1.0);
            let d = [s[0] - (seg[0] + tt * e[0]), s[1] - (seg[1] + tt * e[1])];
            let dist = len2(d);
            if dist - s[2] >= m || dist < 1e-30 {
                continue;
            }
            let n = [d[0] / dist, d[1] / dist];
            match walls.iter().position(|w| w.1[0] * n[0] + w.1[1] * n[1] > 0.999) {
                Some(b) if dist - s[2] < walls[b].0 => walls[b] = (dist - s[2], n),
                Some(_) => {}
                None if walls.len() < MAX_WALLS => walls.push((dist - s[2], n)),
                None => {}
            }
        }
    }
    out.extend(walls.iter().map(|&(gap, n)| (wall_key(n), gap, n)));
    for o in 0..prm.n_obstacles as usize {
        let ob = t.solids[prm.n_walls as usize + o];
        let d = [periodic_dx(s[0] - ob[0], prm.period), s[1] - ob[1]];
        let dist = len2(d).max(1e-30);
        let gap = dist - ob[2] - s[2];
        if gap < m {
            let n = [d[0] / dist, d[1] / dist];
            out.push((wall_key(n), gap, n));
        }
    }
    out
}

/// Twin of constraints_count.
pub fn constraints_count(t: &ConstraintInputs) -> Vec<u32> {
    (0..t.shape.len()).map(|i| visit(t, i).len() as u32).collect()
}

/// Twin of constraints_count, exclusive_scan and constraints_fill (up to the capacity).
pub fn constraints(t: &ConstraintInputs) -> Constraints {
    let owned_start = exclusive_scan(&constraints_count(t));
    let mut out = Constraints { owned_start, ..Default::default() };
    for i in 0..t.shape.len() {
        for (key, gap, n) in visit(t, i) {
            if out.pairs.len() >= t.prm.capacity as usize {
                return out;
            }
            let warm = t.prev.map_or(0.0, |(start, pairs, lambda)| {
                let end = (start[i + 1] as usize).min(lambda.len());
                (start[i] as usize..end).find(|&a| pairs[a][1] == key).map_or(0.0, |a| lambda[a])
            });
            out.pairs.push([i as u32, key]);
            out.geometry.push([gap, n[0], n[1], 0.0]);
            out.lambda.push(warm);
        }
    }
    out
}

fn is_pair(c: [u32; 2]) -> bool {
    c[1] < FIRST_WALL_KEY
}

/// Twin of adjacency_clear, adjacency_count, exclusive_scan, adjacency_fill, adjacency_sort:
/// each particle's constraints in increasing index order.
pub fn adjacency(n_particles: usize, pairs: &[[u32; 2]]) -> (Vec<u32>, Vec<u32>) {
    let mut degree = vec![0u32; n_particles];
    for &c in pairs {
        degree[c[0] as usize] += 1;
        if is_pair(c) {
            degree[c[1] as usize] += 1;
        }
    }
    let start = exclusive_scan(&degree);
    let mut fill = vec![0u32; n_particles];
    let mut adj = vec![0u32; *start.last().unwrap() as usize];
    for (k, &c) in pairs.iter().enumerate() {
        for p in std::iter::once(c[0]).chain(is_pair(c).then_some(c[1])) {
            adj[(start[p as usize] + fill[p as usize]) as usize] = k as u32;
            fill[p as usize] += 1;
        }
    }
    (start, adj)
}

/// Twin of particle_speed and the max reduction: max |V̂| over the particles present.
pub fn particle_speed(shape: &[[f32; 4]], v_hat: &[[f32; 2]]) -> f32 {
    shape.iter().zip(v_hat).filter(|(s, _)| s[2] > 0.0).map(|(_, v)| len2(*v)).fold(0.0, f32::max)
}

/// Twin of contact_bound, its max reduction and contact_setup: ρ.
pub fn contact_setup(prm: &ContactParams, shape: &[[f32; 4]], pairs: &[[u32; 2]], adj_start: &[u32]) -> f32 {
    let degree = |i: u32| (adj_start[i as usize + 1] - adj_start[i as usize]) as f32;
    let bound = pairs.iter().map(|&c| degree(c[0]) * shape[c[0] as usize][3] + if is_pair(c) { degree(c[1]) * shape[c[1] as usize][3] } else { 0.0 }).fold(0.0, f32::max);
    if bound > 0.0 {
        1.0 / (prm.dt * prm.dt * bound)
    } else {
        0.0
    }
}

/// The device's view of one projection problem.
pub struct Projection<'a> {
    pub prm: &'a ContactParams,
    pub shape: &'a [[f32; 4]],
    pub v_hat: &'a [[f32; 2]],
    pub pairs: &'a [[u32; 2]],
    pub geometry: &'a [[f32; 4]],
    pub adj_start: &'a [u32],
    pub adj: &'a [u32],
}

/// Twin of contact_velocity: V̂ + Δt M⁻¹ Gᵀ λ.
pub fn contact_velocity(p: &Projection, lam: &[f32]) -> Vec<[f32; 2]> {
    (0..p.shape.len())
        .map(|i| {
            let mut acc = [0.0f32; 2];
            for &k in &p.adj[p.adj_start[i] as usize..p.adj_start[i + 1] as usize] {
                let c = p.pairs[k as usize];
                let sign = if is_pair(c) && c[0] as usize == i { -1.0 } else { 1.0 };
                let l = sign * lam[k as usize];
                acc[0] += l * p.geometry[k as usize][1];
                acc[1] += l * p.geometry[k as usize][2];
            }
            let s = p.prm.dt * p.shape[i][3];
            [p.v_hat[i][0] + s * acc[0], p.v_hat[i][1] + s * acc[1]]
        })
        .collect()
}

fn gap_after(p: &Projection, k: usize, v: &[[f32; 2]]) -> f32 {
    let (c, g) = (p.pairs[k], p.geometry[k]);
    let a = v[c[0] as usize];
    let rel = if is_pair(c) {
        let b = v[c[1] as usize];
        [b[0] - a[0], b[1] - a[1]]
    } else {
        a
    };
    g[0] + p.prm.dt * (g[1] * rel[0] + g[2] * rel[1])
}

/// Twin of contact_dual: new λ from y and V(y); returns the uphill terms −g (λ − λ_prev).
pub fn contact_dual(p: &Projection, rho: f32, y: &[f32], vy: &[[f32; 2]], lam: &mut [f32], lam_prev: &mut [f32]) -> Vec<f32> {
    (0..p.pairs.len())
        .map(|k| {
            let g = gap_after(p, k, vy);
            let new = (y[k] - rho * g).max(0.0);
            lam_prev[k] = lam[k];
            lam[k] = new;
            -g * (new - lam_prev[k])
        })
        .collect()
}

/// Twin of nesterov_momentum on (t_k, β) given the uphill sum.
pub fn nesterov_momentum(s: &mut [f32], uphill: f32) {
    let t = s[cslot::T_K];
    if uphill < 0.0 {
        s[cslot::T_K] = 1.0;
        s[cslot::BETA] = 0.0;
    } else {
        let t_next = 0.5 * (1.0 + (1.0 + 4.0 * t * t).sqrt());
        s[cslot::BETA] = (t - 1.0) / t_next;
        s[cslot::T_K] = t_next;
    }
}

pub fn contact_extrapolate(beta: f32, lam: &[f32], lam_prev: &[f32], y: &mut [f32]) {
    for k in 0..lam.len() {
        y[k] = (lam[k] + beta * (lam[k] - lam_prev[k])).max(0.0);
    }
}

/// Twin of contact_residual and its reductions: (largest violation, largest complementarity
/// defect, active constraints) at V(λ).
pub fn contact_residual(p: &Projection, lam: &[f32], v: &[[f32; 2]]) -> (f32, f32, usize) {
    let (mut viol, mut comp, mut active) = (0.0f32, 0.0f32, 0);
    for k in 0..p.pairs.len() {
        let g = gap_after(p, k, v);
        viol = viol.max((-g).max(0.0));
        if lam[k] > 0.0 {
            comp = comp.max(g.abs());
            active += 1;
        }
    }
    (viol, comp, active)
}

/// The device iteration on the host: `iterations` dual steps from λ (in/out), returning V(λ).
pub fn iterate(p: &Projection, method: Method, lam: &mut [f32], iterations: usize) -> Vec<[f32; 2]> {
    let rho = contact_setup(p.prm, p.shape, p.pairs, p.adj_start);
    let mut s = [0.0f32; cslot::COUNT];
    s[cslot::T_K] = 1.0;
    let mut y = lam.to_vec();
    let mut prev = vec![0.0f32; lam.len()];
    for _ in 0..iterations {
        let vy = contact_velocity(p, &y);
        let uphill_terms = contact_dual(p, rho, &y, &vy, lam, &mut prev);
        if method == Method::Nesterov {
            let uphill = super::twins::reduce_partials(&super::twins::dot_partial(&uphill_terms, &vec![1.0; uphill_terms.len()], super::pcg::reduction_slices(p.prm.capacity as usize).0 as usize));
            nesterov_momentum(&mut s, uphill);
        }
        contact_extrapolate(s[cslot::BETA], lam, &prev, &mut y);
    }
    contact_velocity(p, lam)
}
