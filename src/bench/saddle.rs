//! `pipeflow bench saddle`: the outer iteration of the step's saddle point, DESIGN.md §3's open
//! problem, measured on the CPU in f64 on a step's exported operators (the free velocity
//! unknowns, Dirichlet rows eliminated) against ε and h. Three ways to solve
//! [A Bᵀ; B 0] [u; p] = [f; g]:
//! - Uzawa-CG: CG on S = B A⁻¹ Bᵀ with exact A solves, preconditioned by Cahouet–Chabard
//!   (the GPU's outer iteration; its inner solves are block-Jacobi PCG, counted separately);
//! - the same with an augmented-Lagrangian (grad-div) term: A_γ = A + γ Bᵀ W⁻¹ B (W the lumped
//!   pressure mass), whose Schur complement has S_γ⁻¹ = S⁻¹ + γ W⁻¹, preconditioned by the
//!   Cahouet–Chabard inverse plus γ W⁻¹;
//! - MINRES on the whole system, preconditioned by block diagonal (block Jacobi of A_γ,
//!   Cahouet–Chabard, with or without the cluster Schur blocks): one application of each per
//!   iteration, no nested solve.
//!
//! The Cahouet–Chabard Laplacian is solved exactly here (the GPU applies one V-cycle), so the
//! counts measure the preconditioners, not the Laplacian's approximation.

use crate::cpu::CpuFluid;
use crate::scene::Scene;
use anyhow::{anyhow, Context, Result};
use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::Path;

/// Relative residual every count is taken to.
pub const TOLERANCE: f64 = 1e-8;
/// The inner PCG's tolerances: the GPU's (inside each f32 correction) and a tight one.
pub const INNER_TOLERANCES: [f64; 2] = [1e-3, 1e-6];
/// Multiples of γ₀ (the median ratio of A's to Bᵀ W⁻¹ B's diagonal on the fluid's unknowns).
pub const GAMMAS: [f64; 4] = [0.0, 1.0, 10.0, 100.0];
const MAX_ITERATIONS: usize = 3000;

#[derive(Debug, Serialize)]
pub struct SaddleRow {
    pub scene: String,
    pub epsilon: f64,
    pub velocity_unknowns: usize,
    pub pressure_unknowns: usize,
    /// γ / γ₀ and γ itself.
    pub gamma_over_gamma0: f64,
    pub gamma: f64,
    /// Uzawa-CG iterations with exact A_γ solves (None: no convergence in 3,000).
    pub uzawa_iterations: Option<usize>,
    /// The same with the cluster Schur blocks in place of the diagonal ŝ (or the μ-scaled
    /// mass at obstacle vertices; γ = 0 only; None without penalized vertices), and the largest
    /// relative difference between those blocks' diagonal and the exported ŝ at the particle
    /// vertices.
    pub uzawa_schur_block_iterations: Option<usize>,
    pub schur_blocks: usize,
    pub schur_diagonal_mismatch: f64,
    /// Block-Jacobi PCG iterations on A_γ, random right-hand side, to each of INNER_TOLERANCES.
    pub inner_iterations: [Option<usize>; 2],
    /// Block-diagonal preconditioned MINRES on the whole system (γ = 0 only): iterations until
    /// its preconditioned residual norm fell by TOLERANCE, until each block's true residual
    /// did (relative to that block's right-hand side), and those two residuals at the end.
    pub minres_preconditioned_iterations: Option<usize>,
    pub minres_iterations: Option<usize>,
    pub minres_block_residuals: [f64; 2],
    /// The same MINRES with the cluster Schur blocks in the pressure's preconditioner (as
    /// `uzawa_schur_block_iterations`): iterations until each block's true residual fell by
    /// TOLERANCE.
    pub minres_schur_block_iterations: Option<usize>,
}

#[derive(Debug, Serialize)]
pub struct SaddleReport {
    pub tolerance: f64,
    pub inner_tolerances: [f64; 2],
    pub rows: Vec<SaddleRow>,
}

