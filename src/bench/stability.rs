//! `pipeflow bench stability`: the stress suite. Disks settling in a closed water box, one
//! setting varied at a time from a baseline: ε, density ratio, viscosity (particle Reynolds
//! number), Δt (CFL), area fraction, disks touching each other and the walls at the start, and
//! heavy three-disk stacks resting on the floor (density ratio 10 to 1000, Δt up to CFL 1 of
//! the free-fall speed), which must stay at rest without driving flow. Each
//! run reports whether it completed or stopped with a clear error, the largest overlap, whether
//! the kinetic energy stayed bounded, solver figures, and the rigidity residual. With `--gpu`
//! each setting also runs on the GPU step (f32 with f64 refinement), whose stable region differs
//! where f32 cannot resolve the penalized operator.

use crate::gpu::{AdapterChoice, Gpu};
use crate::run::engine::Engine;
use crate::scene::Scene;
use crate::validate::sediment::smallest_gap_over_r;
use anyhow::Result;
use serde::Serialize;
use std::path::Path;

const R: f64 = 0.015;

#[derive(Clone, Debug)]
struct Setting {
    label: String,
    epsilon: f64,
    density: f64,
    viscosity: f64,
    dt: f64,
    fraction: f64,
    touching: bool,
    /// Three touching disks, two on the floor and one on them, instead of the lattice.
    stack: bool,
    /// `contact.coupling = "implicit"` (the CPU reference only: no GPU run).
    implicit: bool,
}

#[derive(Debug, Serialize)]
pub struct StabilityRow {
    pub setting: String,
    /// "cpu", or "gpu" with the adapter's name.
    pub backend: String,
    pub particles: usize,
    pub steps_done: usize,
    pub completed: bool,
    pub error: Option<String>,
    pub max_overlap_over_r: f64,
    pub max_kinetic_energy_over_ref: f64,
    /// Largest excess of the energy budget (kinetic energy and dissipation over the start and
    /// gravity's work, `run::budget`) relative to what was put in: at most 0.25 where bounded.
    pub max_budget_excess: f64,
    pub energy_bounded: bool,
    pub max_relative_residual: f64,
    pub max_contact_iterations: usize,
    /// max |D(u)| inside the particles over max |D(u)| in the fluid, of the solved field
    /// (before `correct`), largest over the steps.
    pub rigidity_residual: f64,
    pub max_cfl: f64,
    pub max_particle_reynolds: f64,
    pub stable: bool,
    pub accurate: bool,
}

/// Hexagonal rows of disks at area fraction φ in the box, from the bottom wall up.
fn lattice(side: f64, fraction: f64, touching: bool) -> Vec<[f64; 2]> {
    let gap = if touching { 1e-9 } else { 0.1 * R };
    let a = (R * (2.0 * std::f64::consts::PI / (3f64.sqrt() * fraction)).sqrt()).max(2.0 * R + gap);
    let (mut out, mut row) = (Vec::new(), 0);
    let mut y = R + gap;
    while y + R + gap <= side {
        let mut x = R + gap + if row % 2 == 1 { 0.5 * a } else { 0.0 };
        while x + R + gap <= side {
            out.push([x, y]);
            x += a;
        }
        y += a * 3f64.sqrt() / 2.0;
        row += 1;
    }
    out
}

/// Two disks resting on the floor side by side and one on top of them, all touching.
fn stack(side: f64) -> Vec<[f64; 2]> {
    let (gap, x) = (1e-9, 0.5 * side);
    vec![[x - R - gap, R + gap], [x + R + gap, R + gap], [x, R + gap + 3f64.sqrt() * (R + gap)]]
}

/// Δt at CFL `c` of the speed a disk gains in one step of free fall, g' Δt with the reduced
/// gravity g' = g |1 − ρ_f/ρ_p|: g' Δt² / h = c on cells h = side/cells.
fn dt_at_cfl(c: f64, density: f64, side: f64, cells: usize) -> f64 {
    (c * (side / cells as f64) / (9.81 * (1.0 - 1000.0 / density).abs())).sqrt()
}

