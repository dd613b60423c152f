//! Triangle meshes: the structured channel generator, Gmsh import, and point location.

mod gmsh;
mod locate;
mod structured;

pub use gmsh::read_gmsh;
pub use locate::{barycentric, Located, PointLocator};
pub use structured::{channel, closed_box, periodic_channel};

/// What a boundary edge is, named as in the scene file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    Inlet,
    Outlet,
    Wall,
    Obstacle,
}

impl Role {
    pub const ALL: [Role; 4] = [Role::Inlet, Role::Outlet, Role::Wall, Role::Obstacle];

    pub fn name(self) -> &'static str {
        match self {
            Role::Inlet => "inlet",
            Role::Outlet => "outlet",
            Role::Wall => "wall",
            Role::Obstacle => "obstacle",
        }
    }

    pub fn from_name(name: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == name)
    }
}

/// A boundary edge between two vertices, with its role.
#[derive(Clone, Copy, Debug)]
pub struct BoundaryEdge {
    pub v: [usize; 2],
    pub role: Role,
}

/// Straight-sided triangles, counter-clockwise, plus tagged boundary edges.
#[derive(Clone, Debug)]
pub struct Mesh {
    pub points: Vec<[f64; 2]>,
    pub triangles: Vec<[usize; 3]>,
    pub boundary: Vec<BoundaryEdge>,
    /// Where the mesh came from, for output headers and checkpoints.
    pub origin: String,
    /// x-period L of a periodic channel on [0, L]: nodes at x = L are the nodes at x = 0.
    pub period: Option<f64>,
    /// [nx, ny] of a structured rectangle (structured.rs): square (i, j) of the grid over the
    /// bounding box is triangles 2(j·nx + i) and 2(j·nx + i) + 1, so a point is located by
    /// index arithmetic.
    pub grid: Option<[usize; 2]>,
}

/// The shortest of the offsets dx + kL.
pub fn periodic_dx(dx: f64, length: f64) -> f64 {
    dx - length * (dx / length).round()
}

impl Mesh {
    /// The P2/P1 unknowns on this mesh before it is numbered: 2 (V + E) + V with
    /// E = (3T + boundary edges) / 2 (every interior edge is shared by two triangles; a
    /// periodic channel's identified nodes make it an upper bound).
    pub fn p2p1_unknowns_estimate(&self) -> usize {
        let edges = (3 * self.triangles.len() + self.boundary.len()) / 2;
        2 * (self.points.len() + edges) + self.points.len()
    }

    /// Builds a mesh, orienting every triangle counter-clockwise.
    pub fn new(points: Vec<[f64; 2]>, mut triangles: Vec<[usize; 3]>, boundary: Vec<BoundaryEdge>, origin: String) -> Self {
        for t in &mut triangles {
            if signed_area(&points, *t) < 0.0 {
                t.swap(1, 2);
            }
        }
        Mesh { points, triangles, boundary, origin, period: None, grid: None }
    }

    /// The periodic image of p in the domain: x wrapped into [0, L).
    pub fn wrap(&self, p: [f64; 2]) -> [f64; 2] {
        match self.period {
            Some(l) => [p[0].rem_euclid(l), p[1]],
            None => p,
        }
    }

    /// The shortest periodic offset a − b along x (plain difference without a period).
    pub fn offset(&self, a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
        let dx = a[0] - b[0];
        [self.period.map_or(dx, |l| periodic_dx(dx, l)), a[1] - b[1]]
    }

    pub fn area(&self, t: usize) -> f64 {
        signed_area(&self.points, self.triangles[t])
    }

    /// Bounding box (min, max).
    pub fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in &self.points {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    }

    /// Local element size h_e = sqrt(2 |T|): the leg of a right isosceles triangle of that area.
    pub fn element_size(&self, t: usize) -> f64 {
        (2.0 * self.area(t)).sqrt()
    }

    /// Largest element size over the mesh.
    pub fn max_element_size(&self) -> f64 {
        (0..self.triangles.len()).map(|t| self.element_size(t)).fold(0.0, f64::max)
    }

    pub fn has_role(&self, role: Role) -> bool {
        self.boundary.iter().any(|e| e.role == role)
    }
}

pub fn signed_area(points: &[[f64; 2]], t: [usize; 3]) -> f64 {
    let [a, b, c] = t.map(|i| points[i]);
    0.5 * ((b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]))
}
