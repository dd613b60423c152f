//! The inner PCG's block-Jacobi blocks (DESIGN.md §3): connected clusters of penalized elements
//! (sharing a P2 node), their free velocity unknowns ordered along x, the half band of A on
//! them, and, where the host inverts them, their dense inverses.

use super::export::{spd_inverse, Csr32};
use super::fluid::bodies;
use super::CpuFluid;
use crate::parallel::for_each_shared;
use std::collections::{BTreeMap, HashSet};

/// Largest dense block (unknowns). Every cut through a cluster costs inner iterations: on 400
/// disks at pipe-100's density (f64 PCG to 1e-8, random right-hand side) the whole cluster of
/// 1,824 unknowns takes 20 iterations, cut along x into 1,536 + 288 no convergence in 1,000,
/// cut between whole disks 195. Clusters grow slowly with the count at that density (largest
/// 1,090 unknowns for 100 disks, 1,776 for 1,000, 2,842 for 2,000), so blocks up to 4,064
/// unknowns (63 MB in f32) are kept whole, and a bigger cluster is split between whole bodies
/// (a single body above it along x), except one of obstacles alone, which gets no block
/// (`holds_a_particle`). 4,064: the most rows the GPU's band sweeps hold in
/// workgroup memory (band_solve.wgsl's ROWS, 16,256 of WebGPU's guaranteed 16,384 bytes).
pub const MAX_BLOCK: usize = 4064;

/// A block of the inner solves' block-Jacobi preconditioner: free velocity unknowns of one
/// cluster (chunk) of penalized elements, in the order of its dense inverse, the half band of A
/// on them in that order, and the inverse (row-major f32; empty where the device computes it).
#[derive(Clone, Debug)]
pub struct Block {
    pub dofs: Vec<u32>,
    pub band: u32,
    pub inverse: Vec<f32>,
}

/// A block as the host builds it: the inverse in f64 where the host computes it.
pub(super) struct PenalizedBlock {
    pub dofs: Vec<usize>,
    pub band: u32,
    pub inverse: Option<Vec<f64>>,
}

impl PenalizedBlock {
    pub fn narrow(&self) -> Block {
        Block { dofs: self.dofs.iter().map(|&d| d as u32).collect(), band: self.band, inverse: self.inverse.iter().flatten().map(|&v| v as f32).collect() }
    }
}

impl CpuFluid {
    /// The blocks of A (as last assembled, boundary rows applied) with their half band in `a`
    /// (A's f32 copy) and, with `inverses`, their dense inverses.
    pub(super) fn penalized_blocks(&self, dirichlet: &[bool], a: &Csr32, inverses: bool) -> Vec<PenalizedBlock> {
        // Each cluster's unknowns are sorted along x on its own: shared out across threads,
        // kept in cluster order.
        let clusters = self.penalized_clusters();
        let mut per_cluster: Vec<Vec<Vec<usize>>> = vec![Vec::new(); clusters.len()];
        // A cluster of obstacles alone that one block cannot hold gets none (point Jacobi
        // there): cut along x, its blocks cost more than they gain. On dfg-box-L1's cylinder
        // (blocks of 4,064 and 3,794 unknowns) the steady solve's first correction took 10
        // Uzawa and 350 PCG iterations in 147 s with them, after 170 s to set them up, and 4
        // and 270 in 12 s without (lavapipe). Blocks over its cut elements alone (2,130
        // unknowns) took 4 and 180 in 19 s without their Schur blocks, 10 and 450 with them.
        // Point Jacobi's count grows as ε falls: on bench solver's channel, whose cylinder one
        // block holds, 38 / 174 / 460 PCG iterations per Uzawa iteration at ε = 1e-2 / 1e-4 /
        // 1e-6 without the block, 12–13 with.
        for_each_shared(&mut per_cluster, |c, out| {
            let chunks = self.cluster_chunks(&clusters[c], dirichlet, MAX_BLOCK);
            *out = match chunks.len() > 1 && !self.holds_a_particle(&clusters[c]) {
                true => Vec::new(),
                false => chunks,
            };
        });
        let chunks: Vec<Vec<usize>> = per_cluster.into_iter().flatten().collect();
        // The chunks are disjoint: one table gives every unknown's block and place in it.
        let mut place = vec![(u32::MAX, 0u32); a.n_rows()];
        for (b, dofs) in chunks.iter().enumerate() {
            dofs.iter().enumerate().for_each(|(i, &d)| place[d] = (b as u32, i as u32));
        }
        // The bands took a seventh of the host's export at 1,000 disks, and the inverses
        // dominate it where the host computes them (pipe-100: 80 blocks of up to 1,090
        // unknowns): both are shared out across threads.
        let mut bands = vec![0u32; chunks.len()];
        for_each_shared(&mut bands, |b, band| {
            let dofs: Vec<u32> = chunks[b].iter().map(|&d| d as u32).collect();
            *band = crate::gpu::cluster_twins::block_band(&a.row_ptr, &a.col_idx, &dofs, |c| Some(place[c as usize]).filter(|p| p.0 == b as u32).map(|p| p.1));
        });
        let mut inverses_f64: Vec<Option<Vec<f64>>> = vec![None; chunks.len()];
        if inverses {
            for_each_shared(&mut inverses_f64, |b, slot| *slot = self.block_inverse(&chunks[b]));
        }
        // A block the host could not invert is left to point Jacobi.
        chunks.into_iter().zip(bands).zip(inverses_f64).filter(|(_, inverse)| !inverses || inverse.is_some()).map(|((dofs, band), inverse)| PenalizedBlock { dofs, band, inverse }).collect()
    }