/// CSR in f64 with usize indices.
#[derive(Clone, Debug, Default)]
pub struct Sparse {
    pub row_ptr: Vec<usize>,
    pub col: Vec<usize>,
    pub val: Vec<f64>,
    pub n_cols: usize,
}

impl Sparse {
    /// From (row, column, value) triplets, duplicates summed.
    pub fn from_triplets(n_rows: usize, n_cols: usize, mut t: Vec<(usize, usize, f64)>) -> Sparse {
        t.sort_unstable_by_key(|e| (e.0, e.1));
        let mut s = Sparse { row_ptr: vec![0; n_rows + 1], n_cols, ..Default::default() };
        let mut last = None;
        for (r, c, v) in t {
            if last == Some((r, c)) {
                *s.val.last_mut().expect("an entry") += v;
                continue;
            }
            last = Some((r, c));
            s.col.push(c);
            s.val.push(v);
            s.row_ptr[r + 1] += 1;
        }
        for r in 0..n_rows {
            s.row_ptr[r + 1] += s.row_ptr[r];
        }
        s
    }

    pub fn n_rows(&self) -> usize {
        self.row_ptr.len() - 1
    }

    pub fn triplets(&self) -> impl Iterator<Item = (usize, usize, f64)> + '_ {
        (0..self.n_rows()).flat_map(move |r| (self.row_ptr[r]..self.row_ptr[r + 1]).map(move |k| (r, self.col[k], self.val[k])))
    }

    pub fn apply(&self, x: &[f64]) -> Vec<f64> {
        (0..self.n_rows()).map(|r| (self.row_ptr[r]..self.row_ptr[r + 1]).map(|k| self.val[k] * x[self.col[k]]).sum()).collect()
    }

    pub fn transpose(&self) -> Sparse {
        Sparse::from_triplets(self.n_cols, self.n_rows(), self.triplets().map(|(r, c, v)| (c, r, v)).collect())
    }

    pub fn diagonal(&self) -> Vec<f64> {
        (0..self.n_rows()).map(|r| (self.row_ptr[r]..self.row_ptr[r + 1]).find(|&k| self.col[k] == r).map_or(0.0, |k| self.val[k])).collect()
    }

    /// faer's sparse LU.
    pub fn lu(&self) -> Result<Direct> {
        let t: Vec<Triplet<usize, usize, f64>> = self.triplets().map(|(r, c, v)| Triplet::new(r, c, v)).collect();
        let m = SparseColMat::<usize, f64>::try_new_from_triplets(self.n_rows(), self.n_cols, &t).map_err(|e| anyhow!("{e:?}"))?;
        Ok(Direct(m.sp_lu().map_err(|e| anyhow!("sparse LU failed: {e:?}"))?))
    }
}

pub struct Direct(faer::sparse::linalg::solvers::Lu<usize, f64>);

impl Direct {
    pub fn solve(&self, b: &[f64]) -> Vec<f64> {
        let mut x = b.to_vec();
        let n = x.len();
        self.0.solve_in_place(faer::MatMut::from_column_major_slice_mut(&mut x, n, 1));
        x
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a, b)| a * b).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// PCG from zero to ‖r‖ ≤ tol ‖b‖ (the recurrence residual: f64 keeps it true here).
pub fn pcg(apply: &dyn Fn(&[f64]) -> Vec<f64>, precondition: &dyn Fn(&[f64]) -> Vec<f64>, b: &[f64], tol: f64) -> (Vec<f64>, Option<usize>) {
    let mut x = vec![0.0; b.len()];
    let mut r = b.to_vec();
    let mut z = precondition(&r);
    let mut d = z.clone();
    let mut rz = dot(&r, &z);
    let target = tol * norm(b);
    for it in 1..=MAX_ITERATIONS {
        let q = apply(&d);
        let alpha = rz / dot(&d, &q);
        x.iter_mut().zip(&d).for_each(|(x, d)| *x += alpha * d);
        r.iter_mut().zip(&q).for_each(|(r, q)| *r -= alpha * q);
        if norm(&r) <= target {
            return (x, Some(it));
        }
        z = precondition(&r);
        let rz_new = dot(&r, &z);
        d.iter_mut().zip(&z).for_each(|(d, z)| *d = z + (rz_new / rz) * *d);
        rz = rz_new;
    }
    (x, None)
}

