//! `penalty-convergence`: the first step of a disk settling from rest in a closed box, at
//! several ε. Two measures: the rigid-velocity error against the smallest-ε run, and the
//! rigidity residual (largest |D(u)| R/|V| in the elements wholly inside the disk, before
//! `correct`). Both fall as O(ε) once ε is below the covered fractions of the cut elements;
//! above that, cut elements stiffen one by one as ε falls and the observed order is lower.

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

/// Particle velocity, angular velocity and rigidity residual after the first step at penalty ε.
fn settle(epsilon: f64) -> Result<([f64; 2], f64, f64)> {
    let mut p = Scene::from_str(SCENE, Path::new("penalty-convergence.toml"))?.problem;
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

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let eps = [1e-2, 1e-3, 1e-4, 1e-5, 1e-6];
    let (v_ref, _, _) = settle(1e-9)?;
    let scale = v_ref[0].hypot(v_ref[1]);
    let (mut errors, mut residuals) = (Vec::new(), Vec::new());
    notes.push(format!("reference eps 1e-9: V = ({:.6e}, {:.6e}) m/s", v_ref[0], v_ref[1]));
    notes.push("eps     |V−V_ref|/|V_ref|  order   max|D(u)|R/|V| inside  order".into());
    for (k, &e) in eps.iter().enumerate() {
        let (v, _, residual) = settle(e)?;
        let err = (v[0] - v_ref[0]).hypot(v[1] - v_ref[1]) / scale;
        errors.push(err);
        residuals.push(residual);
        let order = |y: &[f64]| if k == 0 { "-".to_string() } else { format!("{:.2}", (y[k - 1] / y[k]).ln() / (eps[k - 1] / eps[k]).ln()) };
        notes.push(format!("{e:.0e}  {err:.3e}          {:5}   {residual:.3e}              {}", order(&errors), order(&residuals)));
    }
    let last = |y: &[f64]| (y[y.len() - 2] / y[y.len() - 1]).ln() / (eps[eps.len() - 2] / eps[eps.len() - 1]).ln();
    q.push(Quantity::at_least("order, smallest eps: velocity error", last(&errors), 0.9));
    q.push(Quantity::at_least("order, smallest eps: rigidity residual", last(&residuals), 0.9));
    q.push(Quantity::info("fitted order over all eps: velocity error", fitted_rate(&eps, &errors)));
    q.push(Quantity { name: "velocity error falls with eps".into(), value: errors[errors.len() - 1], reference: errors[0], rel_error: f64::NAN, tolerance: f64::NAN, passed: errors.windows(2).all(|w| w[1] < w[0]) });
    Ok(())
}
