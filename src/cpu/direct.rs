//! faer's sparse LU on the step matrix: the symbolic factorization once per mesh, the numeric
//! factorization only when the matrix values change.
//!
//! The matrix is kept in CSR; faer reads it as the CSC matrix of Aᵀ, so A x = b is solved with
//! faer's transpose solve.

use crate::fem::Pattern;
use anyhow::{anyhow, Result};
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Lu, SymbolicLu};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::MatMut;

pub struct DirectSolver {
    symbolic: SymbolicLu<usize>,
    lu: Option<Lu<usize, f64>>,
    pub factorizations: usize,
    pub solves: usize,
    pub symbolic_seconds: f64,
    pub factorize_seconds: f64,
}

impl DirectSolver {
    pub fn new(pattern: &Pattern) -> Result<Self> {
        let t0 = std::time::Instant::now();
        let n = pattern.n();
        let sym = SymbolicSparseColMatRef::new_checked(n, n, &pattern.row_ptr, None, &pattern.col_idx);
        let symbolic = SymbolicLu::try_new(sym).map_err(|e| anyhow!("symbolic LU factorization failed: {e:?}"))?;
        Ok(DirectSolver { symbolic, lu: None, factorizations: 0, solves: 0, symbolic_seconds: t0.elapsed().as_secs_f64(), factorize_seconds: 0.0 })
    }

    pub fn factorize(&mut self, pattern: &Pattern, values: &[f64]) -> Result<()> {
        let t0 = std::time::Instant::now();
        let n = pattern.n();
        let sym = SymbolicSparseColMatRef::new_checked(n, n, &pattern.row_ptr, None, &pattern.col_idx);
        let mat = SparseColMatRef::new(sym, values);
        self.lu = Some(Lu::try_new_with_symbolic(self.symbolic.clone(), mat).map_err(|e| anyhow!("numeric LU factorization failed: {e:?}"))?);
        self.factorizations += 1;
        self.factorize_seconds += t0.elapsed().as_secs_f64();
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