    /// Whether a particle (a body after the obstacles) holds part of one of `elements`.
    fn holds_a_particle(&self, elements: &[usize]) -> bool {
        let first = self.problem.obstacles.len() as u32;
        elements.iter().any(|&t| self.cover.held(t, first))
    }

    /// The covered elements of each connected cluster (elements sharing a P2 node), in the
    /// order of their first element.
    fn penalized_clusters(&self) -> Vec<Vec<usize>> {
        let covered = self.cover.covered_elements();
        // Union-find over positions in `covered`, joined through each node's first element.
        let mut parent: Vec<u32> = (0..covered.len() as u32).collect();
        fn root(p: &mut [u32], mut x: u32) -> u32 {
            while p[x as usize] != x {
                p[x as usize] = p[p[x as usize] as usize];
                x = p[x as usize];
            }
            x
        }
        let mut owner = vec![u32::MAX; self.space.n_velocity_nodes()];
        for (i, &t) in covered.iter().enumerate() {
            for &a in &self.space.elements[t] {
                match owner[a] {
                    u32::MAX => owner[a] = i as u32,
                    o => {
                        let (ra, rb) = (root(&mut parent, o), root(&mut parent, i as u32));
                        parent[ra as usize] = rb;
                    }
                }
            }
        }
        let mut cluster_of = vec![u32::MAX; covered.len()];
        let mut clusters: Vec<Vec<usize>> = Vec::new();
        for (i, &t) in covered.iter().enumerate() {
            let r = root(&mut parent, i as u32) as usize;
            if cluster_of[r] == u32::MAX {
                cluster_of[r] = clusters.len() as u32;
                clusters.push(Vec::new());
            }
            clusters[cluster_of[r] as usize].push(t);
        }
        clusters
    }

    /// The velocity nodes in order along x (then y), and each node's place in that order:
    /// made once.
    pub fn nodes_along_x(&self) -> &(Vec<u32>, Vec<u32>) {
        self.nodes_along_x.get_or_init(|| {
            let (nodes, nn) = (&self.space.nodes, self.space.n_velocity_nodes());
            let mut order: Vec<u32> = (0..nn as u32).collect();
            order.sort_by(|&a, &b| nodes[a as usize][0].total_cmp(&nodes[b as usize][0]).then(nodes[a as usize][1].total_cmp(&nodes[b as usize][1])));
            let mut place = vec![0u32; nn];
            order.iter().enumerate().for_each(|(k, &a)| place[a as usize] = k as u32);
            (order, place)
        })
    }

    /// The blocks of the covered elements as they are now, without inverses, with their half
    /// band in `a`'s structure: what the device's tables are held against, and what the host
    /// makes where a cluster is beyond the device's.
    pub fn cluster_blocks(&self, dirichlet: &[bool], a: &Csr32) -> Vec<Block> {
        self.penalized_blocks(dirichlet, a, false).iter().map(PenalizedBlock::narrow).collect()
    }

    /// Free velocity unknowns of `nodes`, ordered along x (then y), both components per node.
    fn ordered_dofs(&self, nodes: &[usize], dirichlet: &[bool]) -> Vec<usize> {
        let nn = self.space.n_velocity_nodes();
        let (order, place) = self.nodes_along_x();
        // Places, not coordinates, are sorted: integer keys, no lookups while sorting.
        let mut places: Vec<u32> = nodes.iter().map(|&a| place[a]).collect();
        places.sort_unstable();
        places.dedup();
        places.iter().map(|&k| order[k as usize] as usize).flat_map(|a| [a, nn + a]).filter(|&d| !dirichlet[d]).collect()
    }

