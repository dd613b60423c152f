//! Plane Poiseuille flow through a channel with a do-nothing outlet: P2/P1 holds it exactly,
//! for steady Navier–Stokes and for the characteristics step alike.

use super::Quantity;
use crate::backend::{step, StageTimes};
use crate::cpu::CpuFluid;
use crate::mesh::channel;
use crate::problem::{Inlet, Problem, Scheme, TimeMode};
use anyhow::Result;

pub fn problem(mode: TimeMode) -> Problem {
    let (length, height) = (2.0, 0.5);
    Problem {
        name: "poiseuille".into(),
        mesh: channel(length, height, 16, 6),
        density: 1.0,
        viscosity: 0.01,
        inlet: Some(Inlet { u_max: 1.0, ramp_time: 0.0, y0: 0.0, y1: height }),
        exact_dirichlet: None,
        viscosity_field: None,
        body_force: None,
        obstacles: Vec::new(),
        epsilon: 1.0,
        inertia: true,
        dt: 0.05,
        scheme: Scheme::Bdf2,
        mode,
        cut_levels: 3,
        cut_penalty: crate::problem::CutPenalty::Mean,
        force_scale: None,
        pressure_probes: Some([[0.5, 0.25], [1.5, 0.25]]),
        t_start: 0.0,
        guard: Default::default(),
        gpu_table_drift: 0.0,
        gpu_band_factors: false,
        particles: Vec::new(),
        gravity: [0.0, 0.0],
        contact: Default::default(),
        outlet: crate::problem::OutletRule::Remove,
    }
}

/// Max nodal velocity error relative to U_max, and the pressure gradient.
pub fn errors(f: &CpuFluid) -> (f64, f64) {
    let inlet = f.problem.inlet.unwrap();
    let nn = f.space.n_velocity_nodes();
    let mut err: f64 = 0.0;
    for (a, x) in f.space.nodes.iter().enumerate() {
        let exact = inlet.velocity(x[1], f64::INFINITY);
        err = crate::compare::nan_max(err, crate::compare::nan_max((f.x[a] - exact[0]).abs(), (f.x[nn + a] - exact[1]).abs()));
    }
    let [pa, pb] = f.problem.pressure_probes.unwrap();
    let grad = -f.pressure_drop().unwrap() / (pb[0] - pa[0]);
    (err / inlet.u_max, grad)
}

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let p = problem(TimeMode::SteadyNewton { tol: 1e-12, max_iter: 10 });
    let exact_grad = -8.0 * p.viscosity * p.inlet.unwrap().u_max / 0.25;
    let mut f = CpuFluid::new(p)?;
    let r = f.solve_steady_newton(1e-12, 10)?;
    let (eu, g) = errors(&f);
    notes.push(format!("steady Navier–Stokes, 16x6 channel, {} DOFs, {} Newton iterations", f.n_dofs(), r.iterations));
    q.push(Quantity { name: "steady u max error / U_max".into(), value: eu, reference: 0.0, rel_error: eu, tolerance: 1e-9, passed: eu <= 1e-9 });
    q.push(Quantity::relative("steady dp/dx", g, exact_grad, 1e-9));

    let mut f = CpuFluid::new(problem(TimeMode::Transient { steps: 10 }))?;
    let inlet = f.problem.inlet.unwrap();
    f.set_velocity(|x| inlet.velocity(x[1], 0.0));
    let mut times = StageTimes::default();
    for _ in 0..10 {
        step(&mut f, &mut times)?;
    }
    let (eu, g) = errors(&f);
    notes.push(format!("10 BDF2 characteristics steps started from the exact profile: {} factorizations for {} solves", f.factorizations(), f.solves()));
    q.push(Quantity { name: "transient u max error / U_max".into(), value: eu, reference: 0.0, rel_error: eu, tolerance: 1e-9, passed: eu <= 1e-9 });
    q.push(Quantity::relative("transient dp/dx", g, exact_grad, 1e-9));

    // The same flow in an x-periodic channel driven by −dp/dx = 8 μ U_max / H².
    let text = format!(
        "[mesh]\nkind = \"periodic\"\nlength = 2.0\nheight = 0.5\nnx = 16\nny = 6\n[fluid]\ndensity = 1.0\nviscosity = 0.01\npressure_gradient = {}\n[time]\nmode = \"transient\"\ndt = 0.05\nsteps = 10\n",
        -exact_grad
    );
    let scene = crate::scene::Scene::from_str(&text, std::path::Path::new("periodic-poiseuille.toml"))?;
    let mut f = CpuFluid::new(scene.problem)?;
    f.set_velocity(|x| inlet.velocity(x[1], 0.0));
    for _ in 0..10 {
        step(&mut f, &mut times)?;
    }
    let nn = f.space.n_velocity_nodes();
    let eu = f.space.nodes.iter().enumerate().map(|(a, x)| crate::compare::nan_max((f.x[a] - inlet.velocity(x[1], 0.0)[0]).abs(), f.x[nn + a].abs())).fold(0.0, crate::compare::nan_max) / inlet.u_max;
    notes.push(format!("periodic channel driven by -dp/dx = {}: {} DOFs after identifying x = 0 and x = L", -exact_grad, f.n_dofs()));
    q.push(Quantity { name: "periodic u max error / U_max".into(), value: eu, reference: 0.0, rel_error: eu, tolerance: 1e-9, passed: eu <= 1e-9 });
    Ok(())
}
