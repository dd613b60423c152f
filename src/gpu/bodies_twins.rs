//! CPU twins of bodies.wgsl, in f32 and in the kernels' order.

use super::bodies::{BodyParams, RigidParts};
use super::contact_twins::{column, column_span, periodic_dx, Grid};
use crate::fem::moments::{lower_twice, product, P2_QUADRATIC};

/// Twin of rigid_extract: (V̂, ω) per slot, None where a particle covers nothing (unchanged).
pub fn rigid_extract(bp: &BodyParams, parts: &RigidParts, tri_nodes: &[u32], u: &[f32]) -> Vec<Option<([f32; 2], f32)>> {
    let nn = bp.n_nodes as usize;
    let quad = |a: usize, p: usize| P2_QUADRATIC[a][p] as f32;
    (0..bp.n_particles as usize)
        .map(|i| {
            let mut lanes = [[0.0f32; 5]; 64];
            for (l, lane) in lanes.iter_mut().enumerate() {
                let mut q = parts.start[i] as usize + l;
                while q < parts.start[i + 1] as usize {
                    let (m3, m2) = lower_twice(&parts.moments[q]);
                    let m0 = (m2[0] + m2[1] + m2[2]) + (m2[1] + m2[3] + m2[4]) + (m2[2] + m2[4] + m2[5]);
                    let c = &parts.corners[q];
                    let r = [[c[0], c[1]], [c[2], c[3]], [c[4], c[5]]];
                    let t = parts.elem[q] as usize;
                    let (mut uq, mut torque) = ([0.0f32; 2], 0.0f32);
                    for a in 0..6 {
                        let node = tri_nodes[6 * t + a] as usize;
                        let ua = [u[node], u[nn + node]];
                        let mut na = 0.0f32;
                        for p in 0..6 {
                            na += quad(a, p) * m2[p];
                        }
                        uq = [uq[0] + na * ua[0], uq[1] + na * ua[1]];
                        for (k, rk) in r.iter().enumerate() {
                            let mut nk = 0.0f32;
                            for p in 0..6 {
                                nk += quad(a, p) * m3[product(k, p)];
                            }
                            torque += nk * (-rk[1] * ua[0] + rk[0] * ua[1]);
                        }
                    }
                    let mut inertia = 0.0f32;
                    for k in 0..3 {
                        for m in 0..3 {
                            inertia += (r[k][0] * r[m][0] + r[k][1] * r[m][1]) * m2[product(k, m)];
                        }
                    }
                    lane[0] += uq[0];
                    lane[1] += uq[1];
                    lane[2] += m0;
                    lane[3] += torque;
                    lane[4] += inertia;
                    q += 64;
                }
            }
            let mut s = 32;
            while s > 0 {
                for l in 0..s {
                    for k in 0..5 {
                        lanes[l][k] += lanes[l + s][k];
                    }
                }
                s /= 2;
            }
            let a = lanes[0];
            (a[2] > 0.0).then(|| ([a[0] / a[2], a[1] / a[2]], a[3] / a[4]))
        })
        .collect()
}

/// Twin of correct_velocity: u at the nodes inside a particle set to its rigid motion.
pub fn correct_velocity(bp: &BodyParams, shape: &[[f32; 4]], grid: &Grid, v: &[[f32; 2]], omega: &[f32], nodes: &[[f32; 2]], u: &mut [f32]) {
    let nn = bp.n_nodes as usize;
    let k = (bp.r_max / bp.cell).ceil() as i32;
    for (a, p) in nodes.iter().enumerate() {
        let cx = (((p[0] - bp.lo[0]) / bp.cell).floor().max(0.0) as u32).min(bp.grid_nx - 1) as i32;
        let cy = (((p[1] - bp.lo[1]) / bp.cell).floor().max(0.0) as u32).min(bp.grid_ny - 1) as i32;
        let (x_first, x_count) = column_span(cx, k, bp.grid_nx, bp.period);
        for y in (cy - k).max(0)..=(cy + k).min(bp.grid_ny as i32 - 1) {
            for dx in 0..x_count {
                let c = (y as u32 * bp.grid_nx + column(x_first + dx, bp.grid_nx)) as usize;
                for &j in &grid.sorted[grid.cell_start[c] as usize..grid.cell_start[c + 1] as usize] {
                    let (j, b) = (j as usize, shape[j as usize]);
                    let d = [periodic_dx(p[0] - b[0], bp.period), p[1] - b[1]];
                    if b[2] > 0.0 && d[0] * d[0] + d[1] * d[1] < b[2] * b[2] {
                        u[a] = v[j][0] - omega[j] * d[1];
                        u[nn + a] = v[j][1] + omega[j] * d[0];
                    }
                }
            }
        }
    }
}