    /// One cluster's blocks: the whole cluster, or, above `max_block` unknowns, runs of whole
    /// bodies in the order of their centres along x (an element belongs to the body covering
    /// most of it, a node to the first body that claims it), a single body above it cut along x.
    fn cluster_chunks(&self, elements: &[usize], dirichlet: &[bool], max_block: usize) -> Vec<Vec<usize>> {
        let nodes: Vec<usize> = elements.iter().flat_map(|&t| self.space.elements[t]).collect();
        let dofs = self.ordered_dofs(&nodes, dirichlet);
        if dofs.len() <= max_block {
            return vec![dofs];
        }
        let disks = bodies(&self.problem.obstacles, &self.particles);
        let mut by_body: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for &t in elements {
            let mut share: Vec<(u32, f64)> = Vec::new();
            self.cover.for_each_point(t, |q| {
                if q.chi > 0.0 {
                    match share.iter_mut().find(|e| e.0 == q.body) {
                        Some(e) => e.1 += q.chi * q.weight,
                        None => share.push((q.body, q.chi * q.weight)),
                    }
                }
            });
            let main = share.iter().max_by(|x, y| x.1.total_cmp(&y.1).then(y.0.cmp(&x.0))).map_or(0, |e| e.0);
            by_body.entry(main).or_default().push(t);
        }
        let mut order: Vec<u32> = by_body.keys().copied().collect();
        order.sort_by(|a, b| disks[*a as usize].center[0].total_cmp(&disks[*b as usize].center[0]).then(a.cmp(b)));
        let nn = self.space.n_velocity_nodes();
        let free = |a: usize| usize::from(!dirichlet[a]) + usize::from(!dirichlet[nn + a]);
        let (mut taken, mut runs, mut current, mut size) = (HashSet::new(), Vec::new(), Vec::new(), 0);
        for b in order {
            let own: Vec<usize> = by_body[&b].iter().flat_map(|&t| self.space.elements[t]).filter(|&a| taken.insert(a)).collect();
            let own_size: usize = own.iter().map(|&a| free(a)).sum();
            if !current.is_empty() && size + own_size > max_block {
                runs.push(std::mem::take(&mut current));
                size = 0;
            }
            current.extend(own);
            size += own_size;
        }
        runs.push(current);
        runs.iter().flat_map(|run| self.ordered_dofs(run, dirichlet).chunks(max_block).map(<[usize]>::to_vec).collect::<Vec<_>>()).collect()
    }

    /// The inverse of A's principal submatrix on `dofs`, if it is positive definite.
    fn block_inverse(&self, dofs: &[usize]) -> Option<Vec<f64>> {
        let m = dofs.len();
        let local: std::collections::HashMap<usize, usize> = dofs.iter().enumerate().map(|(i, &d)| (d, i)).collect();
        let mut dense = vec![0.0; m * m];
        for (i, &d) in dofs.iter().enumerate() {
            for k in self.pattern.row_ptr[d]..self.pattern.row_ptr[d + 1] {
                if let Some(&j) = local.get(&self.pattern.col_idx[k]) {
                    dense[i * m + j] = self.values[k];
                }
            }
        }
        spd_inverse(&dense, m)
    }
}

#[cfg(test)]
mod tests {
    use crate::backend::{step, StageTimes};
    use crate::cpu::CpuFluid;
    use crate::scene::Scene;

    /// f64 CG iterations to 1e-8 on A with block Jacobi over `chunks` (point Jacobi elsewhere).
    fn block_jacobi_iterations(f: &CpuFluid, chunks: &[Vec<usize>], nv: usize) -> usize {
        let (rp, ci, v) = (&f.pattern.row_ptr, &f.pattern.col_idx, &f.values);
        let mul = |x: &[f64]| -> Vec<f64> { (0..nv).map(|i| (rp[i]..rp[i + 1]).filter(|&k| ci[k] < nv).map(|k| v[k] * x[ci[k]]).sum()).collect() };
        let diag: Vec<f64> = (0..nv).map(|i| (rp[i]..rp[i + 1]).find(|&k| ci[k] == i).map_or(1.0, |k| v[k])).collect();
        let inverses: Vec<Vec<f64>> = chunks.iter().map(|c| f.block_inverse(c).expect("positive definite")).collect();
        let prec = |r: &[f64]| -> Vec<f64> {
            let mut z: Vec<f64> = r.iter().zip(&diag).map(|(r, d)| r / d).collect();
            for (c, inv) in chunks.iter().zip(&inverses) {
                for (i, &d) in c.iter().enumerate() {
                    z[d] = c.iter().enumerate().map(|(j, &e)| inv[i * c.len() + j] * r[e]).sum();
                }
            }
            z
        };
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let b: Vec<f64> = (0..nv).map(|i| if rp[i + 1] - rp[i] == 1 { 0.0 } else { ((i * 7919) % 1000) as f64 / 500.0 - 1.0 }).collect();
        let (mut x, mut r) = (vec![0.0; nv], b.clone());
        let mut z = prec(&r);
        let (mut p, mut rz) = (z.clone(), dot(&r, &z));
        for it in 1..=2000 {
            let q = mul(&p);
            let alpha = rz / dot(&p, &q);
            x.iter_mut().zip(&p).for_each(|(x, p)| *x += alpha * p);
            r.iter_mut().zip(&q).for_each(|(r, q)| *r -= alpha * q);
            if dot(&r, &r).sqrt() < 1e-8 * dot(&b, &b).sqrt() {
                return it;
            }
            z = prec(&r);
            let rz_new = dot(&r, &z);
            p = z.iter().zip(&p).map(|(z, p)| z + rz_new / rz * p).collect();
            rz = rz_new;
        }
        2000
    }

