//! Manufactured Stokes solution with a smoothly varying viscosity of contrast 100:
//!   u = (sin πx cos πy, −cos πx sin πy),  p = cos πx cos πy,  η = 100^((x+y)/2)  on [0, 1]².
//! The force is f = −div(2η D(u)) + ∇p; the fitted L2/H1 rates are asserted.

use super::{fitted_rate, Quantity};
use crate::cpu::CpuFluid;
use crate::fem::basis::{bary_gradients, p2_gradients, p2_values, point};
use crate::fem::quadrature::RULE7;
use crate::mesh::channel;
use crate::problem::{Problem, Scheme, TimeMode};
use anyhow::Result;
use std::f64::consts::PI;
use std::sync::Arc;

const K: f64 = std::f64::consts::LN_10; // ln(100)/2

fn eta(x: [f64; 2]) -> f64 {
    (K * (x[0] + x[1])).exp()
}

pub fn exact_u(x: [f64; 2]) -> [f64; 2] {
    [(PI * x[0]).sin() * (PI * x[1]).cos(), -(PI * x[0]).cos() * (PI * x[1]).sin()]
}

fn exact_grad_u(x: [f64; 2]) -> [[f64; 2]; 2] {
    let (c, s) = ((PI * x[0]).cos() * (PI * x[1]).cos(), (PI * x[0]).sin() * (PI * x[1]).sin());
    [[PI * c, -PI * s], [PI * s, -PI * c]]
}

fn exact_p(x: [f64; 2]) -> f64 {
    (PI * x[0]).cos() * (PI * x[1]).cos()
}

fn force(x: [f64; 2]) -> [f64; 2] {
    let (sx, cx, sy, cy) = ((PI * x[0]).sin(), (PI * x[0]).cos(), (PI * x[1]).sin(), (PI * x[1]).cos());
    let c = cx * cy;
    let e = eta(x);
    [-2.0 * PI * e * (K * c - PI * sx * cy) - PI * sx * cy, 2.0 * PI * e * (K * c - PI * cx * sy) - PI * cx * sy]
}

pub fn problem(n: usize) -> Problem {
    Problem {
        name: format!("mms-stokes-{n}"),
        mesh: channel(1.0, 1.0, n, n),
        density: 1.0,
        viscosity: 1.0,
        inlet: None,
        exact_dirichlet: Some(Arc::new(|x, _| exact_u(x))),
        viscosity_field: Some(Arc::new(eta)),
        body_force: Some(Arc::new(|x, _| force(x))),
        obstacles: Vec::new(),
        epsilon: 1.0,
        inertia: false,
        dt: 1.0,
        scheme: Scheme::Bdf1,
        mode: TimeMode::SteadyNewton { tol: 1e-12, max_iter: 1 },
        cut_levels: 0,
        cut_penalty: crate::problem::CutPenalty::Mean,
        force_scale: None,
        pressure_probes: None,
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

/// (L2 error of u, H1 seminorm error of u, L2 error of p with both means removed).
pub fn errors(f: &CpuFluid) -> (f64, f64, f64) {
    let nn = f.space.n_velocity_nodes();
    let mesh = &f.space.mesh;
    let (mut area, mut ph_mean, mut p_mean) = (0.0, 0.0, 0.0);
    let mut acc = [0.0; 2];
    let mut pts = Vec::new();
    for (t, el) in f.space.elements.iter().enumerate() {
        let v = mesh.triangles[t].map(|i| mesh.points[i]);
        let (g, a) = bary_gradients(&v);
        for (l, w) in RULE7 {
            let x = point(&v, l);
            let (n, d) = (p2_values(l), p2_gradients(l, &g));
            let uh = [(0..6).map(|k| n[k] * f.x[el[k]]).sum::<f64>(), (0..6).map(|k| n[k] * f.x[nn + el[k]]).sum::<f64>()];
            let (ue, ge) = (exact_u(x), exact_grad_u(x));
            let mut gh = [[0.0; 2]; 2];
            for i in 0..2 {
                for j in 0..2 {
                    gh[i][j] = (0..6).map(|k| d[k][j] * f.x[i * nn + el[k]]).sum();
                }
            }
            let ph: f64 = (0..3).map(|k| l[k] * f.x[f.space.p(el[k])]).sum();
            acc[0] += w * a * ((uh[0] - ue[0]).powi(2) + (uh[1] - ue[1]).powi(2));
            acc[1] += w * a * (0..2).flat_map(|i| (0..2).map(move |j| (i, j))).map(|(i, j)| (gh[i][j] - ge[i][j]).powi(2)).sum::<f64>();
            ph_mean += w * a * ph;
            p_mean += w * a * exact_p(x);
            area += w * a;
            pts.push((w * a, ph, exact_p(x)));
        }
    }
    let (ph_mean, p_mean) = (ph_mean / area, p_mean / area);
    let ep: f64 = pts.iter().map(|(w, ph, pe)| w * ((ph - ph_mean) - (pe - p_mean)).powi(2)).sum();
    (acc[0].sqrt(), acc[1].sqrt(), ep.sqrt())
}

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let levels = [8, 16, 32, 64];
    let (mut hs, mut e0, mut e1, mut ep) = (vec![], vec![], vec![], vec![]);
    for n in levels {
        let mut f = CpuFluid::new(problem(n))?;
        f.solve_steady_newton(1e-12, 1)?;
        let (a, b, c) = errors(&f);
        notes.push(format!("n = {n:3}: {:7} DOFs  |u−u_h|_L2 = {a:.3e}  |u−u_h|_H1 = {b:.3e}  |p−p_h|_L2 = {c:.3e}", f.n_dofs()));
        hs.push(1.0 / n as f64);
        e0.push(a);
        e1.push(b);
        ep.push(c);
    }
    q.push(Quantity::at_least("L2 rate of u", fitted_rate(&hs, &e0), 2.8));
    q.push(Quantity::at_least("H1 rate of u", fitted_rate(&hs, &e1), 1.8));
    q.push(Quantity::at_least("L2 rate of p", fitted_rate(&hs, &ep), 1.8));
    Ok(())
}
