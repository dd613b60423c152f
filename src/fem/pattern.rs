//! The CSR pattern of the step matrix, built once per mesh, and the map from each element's
//! 15 × 15 local matrix into it.

use super::space::Space;

pub struct Pattern {
    pub row_ptr: Vec<usize>,
    pub col_idx: Vec<usize>,
    /// For element t, `scatter[225 t + 15 r + c]` is the CSR position of local entry (r, c).
    pub scatter: Vec<u32>,
}

impl Pattern {
    pub fn new(space: &Space) -> Self {
        let nn = space.n_velocity_nodes();
        let mut adj: Vec<Vec<u32>> = vec![Vec::new(); nn];
        for el in &space.elements {
            for &a in el {
                adj[a].extend(el.iter().map(|&b| b as u32));
            }
        }
        for a in &mut adj {
            a.sort_unstable();
            a.dedup();
        }
        let nv = space.n_vertices;
        let n = space.n_dofs();
        let mut row_ptr = Vec::with_capacity(n + 1);
        row_ptr.push(0);
        let mut col_idx = Vec::new();
        let row_of_node = |a: usize, col_idx: &mut Vec<usize>| {
            col_idx.extend(adj[a].iter().map(|&b| space.ux(b as usize)));
            col_idx.extend(adj[a].iter().map(|&b| space.uy(b as usize)));
            col_idx.extend(adj[a].iter().filter(|&&b| (b as usize) < nv).map(|&b| space.p(b as usize)));
        };
        for _component in 0..2 {
            for a in 0..nn {
                row_of_node(a, &mut col_idx);
                row_ptr.push(col_idx.len());
            }
        }
        for v in 0..nv {
            row_of_node(v, &mut col_idx);
            row_ptr.push(col_idx.len());
        }
        let mut scatter = vec![0u32; 225 * space.elements.len()];
        assert!(col_idx.len() < u32::MAX as usize, "matrix too large for 32-bit positions");
        for t in 0..space.elements.len() {
            let d = space.local_dofs(t);
            for r in 0..15 {
                let row = &col_idx[row_ptr[d[r]]..row_ptr[d[r] + 1]];
                for c in 0..15 {
                    let k = row.binary_search(&d[c]).expect("pattern holds every element pair");
                    scatter[225 * t + 15 * r + c] = (row_ptr[d[r]] + k) as u32;
                }
            }
        }
        Pattern { row_ptr, col_idx, scatter }
    }

    pub fn nnz(&self) -> usize {
        self.col_idx.len()
    }

    pub fn n(&self) -> usize {
        self.row_ptr.len() - 1
    }

    /// y = A x for values `vals` in this pattern.
    pub fn spmv(&self, vals: &[f64], x: &[f64], y: &mut [f64]) {
        for (r, yr) in y.iter_mut().enumerate() {
            let mut s = 0.0;
            for k in self.row_ptr[r]..self.row_ptr[r + 1] {
                s += vals[k] * x[self.col_idx[k]];
            }
            *yr = s;
        }
    }

    pub fn diagonal_position(&self, r: usize) -> usize {
        let row = &self.col_idx[self.row_ptr[r]..self.row_ptr[r + 1]];
        self.row_ptr[r] + row.binary_search(&r).expect("diagonal in pattern")
    }
}
