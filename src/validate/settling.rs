//! `settling`: the confined settling of a disk (cases/settling.toml, REFERENCES.md, r = 1.5):
//! the terminal Reynolds number and drag coefficient C_D = u_ref²/u_t², u_ref² = π d (r − 1) g/2,
//! with u_t the mean settling velocity over the last third of the run.

use super::{cases_dir, Quantity};
use crate::backend::{step, StageTimes};
use crate::gpu::{AdapterChoice, Gpu};
use crate::problem::{Problem, TimeMode};
use crate::run::engine::Engine;
use crate::scene::Scene;
use anyhow::{Context, Result};
use std::time::Instant;

/// REFERENCES.md, r = 1.5.
pub const RE: f64 = 259.5;
pub const CD: f64 = 1.785;

pub struct Settled {
    pub re: f64,
    pub cd: f64,
    pub u_t: f64,
    /// (max − min) / mean of the settling velocity over the last third.
    pub spread: f64,
    pub dofs: usize,
    pub steps: usize,
    pub seconds: f64,
    pub final_x: f64,
}

impl Settled {
    /// The larger relative error of Re and C_D.
    pub fn error(&self) -> f64 {
        crate::compare::nan_max((self.re / RE - 1.0).abs(), (self.cd / CD - 1.0).abs())
    }
}

/// Runs a settling problem to its end on the CPU reference.
pub fn settle(problem: Problem) -> Result<Settled> {
    settle_on(problem, false)
}

/// Runs a settling problem to its end on the CPU reference or, with `gpu`, on the GPU step (the
/// disk's velocity read back every step).
pub fn settle_on(problem: Problem, gpu: bool) -> Result<Settled> {
    let TimeMode::Transient { steps } = problem.mode else { anyhow::bail!("the settling case must be transient") };
    let (nu, g, d) = (problem.viscosity / problem.density, -problem.gravity[1], 2.0 * problem.particles[0].radius);
    let r = problem.particles[0].density / problem.density;
    let t0 = Instant::now();
    let mut f = Engine::new(problem, gpu.then(|| Gpu::open(AdapterChoice::Any)).transpose()?)?;
    let mut times = StageTimes::default();
    let mut vy = Vec::with_capacity(steps);
    for _ in 0..steps {
        step(f.stages(), &mut times)?;
        f.sync()?;
        vy.push(-f.host().particles[0].v[1]);
    }
    let f = f.host();
    let tail = &vy[2 * steps / 3..];
    let u_t = tail.iter().sum::<f64>() / tail.len() as f64;
    let spread = (tail.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - tail.iter().cloned().fold(f64::INFINITY, f64::min)) / u_t;
    let cd = std::f64::consts::PI * d * (r - 1.0) * g / 2.0 / (u_t * u_t);
    Ok(Settled { re: u_t * d / nu, cd, u_t, spread, dofs: f.n_dofs(), steps, seconds: t0.elapsed().as_secs_f64(), final_x: f.particles[0].x[0] })
}

/// cases/settling.toml at h = d/`cells`, penalty ε and step Δt (its 4 × 30 box, its t_end
/// unless `t_end` is given).
pub fn settling_problem(cells: usize, epsilon: f64, dt: f64, t_end: Option<f64>) -> Result<Problem> {
    let path = cases_dir().join("settling.toml");
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut t: toml::Table = text.parse().with_context(|| format!("{}: not TOML", path.display()))?;
    let table = |t: &toml::Table, k: &str| -> Result<toml::Table> { t.get(k).and_then(|v| v.as_table()).cloned().with_context(|| format!("settling.toml has no [{k}]")) };
    let d = 2.0 * t.get("particles").and_then(|p| p.as_array()?.first()?.get("radius")?.as_float()).context("settling.toml has no [[particles]] radius")?;
    let mut mesh = table(&t, "mesh")?;
    let (w, h) = (mesh["length"].as_float().unwrap_or(4.0), mesh["height"].as_float().unwrap_or(30.0));
    mesh.insert("nx".into(), toml::Value::Integer((w / d * cells as f64).round() as i64));
    mesh.insert("ny".into(), toml::Value::Integer((h / d * cells as f64).round() as i64));
    t.insert("mesh".into(), toml::Value::Table(mesh));
    let mut penalty = table(&t, "penalty")?;
    penalty.insert("epsilon".into(), toml::Value::Float(epsilon));
    t.insert("penalty".into(), toml::Value::Table(penalty));
    let mut time = table(&t, "time")?;
    time.insert("dt".into(), toml::Value::Float(dt));
    if let Some(end) = t_end {
        time.insert("t_end".into(), toml::Value::Float(end));
    }
    t.insert("time".into(), toml::Value::Table(time));
    Ok(Scene::from_str(&toml::to_string(&t)?, &path)?.problem)
}

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let scene = Scene::load(&cases_dir().join("settling.toml"))?;
    let d = 2.0 * scene.problem.particles[0].radius;
    let (dt, eps, h) = (scene.problem.dt, scene.problem.epsilon, scene.problem.mesh.max_element_size());
    let s = settle(scene.problem)?;
    notes.push(format!(
        "mesh h = d/{:.0}, eps {eps:.0e}, dt {dt}, {} DOFs, {} steps in {:.0} s; u_t = {:.4} (spread over the last third {:.1e}), final x = {:.3}",
        d / h,
        s.dofs,
        s.steps,
        s.seconds,
        s.u_t,
        s.spread,
        s.final_x
    ));
    q.push(Quantity::relative("terminal Re", s.re, RE, 0.05));
    q.push(Quantity::relative("C_D", s.cd, CD, 0.05));
    Ok(())
}