/// MINRES's counts: when its preconditioned residual norm (the norm it minimizes) first fell by
/// `tol`, and when `converged` first held.
pub struct MinresReport {
    pub x: Vec<f64>,
    pub preconditioned: Option<usize>,
    pub converged: Option<usize>,
}

/// Preconditioned MINRES (Paige–Saunders) from zero on a symmetric `apply` with an SPD
/// `precondition`, until `converged(x)` (checked each iteration) or MAX_ITERATIONS. The
/// preconditioned norm weighs a row by the inverse of its stiffness, so the stiff rows'
/// Euclidean residual falls later.
pub fn minres(apply: &dyn Fn(&[f64]) -> Vec<f64>, precondition: &dyn Fn(&[f64]) -> Vec<f64>, b: &[f64], tol: f64, converged: &dyn Fn(&[f64]) -> bool) -> MinresReport {
    let n = b.len();
    let mut x = vec![0.0; n];
    let mut r1 = b.to_vec();
    let mut y = precondition(&r1);
    let beta1 = dot(&r1, &y).sqrt();
    if beta1 == 0.0 {
        return MinresReport { x, preconditioned: Some(0), converged: Some(0) };
    }
    let mut preconditioned = None;
    let (mut r2, mut oldb, mut beta) = (r1.clone(), 0.0, beta1);
    let (mut dbar, mut epsln, mut phibar, mut cs, mut sn) = (0.0f64, 0.0f64, beta1, -1.0f64, 0.0f64);
    let (mut w, mut w2) = (vec![0.0; n], vec![0.0; n]);
    for it in 1..=MAX_ITERATIONS {
        let v: Vec<f64> = y.iter().map(|e| e / beta).collect();
        y = apply(&v);
        if it >= 2 {
            y.iter_mut().zip(&r1).for_each(|(y, r)| *y -= (beta / oldb) * r);
        }
        let alfa = dot(&v, &y);
        y.iter_mut().zip(&r2).for_each(|(y, r)| *y -= (alfa / beta) * r);
        r1 = std::mem::replace(&mut r2, y);
        y = precondition(&r2);
        oldb = beta;
        beta = dot(&r2, &y).sqrt();
        let oldeps = epsln;
        let delta = cs * dbar + sn * alfa;
        let gbar = sn * dbar - cs * alfa;
        epsln = sn * beta;
        dbar = -cs * beta;
        let gamma = gbar.hypot(beta).max(f64::MIN_POSITIVE);
        (cs, sn) = (gbar / gamma, beta / gamma);
        let phi = cs * phibar;
        phibar *= sn;
        let w1 = std::mem::replace(&mut w2, std::mem::take(&mut w));
        w = (0..n).map(|i| (v[i] - oldeps * w1[i] - delta * w2[i]) / gamma).collect();
        x.iter_mut().zip(&w).for_each(|(x, w)| *x += phi * w);
        if phibar <= tol * beta1 && preconditioned.is_none() {
            preconditioned = Some(it);
        }
        if phibar == 0.0 || converged(&x) {
            return MinresReport { x, preconditioned: preconditioned.or(Some(it)), converged: Some(it) };
        }
    }
    MinresReport { x, preconditioned, converged: None }
}

/// A step's saddle point on the free velocity unknowns, and what its preconditioners need.
pub struct Saddle {
    pub a: Sparse,
    pub b: Sparse,
    pub bt: Sparse,
    /// The block-Jacobi blocks' unknowns (free numbering).
    pub blocks: Vec<Vec<usize>>,
    /// Cahouet–Chabard: the (η-weighted) mass term's inverse and the Δt/ρ̃-weighted Laplacian.
    pub mass_inverse: Vec<f64>,
    pub laplacian: Sparse,
    /// The lumped P1 pressure mass' inverse (W⁻¹ of the grad-div term).
    pub lumped_inverse: Vec<f64>,
    /// The pressure vertices whose mass term is 1/ŝ: those touching an element a particle
    /// covers part of; and those touching an obstacle's elements only (the Schur blocks
    /// cover both).
    pub particle_vertices: Vec<bool>,
    pub obstacle_vertices: Vec<bool>,
}

