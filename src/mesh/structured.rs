//! The structured channel [0, L] × [0, H]: nx × ny squares, each split in two triangles with
//! alternating diagonals (criss-cross free, no preferred direction on average).

use super::{BoundaryEdge, Mesh, Role};

/// Channel mesh: inlet at x = 0, outlet at x = L, walls at y = 0 and y = H.
pub fn channel(length: f64, height: f64, nx: usize, ny: usize) -> Mesh {
    rectangle(length, height, nx, ny, [Role::Inlet, Role::Outlet])
}

/// An x-periodic channel: walls at y = 0 and y = H; x = 0 and x = L are identified.
pub fn periodic_channel(length: f64, height: f64, nx: usize, ny: usize) -> Mesh {
    let mut m = rectangle(length, height, nx, ny, [Role::Wall, Role::Wall]);
    m.boundary.retain(|e| {
        let (a, b) = (m.points[e.v[0]], m.points[e.v[1]]);
        !(a[0] == b[0] && (a[0] == 0.0 || a[0] == length))
    });
    m.period = Some(length);
    m.origin = format!("periodic channel {length}x{height} {nx}x{ny}");
    m
}

/// A closed box: walls on all four sides.
pub fn closed_box(length: f64, height: f64, nx: usize, ny: usize) -> Mesh {
    rectangle(length, height, nx, ny, [Role::Wall, Role::Wall])
}

/// The rectangle with `ends` = [left, right] roles and walls at the bottom and top.
fn rectangle(length: f64, height: f64, nx: usize, ny: usize, ends: [Role; 2]) -> Mesh {
    let id = |i: usize, j: usize| j * (nx + 1) + i;
    let mut points = Vec::with_capacity((nx + 1) * (ny + 1));
    for j in 0..=ny {
        for i in 0..=nx {
            points.push([length * i as f64 / nx as f64, height * j as f64 / ny as f64]);
        }
    }
    let mut triangles = Vec::with_capacity(2 * nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            if (i + j) % 2 == 0 {
                triangles.push([a, b, c]);
                triangles.push([a, c, d]);
            } else {
                triangles.push([a, b, d]);
                triangles.push([b, c, d]);
            }
        }
    }
    let mut boundary = Vec::new();
    for i in 0..nx {
        boundary.push(BoundaryEdge { v: [id(i, 0), id(i + 1, 0)], role: Role::Wall });
        boundary.push(BoundaryEdge { v: [id(i, ny), id(i + 1, ny)], role: Role::Wall });
    }
    for j in 0..ny {
        boundary.push(BoundaryEdge { v: [id(0, j), id(0, j + 1)], role: ends[0] });
        boundary.push(BoundaryEdge { v: [id(nx, j), id(nx, j + 1)], role: ends[1] });
    }
    let kind = if ends[0] == Role::Wall { "box" } else { "channel" };
    let mut m = Mesh::new(points, triangles, boundary, format!("{kind} {length}x{height} {nx}x{ny}"));
    m.grid = Some([nx, ny]);
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channel_covers_the_rectangle_once() {
        let m = channel(2.0, 0.5, 8, 3);
        let total: f64 = (0..m.triangles.len()).map(|t| m.area(t)).sum();
        assert!((total - 1.0).abs() < 1e-14);
        assert!((0..m.triangles.len()).all(|t| m.area(t) > 0.0));
        assert_eq!(m.boundary.len(), 2 * 8 + 2 * 3);
    }

    #[test]
    fn the_grid_names_the_two_triangles_of_each_square() {
        let (nx, ny, h) = (8, 3, [0.25, 0.5 / 3.0]);
        let m = channel(2.0, 0.5, nx, ny);
        assert_eq!(m.grid, Some([nx, ny]));
        for j in 0..ny {
            for i in 0..nx {
                let centre = [(i as f64 + 0.5) * h[0], (j as f64 + 0.5) * h[1]];
                for t in [2 * (j * nx + i), 2 * (j * nx + i) + 1] {
                    let c = m.triangles[t].map(|v| m.points[v]);
                    let mean = [(c[0][0] + c[1][0] + c[2][0]) / 3.0, (c[0][1] + c[1][1] + c[2][1]) / 3.0];
                    assert!((mean[0] - centre[0]).abs() < 0.5 * h[0] && (mean[1] - centre[1]).abs() < 0.5 * h[1], "triangle {t} is not in square ({i}, {j})");
                }
            }
        }
    }
}