fn scene(s: &Setting, side: f64, cells: usize, steps: usize) -> Result<Scene> {
    let mut text = format!(
        "[mesh]\nkind = \"box\"\nlength = {side}\nheight = {side}\nnx = {cells}\nny = {cells}\n[fluid]\ndensity = 1000.0\nviscosity = {:e}\n[penalty]\nepsilon = {:e}\n[time]\nmode = \"transient\"\ndt = {:e}\nsteps = {steps}\n",
        s.viscosity, s.epsilon, s.dt
    );
    if s.implicit {
        text.push_str("[contact]\ncoupling = \"implicit\"\n");
    }
    for c in if s.stack { stack(side) } else { lattice(side, s.fraction, s.touching) } {
        text.push_str(&format!("[[particles]]\ncenter = [{:e}, {:e}]\nradius = {R}\ndensity = {:e}\n", c[0], c[1], s.density));
    }
    Ok(Scene::from_str(&text, Path::new("bench-stability.toml"))?)
}

/// One step by stages, with the rigidity of the solved field read before `correct` resets the
/// velocity inside the particles to their rigid motion.
fn stress_step(r: &mut Engine, rigidity: &mut f64) -> Result<()> {
    let b = r.stages();
    b.begin_step()?;
    b.advect()?;
    b.assemble()?;
    b.solve()?;
    r.sync()?;
    let h = r.host();
    let inside = (0..h.particles.len()).map(|k| h.rigidity_residual(k)).fold(0.0, crate::compare::nan_max);
    *rigidity = crate::compare::nan_max(*rigidity, inside / h.max_strain_outside().max(1e-300));
    let b = r.stages();
    b.rigid()?;
    b.contact()?;
    b.correct()?;
    b.move_bodies()
}

fn run_one(s: &Setting, side: f64, cells: usize, steps: usize, on_gpu: bool) -> Result<StabilityRow> {
    let sc = scene(s, side, cells, steps)?;
    let mut r = Engine::new(sc.problem, on_gpu.then(|| Gpu::open(AdapterChoice::Any)).transpose()?)?;
    let u_ref = (9.81 * side * (s.density / 1000.0 - 1.0).abs()).sqrt().max(1e-3);
    let e_ref = 0.5 * 1000.0 * side * side * u_ref * u_ref;
    let mut row = StabilityRow {
        setting: s.label.clone(),
        backend: r.name(),
        particles: r.host().particles.len(),
        steps_done: 0,
        completed: false,
        error: None,
        max_overlap_over_r: 0.0,
        max_kinetic_energy_over_ref: 0.0,
        max_budget_excess: f64::NEG_INFINITY,
        energy_bounded: false,
        max_relative_residual: 0.0,
        max_contact_iterations: 0,
        rigidity_residual: f64::NAN,
        max_cfl: 0.0,
        max_particle_reynolds: 0.0,
        stable: false,
        accurate: false,
    };
    let mut rigidity: f64 = 0.0;
    let mut budget = crate::run::budget::EnergyBudget::new(r.host(), e_ref);
    for _ in 0..steps {
        if let Err(e) = stress_step(&mut r, &mut rigidity) {
            row.error = Some(format!("{e:#}"));
            break;
        }
        r.sync()?;
        let f = r.host();
        if let Some(field) = f.first_non_finite() {
            row.error = Some(format!("step {}: the {field} is not finite", f.step));
            break;
        }
        row.steps_done += 1;
        row.max_overlap_over_r = crate::compare::nan_max(row.max_overlap_over_r, -smallest_gap_over_r(f));
        row.max_kinetic_energy_over_ref = crate::compare::nan_max(row.max_kinetic_energy_over_ref, f.kinetic_energy() / e_ref);
        let account = budget.update(f);
        row.max_budget_excess = crate::compare::nan_max(row.max_budget_excess, account.excess() / account.inputs().max(1e-9 * e_ref));
        row.max_relative_residual = crate::compare::nan_max(row.max_relative_residual, f.last_residual);
        row.max_contact_iterations = row.max_contact_iterations.max(f.last_contact.iterations);
        row.max_cfl = row.max_cfl.max(f.cfl());
        let v = f.particles.iter().map(|p| p.v[0].hypot(p.v[1])).fold(0.0, f64::max);
        row.max_particle_reynolds = row.max_particle_reynolds.max(1000.0 * v * 2.0 * R / s.viscosity);
    }
    // Gaps count as no overlap; NaN stays NaN (and unstable).
    if row.max_overlap_over_r < 0.0 {
        row.max_overlap_over_r = 0.0;
    }
    row.completed = row.error.is_none();
    row.energy_bounded = row.completed && row.max_kinetic_energy_over_ref <= 100.0 && row.max_budget_excess <= 0.25;
    if row.completed {
        row.rigidity_residual = rigidity;
    }
    row.stable = row.completed && row.energy_bounded && row.max_overlap_over_r <= 1e-6;
    row.accurate = row.stable && row.rigidity_residual <= 1e-2 && row.max_relative_residual <= 1e-8;
    Ok(row)
}