impl Saddle {
    /// The operators of `f`'s step after `step`, covered where its particles are.
    pub fn export(f: &mut CpuFluid, step: usize) -> Result<Saddle> {
        f.cover_particles();
        let ops = f.step_operators(step)?;
        let (nv, np) = (ops.n_velocity, ops.n_pressure);
        let dirichlet = f.dirichlet_rows(f.t);
        let mut free = vec![usize::MAX; nv];
        let mut n_free = 0;
        for i in (0..nv).filter(|&i| !dirichlet[i]) {
            free[i] = n_free;
            n_free += 1;
        }
        let sys = &ops.system;
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for row in 0..nv + np {
            for k in sys.row_ptr[row] as usize..sys.row_ptr[row + 1] as usize {
                let (c, v) = (sys.col_idx[k] as usize, ops.system_f64[k]);
                match (row < nv, c < nv) {
                    (true, true) if free[row] != usize::MAX && free[c] != usize::MAX => a.push((free[row], free[c], v)),
                    (false, true) if free[c] != usize::MAX => b.push((row - nv, free[c], v)),
                    _ => {}
                }
            }
        }
        let (a, b) = (Sparse::from_triplets(n_free, n_free, a), Sparse::from_triplets(np, n_free, b));
        // The export's blocks: their unknowns (BlockJacobi inverts them again on A_γ).
        let blocks = ops.blocks.iter().map(|blk| blk.dofs.iter().map(|&d| free[d as usize]).filter(|&d| d != usize::MAX).collect()).collect();
        let l = ops.pressure_laplacian.as_ref().context("a transient step has the Cahouet–Chabard Laplacian")?;
        let laplacian = Sparse::from_triplets(np, np, (0..np).flat_map(|r| (l.row_ptr[r] as usize..l.row_ptr[r + 1] as usize).map(move |k| (r, l.col_idx[k] as usize, l.values[k] as f64))).collect());
        let mut lumped = vec![0.0; np];
        let mut particle_vertices = vec![false; np];
        let mut obstacle_vertices = vec![false; np];
        let space = &f.space;
        let n_obstacles = f.problem.obstacles.len() as u32;
        for (t, tri) in space.mesh.triangles.iter().enumerate() {
            let (_, area) = crate::fem::basis::bary_gradients(&tri.map(|i| space.mesh.points[i]));
            let (mut by_particle, mut by_obstacle) = (false, false);
            if f.cover.is_covered(t) {
                f.cover.for_each_point(t, |qp| {
                    by_particle |= qp.chi > 0.0 && qp.body >= n_obstacles;
                    by_obstacle |= qp.chi > 0.0 && qp.body < n_obstacles;
                });
            }
            for &node in &space.elements[t][..3] {
                lumped[space.p(node) - nv] += area / 3.0;
                particle_vertices[space.p(node) - nv] |= by_particle;
                obstacle_vertices[space.p(node) - nv] |= by_obstacle;
            }
        }
        // As the exported tables: the outlet's Dirichlet rows (their Laplacian row is its
        // diagonal alone) and the particles' vertices are not the obstacle's.
        (0..np).filter(|&i| particle_vertices[i] || laplacian.row_ptr[i + 1] - laplacian.row_ptr[i] == 1).for_each(|i| obstacle_vertices[i] = false);
        Ok(Saddle {
            bt: b.transpose(),
            a,
            b,
            blocks,
            mass_inverse: ops.pressure_mass_inverse.iter().map(|&v| v as f64).collect(),
            laplacian,
            lumped_inverse: lumped.iter().map(|m| 1.0 / m).collect(),
            particle_vertices,
            obstacle_vertices,
        })
    }

    /// G = Bᵀ W⁻¹ B.
    pub fn grad_div(&self) -> Sparse {
        let mut t = Vec::new();
        for k in 0..self.b.n_rows() {
            let row = self.b.row_ptr[k]..self.b.row_ptr[k + 1];
            for i in row.clone() {
                for j in row.clone() {
                    t.push((self.b.col[i], self.b.col[j], self.lumped_inverse[k] * self.b.val[i] * self.b.val[j]));
                }
            }
        }
        Sparse::from_triplets(self.a.n_rows(), self.a.n_rows(), t)
    }

