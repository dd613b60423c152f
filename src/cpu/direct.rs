//! faer's sparse direct solvers on the step matrix: the symbolic factorization once per mesh,
//! the numeric factorization only when the matrix values change.
//!
//! The matrix is kept in CSR; faer reads it as the CSC matrix of Aᵀ, so the LU solves A x = b
//! with faer's transpose solve (the LDLᵀ matrix is symmetric).

use crate::fem::Pattern;
use anyhow::{anyhow, Result};
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Lu, SymbolicLu};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::MatMut;

/// LU for steady Newton solves (the Jacobian is not symmetric); LDLᵀ with refinement for the
/// symmetric transient step matrix.
pub(super) enum Solver {
    /// Not analysed yet: the symbolic factorization runs before the first numeric one, so a
    /// problem that is never solved on the CPU (the GPU step's host mirror) never pays for it.
    Pending {
        symmetric: bool,
    },
    Lu(DirectSolver),
    Ldlt(SymmetricSolver),
}

impl Solver {
    /// The symbolic factorization of the pattern, if it is not done yet; `n_velocity` unknowns
    /// come first (the LDLT's positive pivots).
    pub(super) fn analyse(&mut self, pattern: &Pattern, n_velocity: usize) -> Result<()> {
        if let Solver::Pending { symmetric } = *self {
            *self = match symmetric {
                true => Solver::Ldlt(SymmetricSolver::new(pattern, (0..pattern.n()).map(|i| if i < n_velocity { 1 } else { -1 }).collect())?),
                false => Solver::Lu(DirectSolver::new(pattern)?),
            };
        }
        Ok(())
    }
    pub(super) fn factorizations(&self) -> usize {
        match self {
            Solver::Pending { .. } => 0,
            Solver::Lu(s) => s.factorizations,
            Solver::Ldlt(s) => s.factorizations,
        }
    }
    pub(super) fn solves(&self) -> usize {
        match self {
            Solver::Pending { .. } => 0,
            Solver::Lu(s) => s.solves,
            Solver::Ldlt(s) => s.solves,
        }
    }
    pub(super) fn is_factorized(&self) -> bool {
        match self {
            Solver::Pending { .. } => false,
            Solver::Lu(s) => s.is_factorized(),
            Solver::Ldlt(s) => s.is_factorized(),
        }
    }
    pub(super) fn symmetric(&self) -> bool {
        matches!(self, Solver::Ldlt(_) | Solver::Pending { symmetric: true })
    }
    pub(super) fn symbolic_seconds(&self) -> f64 {
        match self {
            Solver::Pending { .. } => 0.0,
            Solver::Lu(s) => s.symbolic_seconds,
            Solver::Ldlt(s) => s.symbolic_seconds,
        }
    }
    pub fn describe(&self) -> String {
        match self {
            Solver::Pending { symmetric: false } | Solver::Lu(_) => "sparse LU".into(),
            Solver::Pending { symmetric: true } => "sparse LDLT (0 refinement steps)".into(),
            Solver::Ldlt(s) => format!("sparse LDLT ({} refinement steps)", s.refinement_steps),
        }
    }
}

/// Bytes of LU (its factors and the numeric factorization's workspace) per entry of the LDLᵀ
/// factor of the same pattern, which is known before the numeric factorization where LU's is
/// not (its pivots choose it). Measured as the growth of the peak resident set over the first
/// factorization on dfg-2d1-penalized's box meshes L1–L3 (165k–280k unknowns): 66 / 69 / 82.
/// The ratio grows with the mesh, so 96 is a margin for meshes near these, not a bound.
const LU_BYTES_PER_LDLT_ENTRY: u64 = 96;

/// The pattern as faer's symbolic matrix (CSR read as the CSC of its transpose).
fn symbolic_matrix(pattern: &Pattern) -> SymbolicSparseColMatRef<'_, usize> {
    let n = pattern.n();
    SymbolicSparseColMatRef::new_checked(n, n, &pattern.row_ptr, None, &pattern.col_idx)
}

