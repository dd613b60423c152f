//! `particle-area`: the indicator quadrature of a disk at h = R/4, at random positions relative
//! to the mesh: its area against πR² and its polar moment ∫|x − x_i|² (the ω denominator)
//! against πR⁴/2.

use super::Quantity;
use crate::fem::{Cover, Disk};
use crate::mesh::{channel, PointLocator};
use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let h = 0.01;
    let r = 4.0 * h;
    let mesh = channel(1.0, 0.5, 100, 50);
    let grid = PointLocator::new(&mesh);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for levels in [0usize, 3] {
        let (mut worst_area, mut worst_moment) = (0.0f64, 0.0f64);
        for _ in 0..200 {
            let d = Disk { center: [rng.random_range(0.1..0.9), rng.random_range(0.1..0.4)], radius: r };
            let cover = Cover::new(&mesh, &grid, &[d], levels);
            let area = cover.body_areas(1)[0];
            let mut moment = 0.0;
            for &t in cover.covered_elements() {
                let v = mesh.triangles[t].map(|i| mesh.points[i]);
                cover.for_each_point(t, |p| {
                    let x = crate::fem::basis::point(&v, p.bary);
                    moment += p.weight * p.chi * ((x[0] - d.center[0]).powi(2) + (x[1] - d.center[1]).powi(2));
                });
            }
            let pi = std::f64::consts::PI;
            worst_area = crate::compare::nan_max(worst_area, (area / (pi * r * r) - 1.0).abs());
            worst_moment = crate::compare::nan_max(worst_moment, (moment / (0.5 * pi * r.powi(4)) - 1.0).abs());
        }
        notes.push(format!("cut_levels {levels}: 200 random disks at h = R/4: max area error {worst_area:.2e}, max polar-moment error {worst_moment:.2e}"));
        if levels == 3 {
            q.push(Quantity { name: "max area error (h = R/4)".into(), value: worst_area, reference: 0.0, rel_error: worst_area, tolerance: 5e-3, passed: worst_area <= 5e-3 });
            q.push(Quantity { name: "max polar-moment error".into(), value: worst_moment, reference: 0.0, rel_error: worst_moment, tolerance: 5e-3, passed: worst_moment <= 5e-3 });
        }
    }
    Ok(())
}
