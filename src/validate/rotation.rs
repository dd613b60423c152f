//! `free-rotation`: a neutrally buoyant disk at the centre of a Couette channel (walls at ∓U_w,
//! γ̇ = 2U_w/H) with R/H = 0.1, in Stokes flow: its rotation rate against the confined Stokes
//! rate of REFERENCES.md (ω/(−γ̇/2) = 0.97910), and no translation.

use super::Quantity;
use crate::backend::{step, StageTimes};
use crate::cpu::CpuFluid;
use crate::mesh::closed_box;
use crate::particles::Particle;
use crate::problem::{Problem, Scheme, TimeMode};
use anyhow::Result;
use std::sync::Arc;

pub const OMEGA_RATIO: f64 = 0.97910;

/// The channel [0, L] × [0, H], the Couette profile prescribed on every side.
pub fn problem(cells_per_radius: usize, epsilon: f64) -> Problem {
    let (h_channel, length, u_wall) = (1.0, 6.0, 1e-3);
    let radius = 0.1 * h_channel;
    let ny = (cells_per_radius as f64 * h_channel / radius).round() as usize;
    let nx = (cells_per_radius as f64 * length / radius).round() as usize;
    let couette = move |x: [f64; 2], _t: f64| [u_wall * (2.0 * x[1] / h_channel - 1.0), 0.0];
    Problem {
        name: "free-rotation".into(),
        mesh: closed_box(length, h_channel, nx, ny),
        density: 1.0,
        viscosity: 1.0,
        inlet: None,
        exact_dirichlet: Some(Arc::new(couette)),
        viscosity_field: None,
        body_force: None,
        obstacles: Vec::new(),
        epsilon,
        inertia: false,
        dt: 1.0,
        scheme: Scheme::Bdf1,
        mode: TimeMode::Transient { steps: 1 },
        cut_levels: 3,
        cut_penalty: crate::problem::CutPenalty::Mean,
        force_scale: None,
        pressure_probes: None,
        t_start: 0.0,
        guard: Default::default(),
        gpu_table_drift: 0.0,
        gpu_band_factors: false,
        particles: vec![Particle { id: 0, x: [0.5 * length, 0.5 * h_channel], theta: 0.0, v: [0.0; 2], omega: 0.0, radius, density: 1.0 }],
        gravity: [0.0, 0.0],
        contact: Default::default(),
        outlet: crate::problem::OutletRule::Remove,
    }
}

/// One quasi-static Stokes step; returns (ω/(−γ̇/2), |V|/(γ̇ R), DOFs, seconds).
pub fn rotation(cells_per_radius: usize, epsilon: f64) -> Result<(f64, f64, usize, f64)> {
    let t0 = std::time::Instant::now();
    let p = problem(cells_per_radius, epsilon);
    let (gamma, r) = (2.0 * 1e-3 / 1.0, p.particles[0].radius);
    let mut f = CpuFluid::new(p)?;
    step(&mut f, &mut StageTimes::default())?;
    let q = f.particles[0];
    Ok((q.omega / (-0.5 * gamma), q.v[0].hypot(q.v[1]) / (gamma * r), f.n_dofs(), t0.elapsed().as_secs_f64()))
}

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let mut finest = (0.0, 0.0);
    for (cells, eps) in [(4, 1e-4), (8, 1e-4), (12, 1e-4), (12, 1e-6)] {
        let (ratio, drift, dofs, secs) = rotation(cells, eps)?;
        notes.push(format!("h = R/{cells}, eps {eps:.0e}: {dofs} DOFs, omega_ratio {ratio:.5} ({:+.2e}), |V|/(γ̇R) {drift:.1e}, {secs:.1} s", ratio / OMEGA_RATIO - 1.0));
        if cells == 12 && eps == 1e-4 {
            finest = (ratio, drift);
        }
    }
    notes.push("particle Reynolds number γ̇R²/ν = 2e-5 (Stokes); channel 6H long with the Couette profile imposed at both ends".into());
    q.push(Quantity::relative("omega_ratio (h = R/12)", finest.0, OMEGA_RATIO, 1e-2));
    q.push(Quantity { name: "|V| / (shear rate R)".into(), value: finest.1, reference: 0.0, rel_error: finest.1, tolerance: 1e-3, passed: finest.1 <= 1e-3 });
    Ok(())
}