    /// γ₀: the median of A_ii / G_ii over the unknowns outside the blocks.
    pub fn gamma_scale(&self, grad_div: &Sparse) -> f64 {
        let mut in_block = vec![false; self.a.n_rows()];
        self.blocks.iter().flatten().for_each(|&d| in_block[d] = true);
        let (a, g) = (self.a.diagonal(), grad_div.diagonal());
        let mut ratios: Vec<f64> = (0..a.len()).filter(|&i| !in_block[i] && g[i] > 0.0).map(|i| a[i] / g[i]).collect();
        ratios.sort_by(f64::total_cmp);
        ratios.get(ratios.len() / 2).copied().unwrap_or(1.0)
    }
}

/// The Schur complement's estimate B Â⁻¹ Bᵀ (Â⁻¹ block Jacobi) on groups of particle and
/// obstacle vertices, dense and inverted: each vertex joins the velocity block holding most of
/// its B row's unknowns. Where the exported tables take the diagonal ŝ (or the μ-scaled mass),
/// these blocks keep the coupling between a cluster's pressure unknowns.
pub struct SchurBlocks {
    pub groups: Vec<Vec<usize>>,
    /// Each group's dense estimate (row-major), and its inverse.
    pub estimates: Vec<Vec<f64>>,
    pub inverses: Vec<Vec<f64>>,
}

impl SchurBlocks {
    pub fn new(s: &Saddle, bj: &BlockJacobi) -> Result<SchurBlocks> {
        let nv = s.a.n_rows();
        let mut owner = vec![usize::MAX; nv];
        for (b, (dofs, _)) in bj.blocks.iter().enumerate() {
            dofs.iter().for_each(|&d| owner[d] = b);
        }
        let mut groups = vec![Vec::new(); bj.blocks.len()];
        for i in (0..s.b.n_rows()).filter(|&i| s.particle_vertices[i] || s.obstacle_vertices[i]) {
            let mut blocks: Vec<usize> = (s.b.row_ptr[i]..s.b.row_ptr[i + 1]).map(|k| owner[s.b.col[k]]).filter(|&b| b != usize::MAX).collect();
            if let Some(b) = crate::gpu::cluster_twins::most_common(&mut blocks) {
                groups[b].push(i);
            }
        }
        groups.retain(|g| !g.is_empty());
        let mut y = vec![0.0; nv];
        let (mut estimates, mut inverses) = (Vec::new(), Vec::new());
        for g in &groups {
            let m = g.len();
            let mut dense = vec![0.0; m * m];
            for (cj, &j) in g.iter().enumerate() {
                let touched = bj.apply_sparse(&owner, (s.b.row_ptr[j]..s.b.row_ptr[j + 1]).map(|k| (s.b.col[k], s.b.val[k])), &mut y);
                for (ci, &i) in g.iter().enumerate() {
                    dense[ci * m + cj] = (s.b.row_ptr[i]..s.b.row_ptr[i + 1]).map(|k| s.b.val[k] * y[s.b.col[k]]).sum();
                }
                touched.iter().for_each(|&d| y[d] = 0.0);
            }
            // Symmetric up to round-off: symmetrized before the Cholesky.
            for a in 0..m {
                for b in 0..a {
                    let v = 0.5 * (dense[a * m + b] + dense[b * m + a]);
                    (dense[a * m + b], dense[b * m + a]) = (v, v);
                }
            }
            inverses.push(crate::cpu::spd_inverse(&dense, m).context("a cluster's Schur estimate is not positive definite")?);
            estimates.push(dense);
        }
        Ok(SchurBlocks { groups, estimates, inverses })
    }

    /// z on the groups' vertices = the inverse estimate times r there (z elsewhere unchanged).
    pub fn apply(&self, r: &[f64], z: &mut [f64]) {
        for (g, inv) in self.groups.iter().zip(&self.inverses) {
            let m = g.len();
            for (a, &i) in g.iter().enumerate() {
                z[i] = (0..m).map(|b| inv[a * m + b] * r[g[b]]).sum();
            }
        }
    }
}

