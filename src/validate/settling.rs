//! `settling`: the confined settling of a disk (cases/settling.toml, REFERENCES.md, r = 1.5):
//! the terminal Reynolds number and drag coefficient C_D = u_ref²/u_t², u_ref² = π d (r − 1) g/2,
//! with u_t the mean settling velocity over the last third of the run.

use super::{cases_dir, Quantity};
use crate::backend::{step, StageTimes};
use crate::cpu::CpuFluid;
use crate::problem::TimeMode;
use crate::scene::Scene;
use anyhow::Result;
use std::time::Instant;

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let scene = Scene::load(&cases_dir().join("settling.toml"))?;
    let TimeMode::Transient { steps } = scene.problem.mode else { anyhow::bail!("settling.toml must be transient") };
    let (nu, g, d) = (scene.problem.viscosity / scene.problem.density, -scene.problem.gravity[1], 2.0 * scene.problem.particles[0].radius);
    let r = scene.problem.particles[0].density / scene.problem.density;
    let (dt, eps, h) = (scene.problem.dt, scene.problem.epsilon, scene.problem.mesh.max_element_size());
    let t0 = Instant::now();
    let mut f = CpuFluid::new(scene.problem)?;
    let mut times = StageTimes::default();
    let mut vy = Vec::with_capacity(steps);
    for _ in 0..steps {
        step(&mut f, &mut times)?;
        vy.push(-f.particles[0].v[1]);
    }
    let secs = t0.elapsed().as_secs_f64();
    let tail = &vy[2 * steps / 3..];
    let u_t = tail.iter().sum::<f64>() / tail.len() as f64;
    let spread = (tail.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - tail.iter().cloned().fold(f64::INFINITY, f64::min)) / u_t;
    let re = u_t * d / nu;
    let cd = std::f64::consts::PI * d * (r - 1.0) * g / 2.0 / (u_t * u_t);
    notes.push(format!("mesh h = d/{:.0}, eps {eps:.0e}, dt {dt}, {} DOFs, {steps} steps in {secs:.0} s; u_t = {u_t:.4} (spread over the last third {spread:.1e}), final x = {:.3}", d / h, f.n_dofs(), f.particles[0].x[0]));
    q.push(Quantity::relative("terminal Re", re, 259.5, 0.05));
    q.push(Quantity::relative("C_D", cd, 1.785, 0.05));
    Ok(())
}
