//! The Schäfer–Turek DFG benchmarks (REFERENCES.md): 2D-1 body-fitted and penalized, 2D-2.

use super::{cases_dir, Quantity};
use crate::cpu::CpuFluid;
use crate::problem::Problem;
use crate::scene::Scene;
use anyhow::Result;
use std::time::Instant;

pub const CD: f64 = 5.57953523384;
pub const CL: f64 = 0.010618948146;
pub const DP: f64 = 0.11752016697;

fn scene_problem(file: &str) -> Result<Problem> {
    Ok(Scene::load(&cases_dir().join(file))?.problem)
}

/// Steady solve; returns (c_D, c_L, Δp, DOFs, seconds, Newton iterations).
pub fn steady(problem: Problem) -> Result<(f64, f64, f64, usize, f64, usize)> {
    let t0 = Instant::now();
    let mut f = CpuFluid::new(problem)?;
    let r = f.solve_steady_newton(1e-10, 30)?;
    let c = f.force_coefficients()[0];
    Ok((c[0], c[1], f.pressure_drop().unwrap(), f.n_dofs(), t0.elapsed().as_secs_f64(), r.iterations))
}

pub fn steady_body_fitted(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let (cd, cl, dp, dofs, secs, its) = steady(scene_problem("dfg-2d1.toml")?)?;
    notes.push(format!("dfg-L3: {dofs} DOFs, {its} Newton iterations, {secs:.1} s"));
    q.push(Quantity::relative("c_D", cd, CD, 5e-4));
    q.push(Quantity::relative("c_L", cl, CL, 5e-3));
    q.push(Quantity::relative("dp", dp, DP, 1e-3));
    q.push(Quantity::info("DOFs", dofs as f64));
    Ok(())
}

/// The penalized cylinder on meshes of the plain rectangle: three levels of the band around the
/// obstacle's boundary × three ε, the pointwise cut penalty beside the mean form, and the
/// annulus (volume-integral) force beside the penalty force.
pub fn steady_penalized(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    use crate::problem::CutPenalty;
    let scene = Scene::load(&cases_dir().join("dfg-2d1-penalized.toml"))?;
    let eps_scene = scene.problem.epsilon;
    let band = [0.002, 0.001, 0.0005];
    let mut scene_errors = Vec::new();
    let mut finest = None;
    notes.push("level  band h   DOFs     eps      c_D          err(c_D)   c_L          err(c_L)   s".into());
    for (k, h) in band.iter().enumerate() {
        let mesh = scene.with_mesh_file(&format!("meshes/dfg-box-L{}.msh", k + 1))?.problem.mesh;
        for eps in [1e-2, 1e-4, 1e-8] {
            let mut p = scene.problem.clone();
            p.mesh = mesh.clone();
            p.epsilon = eps;
            let (cd, cl, _, dofs, secs, _) = steady(p)?;
            notes.push(format!("L{}     {h:.4}  {dofs:7}  {eps:.0e}  {cd:.8}  {:+.2e}  {cl:.8}  {:+.2e}  {secs:.0}", k + 1, cd / CD - 1.0, cl / CL - 1.0));
            if eps == eps_scene {
                scene_errors.push((cd / CD - 1.0).abs());
                if k == band.len() - 1 {
                    finest = Some((cd, cl, dofs, mesh.clone()));
                }
            }
        }
    }
    let (cd, cl, dofs, mesh) = finest.ok_or_else(|| anyhow::anyhow!("the scene's epsilon {eps_scene:e} is not one of the swept 1e-2, 1e-4, 1e-8"))?;
    q.push(Quantity::relative("c_D (finest, scene eps)", cd, CD, 1e-2));
    q.push(Quantity::relative("c_L (finest, scene eps)", cl, CL, 1e-1));
    q.push(Quantity::info("DOFs (finest)", dofs as f64));
    q.push(Quantity::at_least("rate of c_D error in band h", super::fitted_rate(&band, &scene_errors), 0.5));

    // What each ingredient buys, on the finest mesh at the scene's ε.
    let mut p = scene.problem.clone();
    p.mesh = mesh;
    p.cut_penalty = CutPenalty::Pointwise;
    let (pcd, pcl, ..) = steady(p.clone())?;
    notes.push(format!("pointwise cut penalty instead of the mean form: c_D {:+.2e}, c_L {:+.2e}", pcd / CD - 1.0, pcl / CL - 1.0));
    p.cut_penalty = CutPenalty::Mean;
    let mut f = CpuFluid::new(p)?;
    f.solve_steady_newton(1e-10, 30)?;
    let scale = 2.0 / (f.problem.density * 0.04 * 0.1);
    let fa = f.annulus_force(0, 0.055, 0.08);
    notes.push(format!("annulus force (r 0.055..0.08) instead of the penalty force: c_D {:+.2e}, c_L {:+.2e}", scale * fa[0] / CD - 1.0, scale * fa[1] / CL - 1.0));
    Ok(())
}