/// Twin of move_bodies.
pub fn move_bodies(bp: &BodyParams, shape: &mut [[f32; 4]], v: &[[f32; 2]], omega: &[f32], theta: &mut [f32], removed: &mut [u32]) {
    for i in 0..bp.n_particles as usize {
        if shape[i][2] <= 0.0 {
            continue;
        }
        let mut x = [shape[i][0] + bp.dt * v[i][0], shape[i][1] + bp.dt * v[i][1]];
        if bp.period > 0.0 {
            x[0] -= bp.period * (x[0] / bp.period).floor();
        }
        theta[i] += bp.dt * omega[i];
        shape[i][0] = x[0];
        shape[i][1] = x[1];
        if x[0] > bp.outlet_x {
            removed[i] = bp.step;
            shape[i][2] = if bp.inlet_x > -1.0e38 { -shape[i][2] } else { 0.0 };
        }
    }
}

/// Twin of reinject_bodies: the marked slots in slot order, each back at the inlet where it
/// overlaps nothing (found through the contact grid, `vmax` being the contact stage's max |V̂|,
/// and among those re-injected before it), else removed.
pub fn reinject_bodies(bp: &BodyParams, shape: &mut [[f32; 4]], grid: &Grid, vmax: f32, v: &mut [[f32; 2]], omega: &mut [f32]) {
    let k = 2 + (2.0 * bp.dt * vmax / bp.cell).ceil() as i32;
    let exits: Vec<usize> = (0..bp.n_particles as usize).filter(|&i| shape[i][2] < 0.0).collect();
    let overlaps = |c: [f32; 2], r: f32, b: [f32; 4]| {
        let d = [c[0] - b[0], c[1] - b[1]];
        b[2] > 0.0 && (d[0] * d[0] + d[1] * d[1]).sqrt() <= r + b[2]
    };
    for (e, &i) in exits.iter().enumerate() {
        let r = -shape[i][2];
        let c = [bp.inlet_x + 1.05 * r, shape[i][1]];
        let cx = (((c[0] - bp.lo[0]) / bp.cell).floor().max(0.0) as u32).min(bp.grid_nx - 1) as i32;
        let cy = (((c[1] - bp.lo[1]) / bp.cell).floor().max(0.0) as u32).min(bp.grid_ny - 1) as i32;
        let mut free = true;
        for y in (cy - k).max(0)..=(cy + k).min(bp.grid_ny as i32 - 1) {
            for x in (cx - k).max(0)..=(cx + k).min(bp.grid_nx as i32 - 1) {
                let cell = (y as u32 * bp.grid_nx + x as u32) as usize;
                for &j in &grid.sorted[grid.cell_start[cell] as usize..grid.cell_start[cell + 1] as usize] {
                    free &= j as usize == i || !overlaps(c, r, shape[j as usize]);
                }
            }
        }
        free &= exits[..e].iter().all(|&j| !overlaps(c, r, shape[j]));
        if free {
            shape[i] = [c[0], c[1], r, shape[i][3]];
            v[i] = [0.0; 2];
            omega[i] = 0.0;
        } else {
            shape[i][2] = 0.0;
        }
    }
}

/// Twin of table_drift: the f32 bits of the largest move from `table` to `shape` (infinity
/// where a radius changed), folded into `drift` as atomicMax does.
pub fn table_drift(bp: &BodyParams, shape: &[[f32; 4]], table: &[[f32; 4]], drift: u32) -> u32 {
    (0..bp.n_particles as usize).fold(drift, |d, i| {
        let (now, then) = (shape[i], table[i]);
        let moved = match now[2] == then[2] {
            true => {
                let (dx, dy) = (periodic_dx(now[0] - then[0], bp.period), now[1] - then[1]);
                (dx * dx + dy * dy).sqrt().to_bits()
            }
            false => f32::INFINITY.to_bits(),
        };
        d.max(moved)
    })
}
