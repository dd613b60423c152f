//! `penalty-convergence`: the first step of a disk settling from rest in a closed box, at
//! several ε. Two measures: the rigid-velocity error against the smallest-ε run, and the
//! rigidity residual (largest |D(u)| R/|V| in the elements wholly inside the disk, before
//! `correct`). Two cut quadratures:
//! - `cut_levels = 0` (each cut element's indicator is its covered fraction, constant over the
//!   element): at ε = 1 and 0.1 the velocity error (8.3e-2, 3.9e-2) is of the discretization
//!   error's size (8.9e-2); from ε = 1e-2 both fall as O(ε) until the f64 solve's round-off
//!   (local orders 0.95–1.00, measured).
//! - the scenes' 3 levels (the indicator resolved on sub-triangles): O(ε) only below an onset ε
//!   that falls with h (about 1e-5 at h = R/3.6, 1e-6 at h = R/7.2, below 1e-8 at h = R/14.4),
//!   order 0.2–0.7 above it. Finer levels lower it (0.30 at 6 levels, 0.34 at 3, 0.44 at 2, 0.73
//!   at 1 from ε = 1e-2 to 1e-3; our reading, not proven: the sharper the indicator inside a
//!   cut element, the softer the modes the penalty must stiffen there). Their discretization
//!   error is 1.5× smaller (5.9e-2 against 8.9e-2 here), so the scenes keep them; their penalty
//!   error stays below the discretization error over the whole sweep.
//!
//! The discretization error is reported beside each, from the same reference on a mesh twice as
//! fine.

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
/// on the scene's mesh refined `refine` times, with `levels` levels of cut quadrature.
fn settle(epsilon: f64, refine: usize, levels: usize) -> Result<([f64; 2], f64, f64)> {
    let text = SCENE.replace("nx = 36\nny = 36", &format!("nx = {n}\nny = {n}", n = 36 * refine));
    let mut p = Scene::from_str(&text, Path::new("penalty-convergence.toml"))?.problem;
    p.epsilon = epsilon;
    p.cut_levels = levels;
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

const EPS: [f64; 8] = [1.0, 1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7];

/// The scenes' cut quadrature levels (scene schema default).
const SCENE_LEVELS: usize = 3;

/// Errors and rigidity residuals over EPS at `levels`, their table in `notes`, and the
/// discretization error (h against h/2 at the reference ε).
struct Sweep {
    errors: Vec<f64>,
    residuals: Vec<f64>,
    discretization: f64,
}

fn local_order(y: &[f64], k: usize) -> f64 {
    (y[k - 1] / y[k]).ln() / (EPS[k - 1] / EPS[k]).ln()
}

fn sweep(levels: usize, notes: &mut Vec<String>) -> Result<Sweep> {
    let (v_ref, _, _) = settle(REFERENCE_EPSILON, 1, levels)?;
    let scale = v_ref[0].hypot(v_ref[1]);
    let (mut errors, mut residuals) = (Vec::new(), Vec::new());
    notes.push(format!("cut_levels = {levels}: 36x36 cells (h = R/3.6), dt = 0.002 s; reference eps {REFERENCE_EPSILON:.0e}: V = ({:.6e}, {:.6e}) m/s", v_ref[0], v_ref[1]));
    notes.push("eps     |V−V_ref|/|V_ref|  order   max|D(u)|R/|V| inside  order".into());
    for (k, &e) in EPS.iter().enumerate() {
        let (v, _, residual) = settle(e, 1, levels)?;
        errors.push((v[0] - v_ref[0]).hypot(v[1] - v_ref[1]) / scale);
        residuals.push(residual);
        let order = |y: &[f64]| if k == 0 { "-".to_string() } else { format!("{:.2}", local_order(y, k)) };
        notes.push(format!("{e:.0e}  {:.3e}          {:5}   {residual:.3e}              {}", errors[k], order(&errors), order(&residuals)));
    }
    let (v_fine, _, _) = settle(REFERENCE_EPSILON, 2, levels)?;
    let discretization = (v_fine[0] - v_ref[0]).hypot(v_fine[1] - v_ref[1]) / v_fine[0].hypot(v_fine[1]);
    notes.push(format!("discretization error |V(h) − V(h/2)|/|V(h/2)| at eps {REFERENCE_EPSILON:.0e}: {discretization:.3e}"));
    Ok(Sweep { errors, residuals, discretization })
}

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    // The element-constant indicator: at eps 1 and 0.1 the penalty error is of the
    // discretization error's size; O(eps) from 1e-2 down to 1e-6 (at 1e-7 the error, 3e-7,
    // meets the solve's round-off).
    let flat = sweep(0, notes)?;
    let (from, to) = (2, EPS.len() - 1);
    q.push(Quantity::at_least("cut_levels 0: fitted order, eps 1e-2 to 1e-6: velocity error", fitted_rate(&EPS[from..to], &flat.errors[from..to]), 0.9));
    q.push(Quantity::at_least("cut_levels 0: fitted order, eps 1e-2 to 1e-6: rigidity residual", fitted_rate(&EPS[from..to], &flat.residuals[from..to]), 0.9));
    q.push(Quantity::info("cut_levels 0: discretization error (h against h/2)", flat.discretization));
    // The scenes' quadrature: O(eps) below the onset only.
    let shipped = sweep(SCENE_LEVELS, notes)?;
    let (errors, residuals) = (&shipped.errors, &shipped.residuals);
    // The asymptotic range: from the largest ε after which every local order is ≥ 0.9.
    let onset = (1..EPS.len()).rev().take_while(|&k| local_order(errors, k) >= 0.9).last().map_or(EPS.len() - 1, |k| k - 1);
    let tail = EPS.len() - 3;
    q.push(Quantity::at_least("fitted order, three smallest eps: velocity error", fitted_rate(&EPS[tail..], &errors[tail..]), 0.9));
    q.push(Quantity::at_least("fitted order, three smallest eps: rigidity residual", fitted_rate(&EPS[tail..], &residuals[tail..]), 0.9));
    q.push(Quantity::info("largest eps of the O(eps) range (local orders >= 0.9 below it)", EPS[onset]));
    q.push(Quantity::info("fitted order over all eps: velocity error", fitted_rate(&EPS, errors)));
    q.push(Quantity {
        name: "velocity error falls with eps".into(),
        value: errors[errors.len() - 1],
        reference: errors[0],
        rel_error: f64::NAN,
        tolerance: f64::NAN,
        passed: errors.windows(2).all(|w| w[1] < w[0]),
    });
    let at_default = errors[EPS.iter().position(|&e| e == DEFAULT_EPSILON).expect("default eps in the sweep")];
    notes.push(format!("penalty error at the default eps {DEFAULT_EPSILON:.0e}: {at_default:.3e}. Above the O(eps) range the observed order is 0.2-0.7; the whole sweep's penalty error lies below the discretization error."));
    q.push(Quantity::info("discretization error (h against h/2)", shipped.discretization));
    q.push(Quantity::within("penalty error at the default eps over the discretization error", at_default / shipped.discretization, 0.0, 1.0));
    Ok(())
}