    #[test]
    fn an_obstacle_that_one_block_cannot_hold_gets_no_block() {
        // bench solver's channel past a cylinder: one block at 24×8, too many at 160×54.
        for (nx, ny, kept) in [(160, 54, false), (24, 8, true)] {
            let mut f = CpuFluid::new(crate::bench::solver::obstacle_scene(nx, ny, 1e-4).unwrap().problem).unwrap();
            let dirichlet = f.dirichlet_rows(f.t);
            let clusters = f.penalized_clusters();
            assert_eq!(clusters.len(), 1, "one cylinder, one cluster");
            let chunks = f.cluster_chunks(&clusters[0], &dirichlet, crate::cpu::MAX_BLOCK);
            assert_eq!(chunks.len() == 1, kept, "{nx}×{ny}: {:?} unknowns", chunks.iter().map(Vec::len).collect::<Vec<_>>());
            let ops = f.step_operators(0).unwrap();
            let blocked: usize = ops.blocks.iter().map(|b| b.dofs.len()).sum();
            match kept {
                true => assert_eq!((ops.blocks.len(), blocked), (1, chunks[0].len()), "the cylinder one block holds keeps it"),
                false => assert!(ops.blocks.is_empty(), "{} blocks of {blocked} unknowns", ops.blocks.len()),
            }
        }
    }

    #[test]
    fn a_cluster_above_the_limit_is_split_between_whole_disks() {
        // 20 heavy disks in a 0.3 m × 0.12 m channel at h = 1.1 R: one cluster of 1,132 unknowns.
        let text = "[mesh]\nkind = \"channel\"\nlength = 0.3\nheight = 0.12\nnx = 25\nny = 10\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\ngravity = [0.0, -9.81]\n[inlet]\nu_max = 0.01\n[[particle_sets]]\ncount = 20\nradius = 0.011\ndensity = 2500.0\nregion = [0.02, 0.0, 0.28, 0.12]\nseed = 5\nmin_gap = 0.002\n[penalty]\nepsilon = 1.0e-4\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 1\n";
        let mut f = CpuFluid::new(Scene::from_str(text, std::path::Path::new("settling.toml")).unwrap().problem).unwrap();
        step(&mut f, &mut StageTimes::default()).unwrap();
        let nv = 2 * f.space.n_velocity_nodes();
        let dirichlet = f.dirichlet_rows(f.t);
        let clusters = f.penalized_clusters();
        assert_eq!(clusters.len(), 1, "at h ≈ R the 20 disks form one cluster");
        let whole = f.cluster_chunks(&clusters[0], &dirichlet, usize::MAX);
        let split = f.cluster_chunks(&clusters[0], &dirichlet, 400);
        assert!(split.len() >= 3 && split.iter().all(|c| !c.is_empty() && c.len() <= 400), "{:?}", split.iter().map(Vec::len).collect::<Vec<_>>());
        let mut all: Vec<usize> = split.concat();
        all.sort_unstable();
        let mut expected = whole[0].clone();
        expected.sort_unstable();
        assert_eq!(all, expected, "the chunks partition the cluster's unknowns");
        // Cutting along x at the same sizes, through the disks, is what the split avoids.
        let sizes: Vec<usize> = split.iter().map(Vec::len).collect();
        let mut cuts = Vec::new();
        let mut rest = &whole[0][..];
        for s in sizes {
            cuts.push(rest[..s].to_vec());
            rest = &rest[s..];
        }
        let (n_whole, n_split, n_cut) = (block_jacobi_iterations(&f, &whole, nv), block_jacobi_iterations(&f, &split, nv), block_jacobi_iterations(&f, &cuts, nv));
        eprintln!("block-Jacobi CG iterations: whole cluster {n_whole}, split between disks {n_split}, cut along x {n_cut}");
        assert!(n_whole < n_split && n_split < n_cut, "whole {n_whole}, between disks {n_split}, along x {n_cut}");
    }
}
