//! Cell-list broad phase: every pair of disks whose gap is below a margin, in O(N).

use super::Particle;

/// The side of a cell-list's cells over `extent` (width, height) for `n` disks: no smaller than
/// `reach`, the largest distance that counts, nor so small that there are more than about 256
/// cells per disk (a few small disks spread far apart).
pub fn cell_size(reach: f64, extent: [f64; 2], n: usize) -> f64 {
    reach.max((extent[0] + extent[1]) / (16.0 * (n.max(1) as f64).sqrt()))
}

/// Pairs (i, j), i < j, with |x_i − x_j| − R_i − R_j < margin.
pub fn candidate_pairs(particles: &[Particle], margin: f64) -> Vec<(usize, usize)> {
    let n = particles.len();
    if n < 2 {
        return Vec::new();
    }
    let r_max = particles.iter().map(|p| p.radius).fold(0.0, f64::max);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in particles {
        for k in 0..2 {
            lo[k] = lo[k].min(p.x[k]);
            hi[k] = hi[k].max(p.x[k]);
        }
    }
    let cell = cell_size(2.0 * r_max + margin, [hi[0] - lo[0], hi[1] - lo[1]], n);
    let nx = ((hi[0] - lo[0]) / cell).floor() as usize + 1;
    let ny = ((hi[1] - lo[1]) / cell).floor() as usize + 1;
    let cell_of = |p: &Particle| -> usize {
        let i = (((p.x[0] - lo[0]) / cell).floor() as usize).min(nx - 1);
        let j = (((p.x[1] - lo[1]) / cell).floor() as usize).min(ny - 1);
        j * nx + i
    };
    // Counting sort of the particles by cell.
    let mut start = vec![0usize; nx * ny + 1];
    let cells: Vec<usize> = particles.iter().map(cell_of).collect();
    for &c in &cells {
        start[c + 1] += 1;
    }
    for c in 0..nx * ny {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut sorted = vec![0usize; n];
    for (k, &c) in cells.iter().enumerate() {
        sorted[fill[c]] = k;
        fill[c] += 1;
    }
    let mut pairs = Vec::new();
    for (i, p) in particles.iter().enumerate() {
        let (ci, cj) = (cells[i] % nx, cells[i] / nx);
        for j in cj.saturating_sub(1)..=(cj + 1).min(ny - 1) {
            for ii in ci.saturating_sub(1)..=(ci + 1).min(nx - 1) {
                let c = j * nx + ii;
                for &k in &sorted[start[c]..start[c + 1]] {
                    if k <= i {
                        continue;
                    }
                    let q = &particles[k];
                    let d = ((p.x[0] - q.x[0]).powi(2) + (p.x[1] - q.x[1]).powi(2)).sqrt() - p.radius - q.radius;
                    if d < margin {
                        pairs.push((i, k));
                    }
                }
            }
        }
    }
    pairs.sort_unstable();
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_disks_far_apart_get_a_bounded_grid_and_the_right_pairs() {
        // Cells of 2R would be 5e8 a side here.
        let disk = |id: usize, x: [f64; 2]| Particle { id, x, theta: 0.0, v: [0.0; 2], omega: 0.0, radius: 1e-9, density: 1.0 };
        let ps = vec![disk(0, [0.0, 0.0]), disk(1, [1.0, 1.0]), disk(2, [1.0 + 2.5e-9, 1.0]), disk(3, [0.5, 0.25])];
        assert_eq!(candidate_pairs(&ps, 1e-9), vec![(1, 2)]);
    }

    #[test]
    fn cell_list_finds_exactly_the_all_pairs_answer() {
        let mut ps = Vec::new();
        let mut s = 12345u64;
        let mut next = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for id in 0..400 {
            ps.push(Particle { id, x: [next(), 0.5 * next()], theta: 0.0, v: [0.0; 2], omega: 0.0, radius: 0.005 + 0.01 * next(), density: 1.0 });
        }
        let margin = 0.004;
        let fast = candidate_pairs(&ps, margin);
        let mut slow = Vec::new();
        for i in 0..ps.len() {
            for j in i + 1..ps.len() {
                let d = ((ps[i].x[0] - ps[j].x[0]).powi(2) + (ps[i].x[1] - ps[j].x[1]).powi(2)).sqrt() - ps[i].radius - ps[j].radius;
                if d < margin {
                    slow.push((i, j));
                }
            }
        }
        assert!(!slow.is_empty());
        assert_eq!(fast, slow);
    }
}
