//! Exact area of a triangle clipped by a disk, and disk–triangle classification.

use super::basis::Tri;

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// Signed area of (triangle with apex at the disk centre, a, b) ∩ disk, centre at the origin.
fn wedge_area(a: [f64; 2], b: [f64; 2], r: f64) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let (qa, qb, qc) = (d[0] * d[0] + d[1] * d[1], 2.0 * (a[0] * d[0] + a[1] * d[1]), a[0] * a[0] + a[1] * a[1] - r * r);
    let mut ts = vec![0.0];
    let disc = qb * qb - 4.0 * qa * qc;
    if qa > 0.0 && disc > 0.0 {
        let s = disc.sqrt();
        for t in [(-qb - s) / (2.0 * qa), (-qb + s) / (2.0 * qa)] {
            if t > 0.0 && t < 1.0 {
                ts.push(t);
            }
        }
    }
    ts.push(1.0);
    let at = |t: f64| [a[0] + t * d[0], a[1] + t * d[1]];
    let mut area = 0.0;
    for w in ts.windows(2) {
        let (p, q) = (at(w[0]), at(w[1]));
        let m = at(0.5 * (w[0] + w[1]));
        if m[0] * m[0] + m[1] * m[1] <= r * r {
            area += 0.5 * cross(p, q);
        } else {
            let angle = cross(p, q).atan2(p[0] * q[0] + p[1] * q[1]);
            area += 0.5 * r * r * angle;
        }
    }
    area
}

/// Area of the triangle ∩ the disk (centre c, radius r), exact up to round-off.
pub fn disk_triangle_area(c: [f64; 2], r: f64, v: &Tri) -> f64 {
    let rel = v.map(|p| [p[0] - c[0], p[1] - c[1]]);
    (0..3).map(|k| wedge_area(rel[k], rel[(k + 1) % 3], r)).sum::<f64>().abs()
}

/// How a triangle lies relative to a disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Outside,
    Inside,
    Cut,
}

pub fn classify(c: [f64; 2], r: f64, v: &Tri) -> Side {
    let inside = v.iter().filter(|p| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) <= r * r).count();
    if inside == 3 {
        return Side::Inside;
    }
    if inside > 0 || distance_to_triangle(c, v) < r {
        Side::Cut
    } else {
        Side::Outside
    }
}

fn distance_to_triangle(p: [f64; 2], v: &Tri) -> f64 {
    let b = crate::mesh::barycentric(v, p);
    if b.iter().all(|&x| x >= 0.0) {
        return 0.0;
    }
    (0..3)
        .map(|k| {
            let (a, c) = (v[k], v[(k + 1) % 3]);
            let e = [c[0] - a[0], c[1] - a[1]];
            let s = (((p[0] - a[0]) * e[0] + (p[1] - a[1]) * e[1]) / (e[0] * e[0] + e[1] * e[1])).clamp(0.0, 1.0);
            ((p[0] - a[0] - s * e[0]).powi(2) + (p[1] - a[1] - s * e[1]).powi(2)).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipped_areas_are_exact() {
        let big: Tri = [[-10.0, -10.0], [10.0, -10.0], [0.0, 10.0]];
        assert!((disk_triangle_area([0.0, 0.0], 1.0, &big) - std::f64::consts::PI).abs() < 1e-12);
        let small: Tri = [[0.1, 0.1], [0.2, 0.1], [0.1, 0.3]];
        assert!((disk_triangle_area([0.0, 0.0], 1.0, &small) - 0.01).abs() < 1e-15);
        // Quarter disk: the triangle (0,0),(2,0),(0,2) holds a quarter of the unit disk.
        let q: Tri = [[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]];
        assert!((disk_triangle_area([0.0, 0.0], 1.0, &q) - std::f64::consts::FRAC_PI_4).abs() < 1e-13);
        // Half plane: a huge triangle above y = 0 holds half the disk.
        let h: Tri = [[-5.0, 0.0], [5.0, 0.0], [0.0, 5.0]];
        assert!((disk_triangle_area([0.0, 0.0], 1.0, &h) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(classify([0.0, 0.0], 1.0, &small), Side::Inside);
        assert_eq!(classify([5.0, 5.0], 1.0, &small), Side::Outside);
        assert_eq!(classify([0.0, 0.0], 1.0, &q), Side::Cut);
    }
}
