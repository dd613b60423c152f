//! The gather map of assembly (DESIGN.md §5): for each CSR nonzero, the local-matrix entries
//! (element × 225 + local index) that land on it, in element order. Built once per mesh from the
//! pattern's scatter map; the kernel then needs one invocation per nonzero and no atomics.

use crate::fem::Pattern;

pub struct GatherMap {
    pub ptr: Vec<u32>,
    pub src: Vec<u32>,
}

impl GatherMap {
    pub fn new(pattern: &Pattern) -> GatherMap {
        let nnz = pattern.nnz();
        let mut count = vec![0u32; nnz + 1];
        for &p in &pattern.scatter {
            count[p as usize + 1] += 1;
        }
        for k in 0..nnz {
            count[k + 1] += count[k];
        }
        let mut fill = count.clone();
        let mut src = vec![0u32; pattern.scatter.len()];
        // Entries in increasing (element, local) order, so each nonzero sums in element order.
        for (j, &p) in pattern.scatter.iter().enumerate() {
            src[fill[p as usize] as usize] = j as u32;
            fill[p as usize] += 1;
        }
        GatherMap { ptr: count, src }
    }
}
