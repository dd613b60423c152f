//! Point location on a triangle mesh through a background bucket grid.

use super::Mesh;

/// A point found in (or clamped onto) a triangle, with its barycentric coordinates.
#[derive(Clone, Copy, Debug)]
pub struct Located {
    pub triangle: usize,
    pub bary: [f64; 3],
    /// True when the point lay outside the mesh and was moved to the nearest point of it.
    pub clamped: bool,
}

pub struct PointLocator {
    lo: [f64; 2],
    cell: [f64; 2],
    n: [usize; 2],
    start: Vec<u32>,
    items: Vec<u32>,
    vertices: Vec<[[f64; 2]; 3]>,
}

impl PointLocator {
    pub fn new(mesh: &Mesh) -> Self {
        let (lo, hi) = mesh.bounds();
        let nt = mesh.triangles.len();
        let extent = [(hi[0] - lo[0]).max(1e-300), (hi[1] - lo[1]).max(1e-300)];
        // About one triangle per cell on average.
        let per = (extent[0] * extent[1] / nt as f64).sqrt();
        let n = [((extent[0] / per).ceil() as usize).clamp(1, 4096), ((extent[1] / per).ceil() as usize).clamp(1, 4096)];
        let cell = [extent[0] / n[0] as f64, extent[1] / n[1] as f64];
        let vertices: Vec<[[f64; 2]; 3]> = mesh.triangles.iter().map(|t| t.map(|i| mesh.points[i])).collect();
        let mut loc = PointLocator { lo, cell, n, start: vec![0; n[0] * n[1] + 1], items: Vec::new(), vertices };
        let ranges: Vec<[usize; 4]> = loc.vertices.iter().map(|v| loc.cell_range(v)).collect();
        for r in &ranges {
            for j in r[2]..=r[3] {
                for i in r[0]..=r[1] {
                    loc.start[j * n[0] + i + 1] += 1;
                }
            }
        }
        for k in 0..n[0] * n[1] {
            loc.start[k + 1] += loc.start[k];
        }
        let mut fill = loc.start.clone();
        loc.items = vec![0; *loc.start.last().unwrap() as usize];
        for (t, r) in ranges.iter().enumerate() {
            for j in r[2]..=r[3] {
                for i in r[0]..=r[1] {
                    let c = j * n[0] + i;
                    loc.items[fill[c] as usize] = t as u32;
                    fill[c] += 1;
                }
            }
        }
        loc
    }

    fn cell_of(&self, x: f64, k: usize) -> usize {
        (((x - self.lo[k]) / self.cell[k]).floor().max(0.0) as usize).min(self.n[k] - 1)
    }

    fn cell_range(&self, v: &[[f64; 2]; 3]) -> [usize; 4] {
        let (mut a, mut b) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in v {
            for k in 0..2 {
                a[k] = a[k].min(p[k]);
                b[k] = b[k].max(p[k]);
            }
        }
        [self.cell_of(a[0], 0), self.cell_of(b[0], 0), self.cell_of(a[1], 1), self.cell_of(b[1], 1)]
    }

    fn bary(&self, t: usize, p: [f64; 2]) -> [f64; 3] {
        barycentric(&self.vertices[t], p)
    }

    /// The triangle holding `p`, or the nearest point of the mesh when `p` lies outside it.
    pub fn locate(&self, p: [f64; 2]) -> Located {
        let (ci, cj) = (self.cell_of(p[0], 0), self.cell_of(p[1], 1));
        let c = cj * self.n[0] + ci;
        let inside_grid = p[0] >= self.lo[0] && p[1] >= self.lo[1] && ci < self.n[0] && cj < self.n[1];
        if inside_grid {
            for &t in &self.items[self.start[c] as usize..self.start[c + 1] as usize] {
                let b = self.bary(t as usize, p);
                if b.iter().all(|&x| x >= -1e-12) {
                    return Located { triangle: t as usize, bary: b, clamped: false };
                }
            }
        }
        self.nearest(p, ci, cj)
    }

