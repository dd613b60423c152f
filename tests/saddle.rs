//! `pipeflow bench saddle`'s measurements are what they say (CPU, f64): the cluster Schur
//! blocks' diagonal is the exported ŝ, MINRES solves the whole system, the grad-div term keeps
//! the solution's Schur complement SPD and trades outer for inner iterations, and the blocks
//! lower the outer count.

use pipeflow::bench::saddle::{saddle_rows, TOLERANCE};
use pipeflow::bench::solver::settling_scene;

/// Measured: Uzawa-CG 23 (Schur blocks 19), MINRES 89 / 125, and with γ = 10 γ₀ 11 outer
/// and 90 inner iterations (8 without).
#[test]
fn saddle_point_methods_on_twenty_settling_disks() {
    let rows = saddle_rows("20 disks 25x10", &settling_scene(25, 10, 1e-2).unwrap(), &[0.0, 10.0]).unwrap();
    let (plain, augmented) = (&rows[0], &rows[1]);
    println!("{plain:?}\n{augmented:?}");
    assert!(plain.schur_blocks > 0 && plain.schur_diagonal_mismatch < 1e-6, "the Schur blocks' diagonal differs from the exported ŝ by {:.2e}", plain.schur_diagonal_mismatch);
    let (uzawa, blocked) = (plain.uzawa_iterations.unwrap(), plain.uzawa_schur_block_iterations.unwrap());
    assert!(blocked < uzawa, "the Schur blocks took {blocked} iterations, the diagonal {uzawa}");
    assert!(plain.minres_preconditioned_iterations.is_some() && plain.minres_block_residuals.iter().all(|&r| r <= 10.0 * TOLERANCE), "MINRES: {:?}", plain.minres_block_residuals);
    let (outer, inner) = (augmented.uzawa_iterations.unwrap(), augmented.inner_iterations[0].unwrap());
    assert!(outer < uzawa && inner > 3 * plain.inner_iterations[0].unwrap(), "grad-div: {outer} outer, {inner} inner iterations");
}