/// Block Jacobi of a matrix: dense inverses on the blocks, point Jacobi elsewhere.
pub struct BlockJacobi {
    inverse_diagonal: Vec<f64>,
    blocks: Vec<(Vec<usize>, Vec<f64>)>,
}

impl BlockJacobi {
    pub fn new(a: &Sparse, blocks: &[Vec<usize>]) -> Result<BlockJacobi> {
        let mut local = vec![usize::MAX; a.n_rows()];
        let mut out = Vec::with_capacity(blocks.len());
        for dofs in blocks.iter().filter(|d| !d.is_empty()) {
            let m = dofs.len();
            dofs.iter().enumerate().for_each(|(i, &d)| local[d] = i);
            let mut dense = vec![0.0; m * m];
            for (i, &d) in dofs.iter().enumerate() {
                for k in a.row_ptr[d]..a.row_ptr[d + 1] {
                    if local[a.col[k]] != usize::MAX {
                        dense[i * m + local[a.col[k]]] = a.val[k];
                    }
                }
            }
            dofs.iter().for_each(|&d| local[d] = usize::MAX);
            out.push((dofs.clone(), crate::cpu::spd_inverse(&dense, m).context("a block of A is not positive definite")?));
        }
        Ok(BlockJacobi { inverse_diagonal: a.diagonal().iter().map(|d| 1.0 / d).collect(), blocks: out })
    }

    /// y = the preconditioner times a sparse r (entries (unknown, value); `owner`: each
    /// unknown's block or usize::MAX), written into a zero `y`; returns the unknowns written.
    pub fn apply_sparse(&self, owner: &[usize], r: impl Iterator<Item = (usize, f64)>, y: &mut [f64]) -> Vec<usize> {
        let mut touched = Vec::new();
        let mut by_block: std::collections::BTreeMap<usize, Vec<(usize, f64)>> = Default::default();
        for (d, v) in r {
            match owner[d] {
                usize::MAX => {
                    y[d] += v * self.inverse_diagonal[d];
                    touched.push(d);
                }
                b => by_block.entry(b).or_default().push((d, v)),
            }
        }
        for (b, entries) in by_block {
            let (dofs, inv) = &self.blocks[b];
            let m = dofs.len();
            let local: std::collections::HashMap<usize, usize> = dofs.iter().enumerate().map(|(i, &d)| (d, i)).collect();
            let entries: Vec<(usize, f64)> = entries.iter().map(|&(d, v)| (local[&d], v)).collect();
            for (i, &d) in dofs.iter().enumerate() {
                y[d] += entries.iter().map(|&(j, v)| inv[i * m + j] * v).sum::<f64>();
                touched.push(d);
            }
        }
        touched
    }

    pub fn apply(&self, r: &[f64]) -> Vec<f64> {
        let mut z: Vec<f64> = r.iter().zip(&self.inverse_diagonal).map(|(r, d)| r * d).collect();
        for (dofs, inv) in &self.blocks {
            let m = dofs.len();
            for (i, &d) in dofs.iter().enumerate() {
                z[d] = (0..m).map(|j| inv[i * m + j] * r[dofs[j]]).sum();
            }
        }
        z
    }
}