/// The symbolic LDLᵀ (AMD ordering) of the pattern: the symmetric solver's analysis and the
/// LU's memory estimate.
fn symbolic_ldlt(pattern: &Pattern) -> Result<faer::sparse::linalg::cholesky::SymbolicCholesky<usize>> {
    use faer::sparse::linalg::cholesky::{factorize_symbolic_cholesky, SymmetricOrdering};
    factorize_symbolic_cholesky(symbolic_matrix(pattern), faer::Side::Lower, SymmetricOrdering::Amd, Default::default()).map_err(|e| anyhow!("symbolic LDLT factorization failed: {e:?}"))
}

/// Sparse LU with partial pivoting.
pub struct DirectSolver {
    symbolic: SymbolicLu<usize>,
    lu: Option<Lu<usize, f64>>,
    pub factorizations: usize,
    pub solves: usize,
    pub symbolic_seconds: f64,
}

impl DirectSolver {
    pub fn new(pattern: &Pattern) -> Result<Self> {
        Self::within(pattern, crate::memory::available_bytes())
    }

    /// The same where `available` bytes are left: an LU that cannot fit by the estimate stops
    /// here, not in the kernel's OOM killer midway through a Newton iteration.
    pub fn within(pattern: &Pattern, available: Option<u64>) -> Result<Self> {
        let t0 = std::time::Instant::now();
        let n = pattern.n();
        let ldlt_entries = symbolic_ldlt(pattern)?.len_val();
        let need = LU_BYTES_PER_LDLT_ENTRY * ldlt_entries as u64;
        let what = format!("the CPU reference's LU factorization of {n} unknowns (estimated from {ldlt_entries} LDLT factor entries)");
        crate::memory::check_fits(need, available, &what, super::CPU_REFERENCE.instead)?;
        let symbolic = SymbolicLu::try_new(symbolic_matrix(pattern)).map_err(|e| anyhow!("symbolic LU factorization failed: {e:?}"))?;
        Ok(DirectSolver { symbolic, lu: None, factorizations: 0, solves: 0, symbolic_seconds: t0.elapsed().as_secs_f64() })
    }

    pub fn factorize(&mut self, pattern: &Pattern, values: &[f64]) -> Result<()> {
        let mat = SparseColMatRef::new(symbolic_matrix(pattern), values);
        // The old factor goes first: kept while the new one was made, it raised the peak by
        // 1.4 GB at dfg-2d1-penalized's L3.
        self.lu = None;
        self.lu = Some(Lu::try_new_with_symbolic(self.symbolic.clone(), mat).map_err(|e| anyhow!("numeric LU factorization failed: {e:?}"))?);
        self.factorizations += 1;
        Ok(())
    }

    pub fn is_factorized(&self) -> bool {
        self.lu.is_some()
    }

    /// Overwrites `rhs` with the solution of A x = rhs.
    pub fn solve_in_place(&mut self, rhs: &mut [f64]) -> Result<()> {
        let lu = self.lu.as_ref().ok_or_else(|| anyhow!("solve before factorization"))?;
        let n = rhs.len();
        let col = MatMut::from_column_major_slice_mut(rhs, n, 1);
        lu.solve_transpose_in_place(col);
        self.solves += 1;
        Ok(())
    }
}

/// Sparse LDLᵀ of the symmetric step matrix (transient steps without convection in the matrix).
/// The matrix is first scaled symmetrically, D A D, so that velocity diagonals and the
/// pressure rows' estimated Schur diagonals Σ_j A_ij²/A_jj are one (the rigidity penalty makes
/// the unscaled entries span ten orders). The saddle point is indefinite: pivots take the
/// expected sign (+ velocity, − pressure) and a pivot that is too small or of the wrong sign is
/// replaced (faer's dynamic regularization), so the factorization is of a slightly perturbed
/// matrix and `solve` refines iteratively against the true one.
pub struct SymmetricSolver {
    symbolic: faer::sparse::linalg::cholesky::SymbolicCholesky<usize>,
    l_values: Vec<f64>,
    signs: Vec<i8>,
    scale: Vec<f64>,
    scaled: Vec<f64>,
    factorized: bool,
    pub factorizations: usize,
    pub solves: usize,
    pub refinement_steps: usize,
    pub symbolic_seconds: f64,
}

impl SymmetricSolver {
    /// `signs[i]` is +1 for a velocity unknown and −1 for a pressure unknown.
    pub fn new(pattern: &Pattern, signs: Vec<i8>) -> Result<Self> {
        Self::within(pattern, signs, crate::memory::available_bytes())
    }

