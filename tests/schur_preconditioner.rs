//! The GPU's Schur-complement preconditioner (Cahouet–Chabard tables exported by the CPU) on a
//! particle step and on a channel past a penalized cylinder: preconditioned CG on the exact
//! pressure Schur complement S = B A⁻¹ Bᵀ (dense, f64) must converge in a number of iterations
//! that stays flat in the penalty ε.

mod common;

use nalgebra::{DMatrix, DVector};
use pipeflow::backend::{step, StageTimes};
use pipeflow::cpu::CpuFluid;
use pipeflow::scene::Scene;
use std::path::Path;

/// PCG iterations on S to a relative residual of 1e-8 with the exported preconditioner, for
/// `scene` (whose ε is 1.0e-2) at penalty `epsilon`.
fn schur_iterations(scene: &str, epsilon: &str) -> usize {
    let text = scene.replace("epsilon = 1.0e-2", &format!("epsilon = {epsilon}"));
    let problem = Scene::from_str(&text, Path::new("schur.toml")).unwrap().problem;
    let mut f = CpuFluid::new(problem).unwrap();
    step(&mut f, &mut StageTimes::default()).unwrap();
    f.cover_particles();
    let ops = f.step_operators(2).unwrap();
    let (nv, np) = (ops.n_velocity, ops.n_pressure);
    let sys = &ops.system;
    let mut k = DMatrix::<f64>::zeros(nv + np, nv + np);
    let mut e = 0;
    for i in 0..nv + np {
        for c in sys.row_ptr[i]..sys.row_ptr[i + 1] {
            k[(i, sys.col_idx[c as usize] as usize)] = ops.system_f64[e];
            e += 1;
        }
    }
    let a = k.view((0, 0), (nv, nv)).into_owned();
    let bt = k.view((0, nv), (nv, np)).into_owned();
    let b = k.view((nv, 0), (np, nv)).into_owned();
    let s = &b * a.lu().solve(&bt).expect("A is invertible");
    let lap = ops.pressure_laplacian.as_ref().expect("a transient step has the Laplacian part");
    let mut l = DMatrix::<f64>::zeros(np, np);
    for i in 0..np {
        for c in lap.row_ptr[i]..lap.row_ptr[i + 1] {
            l[(i, lap.col_idx[c as usize] as usize)] = lap.values[c as usize] as f64;
        }
    }
    let p = l.try_inverse().expect("the pressure Laplacian is invertible") + DMatrix::from_diagonal(&DVector::from_iterator(np, ops.pressure_mass_inverse.iter().map(|v| *v as f64)));
    let rhs = &s * DVector::from_iterator(np, (0..np).map(|i| ((i * 7919) % 101) as f64 / 50.0 - 1.0));
    let (mut r, mut x) = (rhs.clone(), DVector::<f64>::zeros(np));
    let mut z = &p * &r;
    let mut d = z.clone();
    let mut rz = r.dot(&z);
    for it in 1..=1000 {
        let sd = &s * &d;
        let alpha = rz / d.dot(&sd);
        x += alpha * &d;
        r -= alpha * &sd;
        if r.norm() < 1e-8 * rhs.norm() {
            return it;
        }
        z = &p * &r;
        let rz_new = r.dot(&z);
        d = &z + (rz_new / rz) * &d;
        rz = rz_new;
    }
    1000
}

/// Measured: 21 and 27 iterations, with B D⁻¹ Bᵀ as with the P1 Laplacian (the μ-scaled mass
/// term with a unit outlet diagonal took 234 and 241).
#[test]
fn schur_iterations_stay_flat_in_the_penalty() {
    let loose = schur_iterations(common::SETTLING_20, "1.0e-2");
    let stiff = schur_iterations(common::SETTLING_20, "1.0e-4");
    println!("PCG iterations on S to 1e-8: {loose} at eps 1e-2, {stiff} at eps 1e-4");
    // Flat: a hundredfold stiffer penalty costs at most a few more iterations.
    assert!(loose <= 35 && stiff <= 45 && stiff <= loose + 10, "Schur PCG took {loose} (eps 1e-2) and {stiff} (eps 1e-4) iterations");
}

/// The velocity penalty of the cut elements acts on their mean velocity only (the scene's
/// `cut_form = "mean"`), so the pressure Laplacian weights them by the Sherman–Morrison weight of
/// that rank-one term (export.rs). With the pointwise weight α + κφ they counted as stiff as
/// covered elements and the count grew with 1/ε. Measured: 12 and 13 at eps 1e-2 / 1e-6 with
/// B D⁻¹ Bᵀ (laplacian_layout.rs); the P1 Laplacian took 17 and 18, and with the pointwise
/// weight 21 and 38.
#[test]
fn schur_iterations_past_a_penalized_obstacle_stay_flat_in_the_penalty() {
    // The tests' channel past a penalized cylinder (0.6 m × 0.2 m, R = 0.05 m, 24×8 cells).
    let channel = format!("{}\n[penalty]\nepsilon = 1.0e-2\n", common::OBSTACLE);
    let loose = schur_iterations(&channel, "1.0e-2");
    let stiff = schur_iterations(&channel, "1.0e-6");
    println!("PCG iterations on S to 1e-8: {loose} at eps 1e-2, {stiff} at eps 1e-6");
    assert!(loose <= 16 && stiff <= 16 && stiff <= loose + 3, "Schur PCG took {loose} (eps 1e-2) and {stiff} (eps 1e-6) iterations");
}