/// Every count of one scene at each of GAMMAS.
pub fn saddle_rows(name: &str, scene: &Scene, gammas: &[f64]) -> Result<Vec<SaddleRow>> {
    let mut f = CpuFluid::new(scene.problem.clone())?;
    let s = Saddle::export(&mut f, 1)?;
    let (nv, np) = (s.a.n_rows(), s.b.n_rows());
    let grad_div = s.grad_div();
    let gamma0 = s.gamma_scale(&grad_div);
    let laplacian = s.laplacian.lu()?;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let g: Vec<f64> = (0..np).map(|_| rng.random_range(-1.0..1.0)).collect();
    let fv: Vec<f64> = (0..nv).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut rows = Vec::new();
    for &c in gammas {
        let gamma = c * gamma0;
        let clock = std::time::Instant::now();
        let a = match c {
            0.0 => s.a.clone(),
            _ => Sparse::from_triplets(nv, nv, s.a.triplets().chain(grad_div.triplets().map(|(r, col, v)| (r, col, gamma * v))).collect()),
        };
        let a_lu = a.lu()?;
        let schur = |p: &[f64]| s.b.apply(&a_lu.solve(&s.bt.apply(p)));
        let cahouet_chabard = |r: &[f64]| -> Vec<f64> {
            let l = laplacian.solve(r);
            (0..np).map(|i| (s.mass_inverse[i] + gamma * s.lumped_inverse[i]) * r[i] + l[i]).collect()
        };
        let (_, uzawa_iterations) = pcg(&schur, &cahouet_chabard, &g, TOLERANCE);
        let bj = BlockJacobi::new(&a, &s.blocks)?;
        let (mut uzawa_schur_block_iterations, mut schur_blocks, mut schur_diagonal_mismatch) = (None, 0, 0.0f64);
        #[allow(clippy::type_complexity)] // a one-off tuple, named where it is used
        let mut schur_preconditioner: Option<Box<dyn Fn(&[f64]) -> Vec<f64>>> = None;
        if c == 0.0 && s.particle_vertices.iter().chain(&s.obstacle_vertices).any(|&v| v) {
            let sb = SchurBlocks::new(&s, &bj)?;
            for (g, est) in sb.groups.iter().zip(&sb.estimates) {
                for (a, &i) in g.iter().enumerate().filter(|(_, &i)| s.particle_vertices[i]) {
                    let exported = 1.0 / s.mass_inverse[i];
                    schur_diagonal_mismatch = schur_diagonal_mismatch.max((est[a * g.len() + a] - exported).abs() / exported);
                }
            }
            let mut in_group = vec![false; np];
            sb.groups.iter().flatten().for_each(|&i| in_group[i] = true);
            schur_blocks = sb.groups.len();
            let (laplacian, mass_inverse) = (&laplacian, &s.mass_inverse);
            let with_blocks = move |r: &[f64]| -> Vec<f64> {
                let mut z = laplacian.solve(r);
                let mut blocked = vec![0.0; np];
                sb.apply(r, &mut blocked);
                (0..np).for_each(|i| z[i] += if in_group[i] { blocked[i] } else { mass_inverse[i] * r[i] });
                z
            };
            uzawa_schur_block_iterations = pcg(&schur, &with_blocks, &g, TOLERANCE).1;
            schur_preconditioner = Some(Box::new(with_blocks));
        }
        let inner = INNER_TOLERANCES.map(|tol| pcg(&|x| a.apply(x), &|r| bj.apply(r), &fv, tol).1);
        let whole = |x: &[f64]| -> Vec<f64> {
            let (u, p) = x.split_at(nv);
            let mut y = a.apply(u);
            y.iter_mut().zip(s.bt.apply(p)).for_each(|(y, v)| *y += v);
            y.extend(s.b.apply(u));
            y
        };
        let block_diagonal_with = |schur_inverse: &dyn Fn(&[f64]) -> Vec<f64>, r: &[f64]| -> Vec<f64> {
            let mut z = bj.apply(&r[..nv]);
            z.extend(schur_inverse(&r[nv..]));
            z
        };
        let block_diagonal = |r: &[f64]| block_diagonal_with(&cahouet_chabard, r);
        let rhs: Vec<f64> = fv.iter().chain(&g).copied().collect();
        // Each block's residual relative to its right-hand side, as Uzawa-CG's exact solves
        // leave the velocity rows' at zero and stop on the pressure rows'.
        let block_residuals = |x: &[f64]| -> [f64; 2] {
            let r: Vec<f64> = whole(x).iter().zip(&rhs).map(|(kx, b)| b - kx).collect();
            [norm(&r[..nv]) / norm(&fv), norm(&r[nv..]) / norm(&g)]
        };
        let converged = |x: &[f64]| block_residuals(x).iter().all(|&r| r <= TOLERANCE);
        // With γ > 0 block Jacobi no longer approximates A_γ (the inner counts): not run.
        let m = (c == 0.0).then(|| minres(&whole, &block_diagonal, &rhs, TOLERANCE, &converged));
        let (minres_preconditioned, minres_iterations, residual) = match &m {
            Some(m) => (m.preconditioned, m.converged, block_residuals(&m.x)),
            None => (None, None, [f64::NAN; 2]),
        };
        let minres_schur_block_iterations = schur_preconditioner.as_ref().and_then(|sp| minres(&whole, &|r| block_diagonal_with(sp, r), &rhs, TOLERANCE, &converged).converged);
        eprintln!("bench saddle: {name}, eps {:.0e}, gamma {c} gamma0: Uzawa {uzawa_iterations:?}, inner {inner:?}, Schur blocks {uzawa_schur_block_iterations:?} ({schur_blocks} blocks, diagonal mismatch {schur_diagonal_mismatch:.1e}), MINRES {minres_preconditioned:?} / {minres_iterations:?}, {residual:?}, with the Schur blocks {minres_schur_block_iterations:?} ({:.1} s)", scene.problem.epsilon, clock.elapsed().as_secs_f64());
        rows.push(SaddleRow {
            scene: name.into(),
            epsilon: scene.problem.epsilon,
            velocity_unknowns: nv,
            pressure_unknowns: np,
            gamma_over_gamma0: c,
            gamma,
            uzawa_iterations,
            uzawa_schur_block_iterations,
            schur_blocks,
            schur_diagonal_mismatch,
            inner_iterations: inner,
            minres_preconditioned_iterations: minres_preconditioned,
            minres_iterations,
            minres_block_residuals: residual,
            minres_schur_block_iterations,
        });
    }
    Ok(rows)
}