    /// Searches rings of cells around (ci, cj) for the triangle nearest to `p`.
    fn nearest(&self, p: [f64; 2], ci: usize, cj: usize) -> Located {
        let mut best: Option<(f64, usize, [f64; 3])> = None;
        let cmin = self.cell[0].min(self.cell[1]);
        for ring in 0..self.n[0].max(self.n[1]) {
            let (i0, i1) = (ci.saturating_sub(ring), (ci + ring).min(self.n[0] - 1));
            let (j0, j1) = (cj.saturating_sub(ring), (cj + ring).min(self.n[1] - 1));
            for j in j0..=j1 {
                for i in i0..=i1 {
                    if ring > 0 && i != i0 && i != i1 && j != j0 && j != j1 {
                        continue;
                    }
                    let c = j * self.n[0] + i;
                    for &t in &self.items[self.start[c] as usize..self.start[c + 1] as usize] {
                        let (d, b) = closest_on_triangle(&self.vertices[t as usize], p);
                        if best.is_none_or(|(bd, _, _)| d < bd) {
                            best = Some((d, t as usize, b));
                        }
                    }
                }
            }
            if let Some((d, t, b)) = best {
                // Everything in rings beyond this one is at least `ring * cmin` away.
                if d <= ring as f64 * cmin {
                    return Located { triangle: t, bary: b, clamped: d > 0.0 };
                }
            }
        }
        let (d, t, b) = best.expect("mesh has triangles");
        Located { triangle: t, bary: b, clamped: d > 0.0 }
    }
}

pub fn barycentric(v: &[[f64; 2]; 3], p: [f64; 2]) -> [f64; 3] {
    let det = (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[2][0] - v[0][0]) * (v[1][1] - v[0][1]);
    let l1 = ((p[0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[2][0] - v[0][0]) * (p[1] - v[0][1])) / det;
    let l2 = ((v[1][0] - v[0][0]) * (p[1] - v[0][1]) - (p[0] - v[0][0]) * (v[1][1] - v[0][1])) / det;
    [1.0 - l1 - l2, l1, l2]
}

/// Distance from `p` to the triangle and barycentric coordinates of the closest point.
fn closest_on_triangle(v: &[[f64; 2]; 3], p: [f64; 2]) -> (f64, [f64; 3]) {
    let b = barycentric(v, p);
    if b.iter().all(|&x| x >= 0.0) {
        return (0.0, b);
    }
    let mut best = (f64::INFINITY, [0.0; 3]);
    for k in 0..3 {
        let (a, c) = (v[k], v[(k + 1) % 3]);
        let e = [c[0] - a[0], c[1] - a[1]];
        let s = (((p[0] - a[0]) * e[0] + (p[1] - a[1]) * e[1]) / (e[0] * e[0] + e[1] * e[1])).clamp(0.0, 1.0);
        let q = [a[0] + s * e[0], a[1] + s * e[1]];
        let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
        if d < best.0 {
            let mut bb = [0.0; 3];
            bb[k] = 1.0 - s;
            bb[(k + 1) % 3] = s;
            best = (d, bb);
        }
    }
    best
}

impl PointLocator {
    /// The bucket grid: lower corner, cell size, cells per direction, and the CSR lists of
    /// triangles per cell (row-major, x fastest), for kernels that locate points themselves.
    #[allow(clippy::type_complexity)] // a one-off tuple, named where it is used
    pub fn grid(&self) -> ([f64; 2], [f64; 2], [usize; 2], &[u32], &[u32]) {
        (self.lo, self.cell, self.n, &self.start, &self.items)
    }

    /// Triangles whose bucket cells overlap the box [lo, hi] (a superset of those touching it).
    pub fn triangles_in_box(&self, lo: [f64; 2], hi: [f64; 2]) -> Vec<usize> {
        let (i0, i1) = (self.cell_of(lo[0], 0), self.cell_of(hi[0], 0));
        let (j0, j1) = (self.cell_of(lo[1], 1), self.cell_of(hi[1], 1));
        let mut out = Vec::new();
        for j in j0..=j1 {
            for i in i0..=i1 {
                let c = j * self.n[0] + i;
                out.extend(self.items[self.start[c] as usize..self.start[c + 1] as usize].iter().map(|&t| t as usize));
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::channel;

    #[test]
    fn locates_inside_and_clamps_outside() {
        let m = channel(1.0, 0.5, 10, 5);
        let loc = PointLocator::new(&m);
        let l = loc.locate([0.33, 0.21]);
        assert!(!l.clamped);
        let t = m.triangles[l.triangle].map(|i| m.points[i]);
        let x: f64 = (0..3).map(|k| l.bary[k] * t[k][0]).sum();
        assert!((x - 0.33).abs() < 1e-14);
        let out = loc.locate([-0.2, 0.25]);
        assert!(out.clamped);
        let t = m.triangles[out.triangle].map(|i| m.points[i]);
        let x: f64 = (0..3).map(|k| out.bary[k] * t[k][0]).sum();
        let y: f64 = (0..3).map(|k| out.bary[k] * t[k][1]).sum();
        assert!(x.abs() < 1e-14 && (y - 0.25).abs() < 1e-12);
    }
}