    /// The same where `available` bytes are left: the factor's size is known from the symbolic
    /// factorization, so one that cannot fit stops here, not in the kernel's OOM killer
    /// midway through the numeric factorization (pipe-10k on a 24 GB machine).
    pub fn within(pattern: &Pattern, signs: Vec<i8>, available: Option<u64>) -> Result<Self> {
        let t0 = std::time::Instant::now();
        let n = pattern.n();
        let symbolic = symbolic_ldlt(pattern)?;
        // The factor, the scaled matrix and the numeric factorization's workspace.
        let scratch = symbolic.factorize_numeric_ldlt_scratch::<f64>(faer::get_global_parallelism(), Default::default()).size_bytes();
        let need = 8 * (symbolic.len_val() + pattern.nnz()) as u64 + scratch as u64;
        let what = format!("the CPU reference's LDLT factorization of {n} unknowns ({} factor entries)", symbolic.len_val());
        crate::memory::check_fits(need, available, &what, super::CPU_REFERENCE.instead)?;
        let l_values = vec![0.0; symbolic.len_val()];
        Ok(SymmetricSolver {
            symbolic,
            l_values,
            scale: vec![1.0; n],
            scaled: vec![0.0; pattern.nnz()],
            signs,
            factorized: false,
            factorizations: 0,
            solves: 0,
            refinement_steps: 0,
            symbolic_seconds: t0.elapsed().as_secs_f64(),
        })
    }

    pub fn factorize(&mut self, pattern: &Pattern, values: &[f64]) -> Result<()> {
        use faer::dyn_stack::{MemBuffer, MemStack};
        use faer::linalg::cholesky::ldlt::factor::LdltRegularization;
        let n = pattern.n();
        // The scale and the factor are overwritten from here: a failure leaves no factor.
        self.factorized = false;
        for r in 0..n {
            let d = values[pattern.diagonal_position(r)].abs();
            self.scale[r] = if self.signs[r] > 0 && d > 0.0 { 1.0 / d.sqrt() } else { 0.0 };
        }
        for r in 0..n {
            if self.scale[r] == 0.0 {
                let mut s = 0.0;
                for k in pattern.row_ptr[r]..pattern.row_ptr[r + 1] {
                    let j = pattern.col_idx[k];
                    if self.signs[j] > 0 {
                        s += (values[k] * self.scale[j]).powi(2);
                    }
                }
                let d = values[pattern.diagonal_position(r)].abs();
                self.scale[r] = 1.0 / s.max(d).max(1e-300).sqrt();
            }
        }
        for r in 0..n {
            for k in pattern.row_ptr[r]..pattern.row_ptr[r + 1] {
                self.scaled[k] = self.scale[r] * values[k] * self.scale[pattern.col_idx[k]];
            }
        }
        let mat = SparseColMatRef::new(symbolic_matrix(pattern), &self.scaled);
        let par = faer::get_global_parallelism();
        let mut mem = MemBuffer::try_new(self.symbolic.factorize_numeric_ldlt_scratch::<f64>(par, Default::default())).map_err(|_| anyhow!("out of memory for the LDLT workspace"))?;
        let reg = LdltRegularization { dynamic_regularization_signs: Some(&self.signs), dynamic_regularization_delta: 1e-10, dynamic_regularization_epsilon: 1e-14 };
        // (Thresholds relative to the scaled matrix, whose velocity diagonal is one.)
        self.symbolic
            .factorize_numeric_ldlt(&mut self.l_values, mat, faer::Side::Lower, reg, par, MemStack::new(&mut mem), Default::default())
            .map_err(|e| anyhow!("numeric LDLT factorization failed: {e:?}"))?;
        self.factorized = true;
        self.factorizations += 1;
        Ok(())
    }

    pub fn is_factorized(&self) -> bool {
        self.factorized
    }