/// Peak values and frequency of a periodic signal over its last `window` seconds.
pub struct Periodic {
    pub cd_max: f64,
    pub cl_max: f64,
    pub period: f64,
    pub periods: usize,
    /// Spread of the last periods' c_L maxima, relative: how stationary the signal is.
    pub cl_max_spread: f64,
}

pub fn analyse_periodic(t: &[f64], cd: &[f64], cl: &[f64], window: f64) -> Option<Periodic> {
    let t_end = *t.last()?;
    let start = t.iter().position(|&s| s >= t_end - window)?;
    // Upward zero crossings of c_L − mean, linearly interpolated.
    let mean = cl[start..].iter().sum::<f64>() / (cl.len() - start) as f64;
    let mut crossings = Vec::new();
    for k in start + 1..t.len() {
        let (a, b) = (cl[k - 1] - mean, cl[k] - mean);
        if a < 0.0 && b >= 0.0 {
            crossings.push(t[k - 1] + (t[k] - t[k - 1]) * (-a) / (b - a));
        }
    }
    if crossings.len() < 3 {
        return None;
    }
    let periods = crossings.len() - 1;
    let period = (crossings[periods] - crossings[0]) / periods as f64;
    // Peak of a sampled signal: the parabola through the largest sample and its neighbours.
    let peak = |y: &[f64], lo: usize, hi: usize| -> f64 {
        let k = (lo..hi).max_by(|&i, &j| y[i].total_cmp(&y[j])).unwrap();
        if k == 0 || k + 1 >= y.len() {
            return y[k];
        }
        let (a, b, c) = (y[k - 1], y[k], y[k + 1]);
        let den = a - 2.0 * b + c;
        if den.abs() < 1e-300 {
            b
        } else {
            b - 0.25 * (a - c) * (a - c) / den
        }
    };
    let first = t.iter().position(|&s| s >= crossings[0]).unwrap();
    let cl_maxima: Vec<f64> = crossings
        .windows(2)
        .map(|w| {
            let (lo, hi) = (t.iter().position(|&s| s >= w[0]).unwrap(), t.iter().position(|&s| s >= w[1]).unwrap());
            peak(cl, lo, hi)
        })
        .collect();
    let cl_max = cl_maxima.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let cl_min_of_max = cl_maxima.iter().cloned().fold(f64::INFINITY, f64::min);
    Some(Periodic { cd_max: peak(cd, first, t.len()), cl_max, period, periods, cl_max_spread: (cl_max - cl_min_of_max) / cl_max })
}

pub fn periodic_body_fitted(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    use crate::backend::{step, StageTimes};
    use crate::problem::TimeMode;
    let scene = Scene::load(&cases_dir().join("dfg-2d2.toml"))?;
    let TimeMode::Transient { steps } = scene.problem.mode else { anyhow::bail!("dfg-2d2.toml must be transient") };
    let (dt, origin) = (scene.problem.dt, scene.file.mesh.file.clone().unwrap_or_default());
    let t0 = Instant::now();
    let mut f = CpuFluid::new(scene.problem)?;
    let mut times = StageTimes::default();
    let (mut t, mut cd, mut cl) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..steps {
        step(&mut f, &mut times)?;
        let c = f.force_coefficients()[0];
        t.push(f.t);
        cd.push(c[0]);
        cl.push(c[1]);
    }
    let secs = t0.elapsed().as_secs_f64();
    let p = analyse_periodic(&t, &cd, &cl, 1.5).ok_or_else(|| anyhow::anyhow!("no periodic shedding in the last 1.5 s of dfg-2d2"))?;
    let st = 0.1 / p.period;
    notes.push(format!(
        "{}: {} DOFs, dt = {dt}, {steps} BDF2 steps in {secs:.0} s ({:.3} s/step; {} factorizations), {} periods analysed, c_L maxima spread {:.1e}",
        origin.display(),
        f.n_dofs(),
        secs / steps as f64,
        f.factorizations(),
        p.periods,
        p.cl_max_spread
    ));
    let stages: Vec<String> = times.0.iter().map(|(k, v)| format!("{k} {:.1} s", v)).collect();
    notes.push(format!("stages: {}", stages.join(", ")));
    notes.push(format!("against FeatFlow's fine-grid values: c_D,max {:+.2e}, c_L,max {:+.2e}, period {:+.2e}", p.cd_max / 3.22739 - 1.0, p.cl_max / 0.98658 - 1.0, p.period / 0.33130 - 1.0));
    q.push(Quantity::within("St", st, 0.295, 0.305));
    q.push(Quantity::within("c_D,max", p.cd_max, 3.22, 3.24));
    q.push(Quantity::within("c_L,max", p.cl_max, 0.99, 1.01));
    Ok(())
}