/// The suite on the CPU reference and, with `gpu`, each setting again on the GPU step.
pub fn bench_stability(small: bool, gpu: bool) -> Result<Vec<StabilityRow>> {
    let base = Setting {
        label: "baseline (eps 1e-4, rho_p/rho_f 2.25, mu 1e-3, dt 5e-3, phi 0.1)".into(),
        epsilon: 1e-4,
        density: 2250.0,
        viscosity: 1e-3,
        dt: 0.005,
        fraction: 0.1,
        touching: false,
        stack: false,
        implicit: false,
    };
    let with = |label: String, f: &dyn Fn(&mut Setting)| {
        let mut s = base.clone();
        f(&mut s);
        s.label = label;
        s
    };
    let mut settings = vec![base.clone()];
    let (side, cells, steps) = if small { (0.12, 24, 3) } else { (0.24, 48, 20) };
    if small {
        settings.push(with("eps 1e-8".into(), &|s| s.epsilon = 1e-8));
        settings.push(with("touching at the start".into(), &|s| s.touching = true));
        settings.push(with("stack rho_p/rho_f 1000, CFL 1".into(), &|s| {
            s.stack = true;
            s.density = 1e6;
            s.dt = dt_at_cfl(1.0, 1e6, side, cells);
        }));
    } else {
        for e in [1e-2, 1e-6, 1e-8, 1e-10] {
            settings.push(with(format!("eps {e:.0e}"), &|s| s.epsilon = e));
        }
        for d in [100.0, 1000.0, 10_000.0] {
            settings.push(with(format!("rho_p/rho_f {}", d / 1000.0), &|s| s.density = d));
        }
        for m in [1e-1, 1e-2, 1e-4, 1e-5] {
            settings.push(with(format!("mu {m:.0e}"), &|s| s.viscosity = m));
        }
        for dt in [0.0025, 0.02, 0.05, 0.5] {
            settings.push(with(format!("dt {dt}"), &|s| s.dt = dt));
        }
        for phi in [0.3, 0.5, 0.6] {
            settings.push(with(format!("phi {phi}"), &|s| s.fraction = phi));
        }
        settings.push(with("touching at the start (phi 0.6)".into(), &|s| {
            s.touching = true;
            s.fraction = 0.6
        }));
        for implicit in [false, true] {
            for ratio in [10.0, 100.0, 1000.0] {
                for cfl in [0.25, 1.0] {
                    let coupling = if implicit { ", implicit" } else { "" };
                    settings.push(with(format!("stack rho_p/rho_f {ratio}, CFL {cfl}{coupling}"), &|s| {
                        s.stack = true;
                        s.implicit = implicit;
                        s.density = 1000.0 * ratio;
                        s.dt = dt_at_cfl(cfl, s.density, side, cells);
                    }));
                }
            }
        }
    }
    let backends: &[bool] = if gpu { &[false, true] } else { &[false] };
    settings.iter().flat_map(|s| backends.iter().filter(move |&&g| !(g && s.implicit)).map(move |&g| run_one(s, side, cells, steps, g))).collect()
}
