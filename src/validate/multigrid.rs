//! The V-cycle that preconditions the GPU's Cahouet–Chabard pressure Laplacian
//! (gpu::aggregation, gpu::multigrid), through its CPU twins: PCG iterations on the Laplacian of
//! a three-disk channel stay flat as h falls, where Jacobi-PCG's grow like 1/h.

use super::{fitted_rate, Quantity};
use crate::cpu::{CpuFluid, Csr32};
use crate::gpu::aggregation::Hierarchy;
use crate::gpu::multigrid_twins::HostCycle;
use crate::scene::Scene;
use anyhow::{Context, Result};
use std::path::Path;

/// The first step's pressure Laplacian of a 0.6 m × 0.12 m channel at `scale` × (60 × 12)
/// cells with three disks of density 2250 (the coefficient Δt/ρ̃ jumps by 2.25 at their edges).
pub fn channel_laplacian(scale: usize) -> Result<Csr32> {
    let text = format!(
        "[mesh]\nkind = \"channel\"\nlength = 0.6\nheight = 0.12\nnx = {}\nny = {}\n[fluid]\ndensity = 1000.0\nviscosity = 1.0e-3\n[inlet]\nu_max = 0.01\n\
         [[particles]]\ncenter = [0.1, 0.05]\nradius = 0.02\ndensity = 2250.0\n[[particles]]\ncenter = [0.3, 0.07]\nradius = 0.015\ndensity = 2250.0\n\
         [[particles]]\ncenter = [0.45, 0.04]\nradius = 0.018\ndensity = 2250.0\n[time]\nmode = \"transient\"\ndt = 0.005\nsteps = 2\n",
        60 * scale,
        12 * scale
    );
    let mut f = CpuFluid::new(Scene::from_str(&text, Path::new("multigrid.toml"))?.problem)?;
    f.cover_particles();
    let l = f.step_operators(1)?.pressure_laplacian.context("a transient step has the Cahouet–Chabard Laplacian")?;
    Ok(std::sync::Arc::unwrap_or_clone(l))
}

/// PCG in f64 on `l` from zero to ‖r‖ ≤ tol ‖b‖ (a fixed pseudo-random b) with
/// z = precondition(r) in f32; None without convergence in 5,000.
pub fn pcg_iterations(l: &Csr32, tol: f64, precondition: &dyn Fn(&[f32]) -> Vec<f32>) -> Option<usize> {
    let n = l.n_rows();
    let apply = |x: &[f64]| -> Vec<f64> { (0..n).map(|i| (l.row_ptr[i]..l.row_ptr[i + 1]).map(|k| l.values[k as usize] as f64 * x[l.col_idx[k as usize] as usize]).sum()).collect() };
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(a, b)| a * b).sum::<f64>();
    let b: Vec<f64> = (0..n).map(|i| ((i * 7919) % 101) as f64 / 50.0 - 1.0).collect();
    let prec = |r: &[f64]| -> Vec<f64> { precondition(&r.iter().map(|&v| v as f32).collect::<Vec<_>>()).iter().map(|&v| v as f64).collect() };
    let (mut x, mut r) = (vec![0.0; n], b.clone());
    let mut z = prec(&r);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let bb = dot(&b, &b).sqrt();
    for it in 1..=5000 {
        let ap = apply(&p);
        let alpha = rz / dot(&p, &ap);
        x.iter_mut().zip(&p).for_each(|(x, p)| *x += alpha * p);
        r.iter_mut().zip(&ap).for_each(|(r, ap)| *r -= alpha * ap);
        if dot(&r, &r).sqrt() <= tol * bb {
            return Some(it);
        }
        z = prec(&r);
        let rz_new = dot(&r, &z);
        p.iter_mut().zip(&z).for_each(|(p, z)| *p = z + rz_new / rz * *p);
        rz = rz_new;
    }
    None
}

/// Per scale: h, the hierarchy's levels, coarsest rows and operator complexity, and the PCG
/// iterations to 1e-6 with one V-cycle and with Jacobi.
pub struct LaplacianPoint {
    pub h: f64,
    pub rows: usize,
    pub levels: usize,
    pub coarsest: usize,
    pub operator_complexity: f64,
    pub vcycle: usize,
    pub jacobi: usize,
}

pub fn laplacian_points(scales: &[usize]) -> Result<Vec<LaplacianPoint>> {
    scales
        .iter()
        .map(|&s| {
            let l = channel_laplacian(s)?;
            let h = Hierarchy::new(&l.row_ptr, &l.col_idx, &l.values).context("the Laplacian coarsens")?;
            let cycle = HostCycle::new(&h, &l.values, crate::gpu::fluid::GpuSolverSettings::default().laplacian_sweeps);
            let vcycle = pcg_iterations(&l, 1e-6, &|r| cycle.apply(r)).context("the V-cycle PCG converges")?;
            let d = l.inverse_diagonal();
            let jacobi = pcg_iterations(&l, 1e-6, &|r| r.iter().zip(&d).map(|(r, d)| r * d).collect()).context("the Jacobi PCG converges")?;
            Ok(LaplacianPoint { h: 0.01 / s as f64, rows: l.n_rows(), levels: h.depth(), coarsest: h.rows(h.depth() - 1), operator_complexity: h.operator_complexity(), vcycle, jacobi })
        })
        .collect()
}

pub fn run(q: &mut Vec<Quantity>, notes: &mut Vec<String>) -> Result<()> {
    let points = laplacian_points(&[1, 2, 4, 8])?;
    for p in &points {
        notes.push(format!(
            "h = {:.5}: {} rows, {} levels (coarsest {} rows), operator complexity {:.2}; PCG to 1e-6: V-cycle {}, Jacobi {}",
            p.h, p.rows, p.levels, p.coarsest, p.operator_complexity, p.vcycle, p.jacobi
        ));
    }
    let h: Vec<f64> = points.iter().map(|p| p.h).collect();
    let rate = |its: Vec<usize>| fitted_rate(&h, &its.iter().map(|&i| i as f64).collect::<Vec<_>>());
    q.push(Quantity::within("V-cycle PCG iterations: slope of log(iterations) against log(h)", rate(points.iter().map(|p| p.vcycle).collect()), -0.25, 0.25));
    q.push(Quantity::info("Jacobi PCG iterations: slope of log(iterations) against log(h)", rate(points.iter().map(|p| p.jacobi).collect())));
    let finest = points.last().expect("four points");
    q.push(Quantity::within("V-cycle PCG iterations at the finest h", finest.vcycle as f64, 1.0, 25.0));
    q.push(Quantity::info("Jacobi PCG iterations at the finest h", finest.jacobi as f64));
    q.push(Quantity::within("operator complexity at the finest h", finest.operator_complexity, 1.0, 2.0));
    Ok(())
}
