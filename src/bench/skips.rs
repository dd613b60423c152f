//! `pipeflow bench skips`: what each shortcut a scene takes saves, as the time ratio without and
//! with it, on the CPU reference.

use crate::backend::{step, StageTimes};
use crate::cpu::CpuFluid;
use crate::particles::contact::{constraints, project, Method};
use crate::scene::Scene;
use anyhow::Result;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

#[derive(Debug, Serialize)]
pub struct Skip {
    pub name: String,
    pub with_s: f64,
    pub without_s: f64,
    /// without / with
    pub ratio: f64,
    pub how: String,
}

fn channel(nx: usize, ny: usize, extra: &str) -> Result<Scene> {
    let text = format!("[mesh]\nkind = \"channel\"\nlength = 1.4\nheight = 0.24\nnx = {nx}\nny = {ny}\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.04\n{extra}[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 6\n");
    Ok(Scene::from_str(&text, Path::new("bench-skips.toml"))?)
}

/// Seconds per step over steps 2..=n (the first builds what later steps reuse).
fn per_step(f: &mut CpuFluid, n: usize) -> Result<f64> {
    step(f, &mut StageTimes::default())?;
    let t0 = Instant::now();
    for _ in 1..n {
        step(f, &mut StageTimes::default())?;
    }
    Ok(t0.elapsed().as_secs_f64() / (n - 1) as f64)
}

fn skip(name: &str, with_s: f64, without_s: f64, how: &str) -> Skip {
    Skip { name: name.into(), with_s, without_s, ratio: without_s / with_s, how: how.into() }
}

pub fn bench_skips(small: bool) -> Result<Vec<Skip>> {
    let (nx, ny) = if small { (70, 12) } else { (280, 48) };
    let obstacle = "[[obstacles]]\ncenter = [0.3, 0.12]\nradius = 0.05\n";
    let steps = if small { 3 } else { 6 };
    let mut out = Vec::new();

    let mut f = CpuFluid::new(channel(nx, ny, obstacle)?.problem)?;
    let reuse = per_step(&mut f, steps)?;
    let mut g = CpuFluid::new(channel(nx, ny, obstacle)?.problem)?;
    g.always_refactorize = true;
    let refactor = per_step(&mut g, steps)?;
    out.push(skip("reused factorization (no moving bodies)", reuse, refactor, "seconds per step of a fixed-obstacle channel, numeric factorization reused vs redone every step"));

    let mut s = CpuFluid::new(channel(nx, ny, obstacle)?.problem)?;
    s.problem.inertia = false;
    let mut times = StageTimes::default();
    step(&mut s, &mut times)?;
    let mut times = StageTimes::default();
    step(&mut s, &mut times)?;
    let stokes_step: f64 = times.0.values().sum();
    let mut with_advection = StageTimes::default();
    step(&mut f, &mut with_advection)?;
    let advect = with_advection.0.get("advect").copied().unwrap_or(0.0);
    out.push(skip("no advection for Stokes scenes", stokes_step, stokes_step + advect, "a Stokes step, and the same step plus the characteristics stage the Navier-Stokes scene spends"));

    let particles = format!("[[particle_sets]]\ncount = {}\nradius = 0.015\ndensity = 2250.0\nregion = [0.0, 0.0, 1.4, 0.24]\nseed = 2024\nmin_gap = 0.006\n", if small { 10 } else { 100 });
    let mut p = CpuFluid::new(channel(nx, ny, &particles)?.problem)?;
    for _ in 0..3 {
        step(&mut p, &mut StageTimes::default())?;
    }
    let partial = p.partial_assembly_seconds / p.partial_assemblies.max(1) as f64;
    out.push(skip("partial re-assembly (elements particles cover now or covered)", partial, p.full_assembly_seconds, "matrix re-assembly per step: the covered elements only vs every element"));

    // Contacts: the projection runs only on pairs within the margin; without that cut it would
    // run over every neighbour pair within 2R.
    let r_min = p.particles.iter().map(|q| q.radius).fold(f64::INFINITY, f64::min);
    let margin = 2.0 * p.problem.dt * p.particles.iter().map(|q| q.v[0].hypot(q.v[1])).fold(0.0, f64::max) + p.problem.contact.safety * r_min;
    let masses: Vec<f64> = p.particles.iter().map(|q| q.mass()).collect();
    let timed = |m: f64| {
        let t0 = Instant::now();
        for _ in 0..20 {
            let cs = constraints(&p.particles, &[], &[], m);
            let mut v: Vec<[f64; 2]> = p.particles.iter().map(|q| q.v).collect();
            let mut l = vec![0.0; cs.len()];
            project(&cs, &masses, p.problem.dt, &mut v, &mut l, 1e-6 * r_min, 20_000, Method::Nesterov);
        }
        t0.elapsed().as_secs_f64() / 20.0
    };
    out.push(skip(
        "no contact projection when no pair is within the margin",
        timed(margin),
        timed(2.0 * r_min),
        "broad phase + projection per step with the step's margin vs with every pair within 2R a candidate (particle–particle pairs)",
    ));

    // Quadrature: cut elements carry 7·4^levels points; plain elements 7. The full assembly's
    // time scales with the points, so "cut quadrature everywhere" is estimated from it.
    let nt = f.space.mesh.triangles.len();
    let points = f.cover.total_points() as f64;
    let all_cut = (nt * 7 * 4usize.pow(f.problem.cut_levels as u32)) as f64;
    let t0 = Instant::now();
    f.assemble_everything();
    let assembly = t0.elapsed().as_secs_f64();
    out.push(skip(
        "plain quadrature on uncut elements",
        assembly,
        assembly * all_cut / points,
        "one full assembly, and the same scaled by the quadrature points it would have with sub-triangle quadrature on every element (an estimate)",
    ));
    Ok(out)
}
