//! `penalty-convergence`: the first step of a disk settling from rest in a closed box, at
//! several ε. Two measures: the rigid-velocity error against the smallest-ε run, and the
//! rigidity residual (largest |D(u)| R/|V| in the elements wholly inside the disk, before
//! `correct`). Both fall as O(ε) below an onset ε that falls with h (about 1e-5 at h = R/3.6,
//! 1e-6 at h = R/7.2, below 1e-8 at h = R/14.4, measured); above it the observed order is
//! 0.3–0.7. Tapering the penalty of thinly covered cut elements to zero did not change that
//! (measured at covered-fraction thresholds 0.01 to 0.1), so it is not the slivers alone. The
//! discretization error is reported beside it, from the same reference on a mesh twice as fine.

use super::{fitted_rate, Quantity};
use crate::backend::Stages;
use crate::cpu::CpuFluid;
use crate::scene::Scene;
use anyhow::Result;
use std::path::Path;

const SCENE: &str = r#"
[mesh]
kind = "box"
length = 0.06
height = 0.06
nx = 36
ny = 36
[fluid]
density = 1000.0
viscosity = 1.0e-3
gravity = [0.0, -9.81]
[[particles]]
center = [0.03, 0.035]
radius = 0.006
density = 2000.0
[time]
mode = "transient"
dt = 0.002
steps = 1
"#;

/// Particle velocity, angular velocity and rigidity residual after the first step at penalty ε,
/// on the scene's mesh refined `refine` times.
fn settle(epsilon: f64, refine: usize) -> Result<([f64; 2], f64, f64)> {
    let text = SCENE.replace("nx = 36\nny = 36", &format!("nx = {n}\nny = {n}", n = 36 * refine));
    let mut p = Scene::from_str(&text, Path::new("penalty-convergence.toml"))?.problem;
    p.epsilon = epsilon;
    // Off the axis, so the disk also rotates.
    p.particles[0].x[0] = 0.027;
    let mut f = CpuFluid::new(p)?;
    // The step by stages: the residual is measured on the solve's field, before `correct`
    // resets the velocity inside the disk to a rigid motion.
    f.begin_step()?;
    f.advect()?;
    f.assemble()?;
    f.solve()?;
    let residual = f.rigidity_residual(0);
    f.rigid()?;
    f.contact()?;
    f.correct()?;
    f.move_bodies()?;
    let q = f.particles[0];
    Ok((q.v, q.omega, residual * q.radius / q.v[0].hypot(q.v[1])))
}

/// The scenes' default ε, whose penalty error is held against the discretization error.
const DEFAULT_EPSILON: f64 = 1e-4;
/// Below it the f64 solve's round-off (about 6e-6 relative in V at 1e-10) overtakes the penalty error.
const REFERENCE_EPSILON: f64 = 1e-9;

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let eps: [f64; 6] = [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7];
    let (v_ref, _, _) = settle(REFERENCE_EPSILON, 1)?;
    let scale = v_ref[0].hypot(v_ref[1]);
    let (mut errors, mut residuals) = (Vec::new(), Vec::new());
    notes.push(format!("36x36 cells (h = R/3.6), dt = 0.002 s; reference eps {REFERENCE_EPSILON:.0e}: V = ({:.6e}, {:.6e}) m/s", v_ref[0], v_ref[1]));
    notes.push("eps     |V−V_ref|/|V_ref|  order   max|D(u)|R/|V| inside  order".into());
    let local_order = |y: &[f64], k: usize| (y[k - 1] / y[k]).ln() / (eps[k - 1] / eps[k]).ln();
    for (k, &e) in eps.iter().enumerate() {
        let (v, _, residual) = settle(e, 1)?;
        errors.push((v[0] - v_ref[0]).hypot(v[1] - v_ref[1]) / scale);
        residuals.push(residual);
        let order = |y: &[f64]| if k == 0 { "-".to_string() } else { format!("{:.2}", local_order(y, k)) };
        notes.push(format!("{e:.0e}  {:.3e}          {:5}   {residual:.3e}              {}", errors[k], order(&errors), order(&residuals)));
    }
    // The asymptotic range: from the largest ε after which every local order is ≥ 0.9.
    let onset = (1..eps.len()).rev().take_while(|&k| local_order(&errors, k) >= 0.9).last().map_or(eps.len() - 1, |k| k - 1);
    let tail = eps.len() - 3;
    q.push(Quantity::at_least("fitted order, three smallest eps: velocity error", fitted_rate(&eps[tail..], &errors[tail..]), 0.9));
    q.push(Quantity::at_least("fitted order, three smallest eps: rigidity residual", fitted_rate(&eps[tail..], &residuals[tail..]), 0.9));
    q.push(Quantity::info("largest eps of the O(eps) range (local orders >= 0.9 below it)", eps[onset]));
    q.push(Quantity::info("fitted order over all eps: velocity error", fitted_rate(&eps, &errors)));
    q.push(Quantity { name: "velocity error falls with eps".into(), value: errors[errors.len() - 1], reference: errors[0], rel_error: f64::NAN, tolerance: f64::NAN, passed: errors.windows(2).all(|w| w[1] < w[0]) });
    // The discretization error beside it: the same reference on twice as fine a mesh.
    let (v_fine, _, _) = settle(REFERENCE_EPSILON, 2)?;
    let discretization = (v_fine[0] - v_ref[0]).hypot(v_fine[1] - v_ref[1]) / v_fine[0].hypot(v_fine[1]);
    let at_default = errors[eps.iter().position(|&e| e == DEFAULT_EPSILON).expect("default eps in the sweep")];
    notes.push(format!("discretization error |V(h) − V(h/2)|/|V(h/2)| at eps {REFERENCE_EPSILON:.0e}: {discretization:.3e}; penalty error at the default eps {DEFAULT_EPSILON:.0e}: {at_default:.3e}"));
    notes.push("Above the O(eps) range the observed order is 0.3-0.7; on this mesh the whole sweep's penalty error lies below the discretization error.".into());
    q.push(Quantity::info("discretization error (h against h/2)", discretization));
    q.push(Quantity::within("penalty error at the default eps over the discretization error", at_default / discretization, 0.0, 1.0));
    Ok(())
}
