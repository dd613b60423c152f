//! Random sets of disks placed without overlap, reproducibly from a seed (ChaCha8: the same
//! stream on every platform), with a bounded number of attempts.

use super::Particle;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Clone, Debug)]
pub struct RandomSet {
    pub count: usize,
    pub radius: [f64; 2],
    pub density: f64,
    /// [x0, y0, x1, y1]: where centres may go (the disk must fit inside it).
    pub region: [f64; 4],
    pub seed: u64,
    /// Smallest allowed gap between disks and between a disk and the region's edges.
    pub min_gap: f64,
}

/// Places the set among the disks already in `placed`; fails with the count it reached.
pub fn place(set: &RandomSet, placed: &[Particle], first_id: usize, max_attempts: usize) -> Result<Vec<Particle>, String> {
    let mut rng = ChaCha8Rng::seed_from_u64(set.seed);
    let [x0, y0, x1, y1] = set.region;
    let mut out: Vec<Particle> = Vec::with_capacity(set.count);
    let r_max = set.radius[1].max(placed.iter().map(|p| p.radius).fold(0.0, f64::max));
    let cell = super::broad_phase::cell_size(2.0 * r_max + set.min_gap, [x1 - x0, y1 - y0], set.count);
    let nx = (((x1 - x0) / cell).ceil() as usize).max(1);
    let ny = (((y1 - y0) / cell).ceil() as usize).max(1);
    let mut grid: Vec<Vec<usize>> = vec![Vec::new(); nx * ny];
    let cell_of = |p: [f64; 2]| -> (usize, usize) { ((((p[0] - x0) / cell).floor().max(0.0) as usize).min(nx - 1), (((p[1] - y0) / cell).floor().max(0.0) as usize).min(ny - 1)) };
    let mut attempts = 0;
    while out.len() < set.count {
        if attempts >= max_attempts {
            return Err(format!("placed {} of {} disks in {max_attempts} attempts: the packing is infeasible or too dense for random placement", out.len(), set.count));
        }
        attempts += 1;
        let r = if set.radius[1] > set.radius[0] { rng.random_range(set.radius[0]..=set.radius[1]) } else { set.radius[0] };
        let lo = [x0 + r + set.min_gap, y0 + r + set.min_gap];
        let hi = [x1 - r - set.min_gap, y1 - r - set.min_gap];
        if lo[0] > hi[0] || lo[1] > hi[1] {
            return Err(format!("a disk of radius {r} with gap {} does not fit in the region", set.min_gap));
        }
        let c = [rng.random_range(lo[0]..=hi[0]), rng.random_range(lo[1]..=hi[1])];
        let clear = |q: &Particle| ((q.x[0] - c[0]).powi(2) + (q.x[1] - c[1]).powi(2)).sqrt() >= q.radius + r + set.min_gap;
        if !placed.iter().all(clear) {
            continue;
        }
        let (ci, cj) = cell_of(c);
        let mut ok = true;
        'search: for j in cj.saturating_sub(1)..=(cj + 1).min(ny - 1) {
            for i in ci.saturating_sub(1)..=(ci + 1).min(nx - 1) {
                if !grid[j * nx + i].iter().all(|&k| clear(&out[k])) {
                    ok = false;
                    break 'search;
                }
            }
        }
        if !ok {
            continue;
        }
        grid[cj * nx + ci].push(out.len());
        out.push(Particle { id: first_id + out.len(), x: c, theta: 0.0, v: [0.0; 2], omega: 0.0, radius: r, density: set.density });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(seed: u64, count: usize) -> RandomSet {
        RandomSet { count, radius: [0.01, 0.015], density: 2000.0, region: [0.0, 0.0, 1.0, 0.3], seed, min_gap: 0.001 }
    }

    #[test]
    fn placement_is_reproducible_and_overlap_free() {
        let a = place(&set(7, 200), &[], 0, 100_000).unwrap();
        let b = place(&set(7, 200), &[], 0, 100_000).unwrap();
        assert_eq!(a, b);
        for (i, p) in a.iter().enumerate() {
            for q in &a[..i] {
                let d = ((p.x[0] - q.x[0]).powi(2) + (p.x[1] - q.x[1]).powi(2)).sqrt();
                assert!(d >= p.radius + q.radius + 0.001 - 1e-15);
            }
        }
        assert_ne!(a, place(&set(8, 200), &[], 0, 100_000).unwrap());
    }

    #[test]
    fn infeasible_packing_stops_with_an_error() {
        let e = place(&set(1, 5000), &[], 0, 20_000).unwrap_err();
        assert!(e.contains("infeasible"), "{e}");
    }
}