    /// Solves A x = b with iterative refinement against the true A (CSR `values`); returns x
    /// and the final relative residual.
    pub fn solve(&mut self, pattern: &Pattern, values: &[f64], b: &[f64], tol: f64, max_refine: usize) -> Result<(Vec<f64>, f64)> {
        use faer::dyn_stack::{MemBuffer, MemStack};
        use faer::sparse::linalg::cholesky::LdltRef;
        if !self.factorized {
            return Err(anyhow!("solve before factorization"));
        }
        let n = b.len();
        let par = faer::get_global_parallelism();
        let mut mem = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(1, par));
        let ldlt = LdltRef::new(&self.symbolic, &self.l_values);
        let bnorm = b.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
        let d = &self.scale;
        let mut x: Vec<f64> = b.iter().zip(d).map(|(bi, di)| bi * di).collect();
        ldlt.solve_in_place_with_conj(faer::Conj::No, MatMut::from_column_major_slice_mut(&mut x, n, 1), par, MemStack::new(&mut mem));
        x.iter_mut().zip(d).for_each(|(xi, di)| *xi *= di);
        let mut r = vec![0.0; n];
        let mut rel = f64::INFINITY;
        for _ in 0..=max_refine {
            pattern.spmv(values, &x, &mut r);
            r.iter_mut().zip(b).for_each(|(ri, bi)| *ri = bi - *ri);
            let previous = rel;
            rel = r.iter().map(|v| v * v).sum::<f64>().sqrt() / bnorm;
            // Stop at the tolerance, or when refinement stagnates at round-off.
            if rel <= tol || !rel.is_finite() || rel > 0.5 * previous {
                break;
            }
            r.iter_mut().zip(d).for_each(|(ri, di)| *ri *= di);
            ldlt.solve_in_place_with_conj(faer::Conj::No, MatMut::from_column_major_slice_mut(&mut r, n, 1), par, MemStack::new(&mut mem));
            x.iter_mut().zip(r.iter().zip(d)).for_each(|(xi, (ri, di))| *xi += ri * di);
            self.refinement_steps += 1;
        }
        self.solves += 1;
        Ok((x, rel))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::Space;

    #[test]
    fn a_factor_beyond_the_available_memory_stops_before_it_is_allocated() {
        let space = Space::new(crate::mesh::channel(1.0, 0.5, 4, 2));
        let pattern = Pattern::new(&space);
        let n_velocity = 2 * space.n_velocity_nodes();
        let signs: Vec<i8> = (0..pattern.n()).map(|i| if i < n_velocity { 1 } else { -1 }).collect();
        let fits = SymmetricSolver::within(&pattern, signs.clone(), None).expect("no limit known");
        // The need the check computes: at least the factor's values.
        let factor = 8 * fits.l_values.len() as u64;
        let e = SymmetricSolver::within(&pattern, signs.clone(), Some(factor / 2)).err().expect("half the factor cannot fit").to_string();
        assert!(e.contains(&format!("LDLT factorization of {} unknowns", pattern.n())) && e.contains("--backend gpu"), "{e}");
        assert!(SymmetricSolver::within(&pattern, signs, Some(100 * factor + (1 << 24))).is_ok());
    }

    #[test]
    fn an_lu_beyond_its_estimate_stops_before_its_analysis_and_one_within_refactorizes() {
        let space = Space::new(crate::mesh::channel(1.0, 0.5, 4, 2));
        let pattern = Pattern::new(&space);
        let n = pattern.n();
        let need = LU_BYTES_PER_LDLT_ENTRY * symbolic_ldlt(&pattern).unwrap().len_val() as u64;
        let e = DirectSolver::within(&pattern, Some(need - 1)).err().expect("a byte short of the estimate").to_string();
        assert!(e.contains(&format!("LU factorization of {n} unknowns")) && e.contains("--backend gpu"), "{e}");
        let mut lu = DirectSolver::within(&pattern, Some(need)).expect("the estimate itself fits");
        // Two factorizations of diagonal matrices on the pattern: the second replaces the first.
        for diagonal in [2.0, 8.0] {
            let mut values = vec![0.0; pattern.nnz()];
            (0..n).for_each(|r| values[pattern.diagonal_position(r)] = diagonal);
            lu.factorize(&pattern, &values).unwrap();
            let mut x = vec![4.0; n];
            lu.solve_in_place(&mut x).unwrap();
            assert!(x.iter().all(|&v| (v - 4.0 / diagonal).abs() < 1e-14), "diagonal {diagonal}");
        }
        assert_eq!(lu.factorizations, 2);
    }
}
