//! `pipeflow bench saddle`'s measurements are what they say (CPU, f64): the cluster Schur
//! blocks' diagonal is the exported ŝ, MINRES solves the whole system, the grad-div term keeps
//! the solution's Schur complement SPD and trades outer for inner iterations, and the blocks
//! lower the outer count.

use pipeflow::bench::saddle::{saddle_rows, TOLERANCE};
use pipeflow::bench::solver::{obstacle_scene, open_channel_scene, settling_scene};

/// Measured: Uzawa-CG 23 (Schur blocks 18), MINRES 86 / 122 (95 with the Schur blocks), and
/// with γ = 10 γ₀ 11 outer and 90 inner iterations (8 without).
#[test]
fn saddle_point_methods_on_twenty_settling_disks() {
    let rows = saddle_rows("20 disks 25x10", &settling_scene(25, 10, 1e-2).unwrap(), &[0.0, 10.0]).unwrap();
    let (plain, augmented) = (&rows[0], &rows[1]);
    println!("{plain:?}\n{augmented:?}");
    assert!(plain.schur_blocks > 0 && plain.schur_diagonal_mismatch < 1e-6, "the Schur blocks' diagonal differs from the exported ŝ by {:.2e}", plain.schur_diagonal_mismatch);
    let (uzawa, blocked) = (plain.uzawa_iterations.unwrap(), plain.uzawa_schur_block_iterations.unwrap());
    assert!(blocked < uzawa, "the Schur blocks took {blocked} iterations, the diagonal {uzawa}");
    assert!(plain.minres_preconditioned_iterations.is_some() && plain.minres_block_residuals.iter().all(|&r| r <= 10.0 * TOLERANCE), "MINRES: {:?}", plain.minres_block_residuals);
    let (minres, minres_blocked) = (plain.minres_iterations.unwrap(), plain.minres_schur_block_iterations.unwrap());
    assert!(minres_blocked < minres, "MINRES with the Schur blocks took {minres_blocked} iterations, without {minres}");
    let (outer, inner) = (augmented.uzawa_iterations.unwrap(), augmented.inner_iterations[0].unwrap());
    assert!(outer < uzawa && inner > 3 * plain.inner_iterations[0].unwrap(), "grad-div: {outer} outer, {inner} inner iterations");
}

/// The Cahouet–Chabard Laplacian B D⁻¹ Bᵀ sees the channel's Dirichlet walls and inflow: the
/// open channel's count stays nearly flat in h, and with the Schur blocks the cylinder costs a
/// few iterations over it, the same at ε = 1e-2 and 1e-6, where the diagonal ŝ at ε = 1e-6
/// costs many more. Measured: open channel 10 / 11 at 24×8 / 48×16 cells (19 / 28 with the
/// P1 Laplacian); cylinder 14 / 18 (ε = 1e-2) and 14 / 18 (ε = 1e-6) with the blocks, 14 / 30
/// at ε = 1e-6 with the diagonal.
#[test]
fn the_cylinders_outer_count_stays_near_the_open_channels() {
    let uzawa = |scene: &pipeflow::scene::Scene| saddle_rows("channel", scene, &[0.0]).unwrap().remove(0);
    let mut open_counts = Vec::new();
    for [nx, ny] in [[24, 8], [48, 16]] {
        let open = uzawa(&open_channel_scene(nx, ny).unwrap()).uzawa_iterations.unwrap();
        let mut with_blocks = Vec::new();
        for eps in [1e-2, 1e-6] {
            let cylinder = uzawa(&obstacle_scene(nx, ny, eps).unwrap());
            let (blocks, diagonal) = (cylinder.uzawa_schur_block_iterations.unwrap(), cylinder.uzawa_iterations.unwrap());
            eprintln!("{nx}x{ny}, eps {eps:e}: open channel {open}, cylinder {blocks} with the Schur blocks, {diagonal} with the diagonal");
            assert!(blocks <= open + 8, "{nx}x{ny}, eps {eps:e}: the cylinder took {blocks} Uzawa iterations, the open channel {open}");
            with_blocks.push(blocks);
        }
        assert!(with_blocks[1] <= with_blocks[0] + 2, "{nx}x{ny}: the Schur blocks took {with_blocks:?} at eps 1e-2 / 1e-6");
        open_counts.push(open);
    }
    assert!(open_counts.iter().all(|&n| n <= 13), "the open channel took {open_counts:?} Uzawa iterations");
    let fine_stiff = uzawa(&obstacle_scene(48, 16, 1e-6).unwrap()).uzawa_iterations.unwrap();
    assert!(fine_stiff > open_counts[1] + 10, "the diagonal ŝ at 48x16, eps 1e-6: {fine_stiff}");
}