/// The cylinder's channel without the cylinder, in the scene names.
const OPEN_CHANNEL: &str = "no cylinder";

/// The 20 settling disks of `bench solver` at nx × ny cells, its penalized cylinder, and the
/// cylinder's channel without it.
fn scenes(small: bool) -> Result<Vec<(String, Scene)>> {
    let mut out = Vec::new();
    let (settling, obstacle): (&[[usize; 2]], &[[usize; 2]]) = if small { (&[[25, 10]], &[[24, 8]]) } else { (&[[25, 10], [50, 20], [100, 40]], &[[24, 8], [48, 16], [96, 32]]) };
    for &[nx, ny] in settling {
        for eps in if small { &[1e-2][..] } else { &[1e-2, 1e-4][..] } {
            out.push((format!("20 disks {nx}x{ny}"), super::solver::settling_scene(nx, ny, *eps)?));
        }
    }
    for &[nx, ny] in obstacle {
        for eps in if small { &[1e-6][..] } else { &[1e-2, 1e-4, 1e-6][..] } {
            out.push((format!("cylinder {nx}x{ny}"), super::solver::obstacle_scene(nx, ny, *eps)?));
        }
        out.push((format!("{OPEN_CHANNEL} {nx}x{ny}"), super::solver::open_channel_scene(nx, ny)?));
    }
    if !small {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("cases/pipe-100.toml");
        out.push(("pipe-100".into(), Scene::from_str(&std::fs::read_to_string(&path)?, &path)?));
    }
    Ok(out)
}

pub fn bench_saddle(small: bool) -> Result<SaddleReport> {
    let mut rows = Vec::new();
    let gammas: &[f64] = if small { &[0.0, 10.0] } else { &GAMMAS };
    for (name, scene) in scenes(small)? {
        // pipe-100's inner solves on A_γ would take thousands of iterations beyond γ₀; the open
        // channel is the cylinder's reference without a penalty (γ = 0 only).
        let gammas = match &name {
            n if n == "pipe-100" => &gammas[..2],
            n if n.starts_with(OPEN_CHANNEL) => &gammas[..1],
            _ => gammas,
        };
        rows.extend(saddle_rows(&name, &scene, gammas)?);
    }
    Ok(SaddleReport { tolerance: TOLERANCE, inner_tolerances: INNER_TOLERANCES, rows })
}
