//! DOF numbering of the Taylor–Hood pair: P2 nodes are the mesh vertices followed by the edge
//! midpoints; the unknown vector is [u_x (P2), u_y (P2), p (P1 on the vertices)].

use crate::mesh::{Mesh, Role};
use std::collections::HashMap;

pub struct Space {
    pub mesh: Mesh,
    /// Six global P2 nodes per triangle (vertices, then edges (0,1), (1,2), (2,0)).
    pub elements: Vec<[usize; 6]>,
    pub nodes: Vec<[f64; 2]>,
    /// Boundary roles touching each P2 node (empty for interior nodes).
    pub node_roles: Vec<Vec<Role>>,
    pub n_vertices: usize,
    /// For each boundary edge of the mesh (same order): its P2 midpoint node and outward normal.
    pub boundary_mid: Vec<usize>,
    pub boundary_normal: Vec<[f64; 2]>,
    /// Output geometry: every node of every element at its own coordinates (a periodic
    /// channel's nodes at x = L are distinct here), six per element, and the DOF node of each.
    pub output_nodes: Vec<[f64; 2]>,
    pub output_elements: Vec<[usize; 6]>,
    pub output_dof: Vec<usize>,
}

impl Space {
    pub fn new(mesh: Mesh) -> Self {
        let nv = mesh.points.len();
        let mut edge_id: HashMap<(usize, usize), usize> = HashMap::with_capacity(3 * mesh.triangles.len() / 2 + 16);
        let mut nodes = mesh.points.clone();
        let mut elements = Vec::with_capacity(mesh.triangles.len());
        for t in &mesh.triangles {
            let mut el = [t[0], t[1], t[2], 0, 0, 0];
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                let id = *edge_id.entry(key).or_insert_with(|| {
                    let (pa, pb) = (mesh.points[a], mesh.points[b]);
                    nodes.push([0.5 * (pa[0] + pb[0]), 0.5 * (pa[1] + pb[1])]);
                    nodes.len() - 1
                });
                el[3 + k] = id;
            }
            elements.push(el);
        }
        // The triangle on each edge, to orient boundary normals outwards.
        let mut edge_triangle: HashMap<usize, usize> = HashMap::new();
        for (t, el) in elements.iter().enumerate() {
            for k in 0..3 {
                edge_triangle.insert(el[3 + k], t);
            }
        }
        let mut boundary_mid = Vec::with_capacity(mesh.boundary.len());
        let mut boundary_normal = Vec::with_capacity(mesh.boundary.len());
        for e in &mesh.boundary {
            let (a, b) = (e.v[0], e.v[1]);
            let mid = edge_id[&(a.min(b), a.max(b))];
            let (pa, pb) = (mesh.points[a], mesh.points[b]);
            let len = ((pb[0] - pa[0]).powi(2) + (pb[1] - pa[1]).powi(2)).sqrt();
            let mut n = [(pb[1] - pa[1]) / len, -(pb[0] - pa[0]) / len];
            let t = mesh.triangles[edge_triangle[&mid]];
            let c = [(0..3).map(|k| mesh.points[t[k]][0]).sum::<f64>() / 3.0, (0..3).map(|k| mesh.points[t[k]][1]).sum::<f64>() / 3.0];
            if n[0] * (c[0] - pa[0]) + n[1] * (c[1] - pa[1]) > 0.0 {
                n = [-n[0], -n[1]];
            }
            boundary_mid.push(mid);
            boundary_normal.push(n);
        }
        let (output_nodes, output_elements) = (nodes.clone(), elements.clone());
        // A periodic channel identifies each node at x = L with the node at x = 0 of equal y;
        // DOF nodes are renumbered compactly, vertices first.
        let dof = match mesh.period {
            Some(l) => periodic_numbering(&nodes, nv, l),
            None => (0..nodes.len()).collect(),
        };
        let n_vertices = (0..nv).map(|v| dof[v] + 1).max().unwrap_or(0);
        // A DOF node sits where its x = 0 representative is.
        let on_right = |p: &[f64; 2]| mesh.period.is_some_and(|l| (p[0] - l).abs() < 1e-9 * l);
        let mut dof_nodes = vec![[0.0; 2]; dof.iter().max().map_or(0, |m| m + 1)];
        for (old, &new) in dof.iter().enumerate() {
            if !on_right(&nodes[old]) {
                dof_nodes[new] = nodes[old];
            }
        }
        let elements: Vec<[usize; 6]> = elements.iter().map(|el| el.map(|a| dof[a])).collect();
        let boundary_mid: Vec<usize> = boundary_mid.iter().map(|&m| dof[m]).collect();
        let mut node_roles = vec![Vec::new(); dof_nodes.len()];
        for e in &mesh.boundary {
            let (a, b) = (e.v[0], e.v[1]);
            let mid = edge_id[&(a.min(b), a.max(b))];
            for n in [a, b, mid].map(|n| dof[n]) {
                if !node_roles[n].contains(&e.role) {
                    node_roles[n].push(e.role);
                }
            }
        }
        Space { mesh, elements, nodes: dof_nodes, node_roles, n_vertices, boundary_mid, boundary_normal, output_nodes, output_elements, output_dof: dof }
    }

    /// Number of DOF nodes (P2 velocity nodes after periodic identification).
    pub fn n_velocity_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// Total unknowns: two velocity components on P2 nodes plus pressure on vertices.
    pub fn n_dofs(&self) -> usize {
        2 * self.nodes.len() + self.n_vertices
    }

    pub fn ux(&self, node: usize) -> usize {
        node
    }
    pub fn uy(&self, node: usize) -> usize {
        self.nodes.len() + node
    }
    pub fn p(&self, vertex: usize) -> usize {
        2 * self.nodes.len() + vertex
    }

    /// The 15 local DOFs of element `t`: ux of its six nodes, uy of its six nodes, p of its vertices.
    pub fn local_dofs(&self, t: usize) -> [usize; 15] {
        let el = &self.elements[t];
        let mut d = [0; 15];
        for a in 0..6 {
            d[a] = self.ux(el[a]);
            d[6 + a] = self.uy(el[a]);
        }
        for c in 0..3 {
            d[12 + c] = self.p(el[c]);
        }
        d
    }
}

/// DOF numbering of an x-periodic channel on [0, L]: a node at x = L takes the number of the node
/// at x = 0 with the same y; vertices are numbered before edge midpoints.
fn periodic_numbering(nodes: &[[f64; 2]], n_vertices: usize, length: f64) -> Vec<usize> {
    let tol = 1e-9 * length;
    let key = |y: f64| (y / tol).round() as i64;
    let left: HashMap<i64, usize> = nodes.iter().enumerate().filter(|(_, p)| p[0].abs() < tol).map(|(i, p)| (key(p[1]), i)).collect();
    let partner: Vec<usize> =
        nodes.iter().enumerate().map(|(i, p)| if (p[0] - length).abs() < tol { *left.get(&key(p[1])).expect("a periodic channel has matching nodes at x = 0 and x = L") } else { i }).collect();
    let mut new = vec![usize::MAX; nodes.len()];
    let mut next = 0;
    for range in [0..n_vertices, n_vertices..nodes.len()] {
        for i in range {
            if partner[i] == i {
                new[i] = next;
                next += 1;
            }
        }
    }
    (0..nodes.len()).map(|i| new[partner[i]]).collect()
}
