//! Steady Navier–Stokes on the device: the nonlinear residual r_k = F − N(u_k) − S x_k, with
//! S the Stokes operator (and the obstacles' penalty) and N(w) = ∫ ρ (w·∇)w·v the convection
//! load, driven to zero by Anderson-accelerated defect correction.
//!
//! Each iteration computes r_k with the f64 matrix (the refinement's residual; N in f32) and
//! makes one f32 Uzawa-CG correction g_k ≈ P⁻¹ r_k with the symmetric pseudo-time operator
//! P = ρ/Δτ M + S, which the transient solver already handles; Anderson mixing (type II) of the
//! last `DEPTH` corrections gives x_{k+1} = x_k + g_k − (ΔX + ΔG) γ, γ = argmin ‖g_k − ΔG γ‖.
//! Plain Picard (P = S) diverges at the DFG benchmark's Reynolds number, where the convection
//! outweighs the viscosity on every cell; the mass term and the mixing (Anderson on a linear
//! map is GMRES) make it converge, in about a hundred iterations where Newton with direct
//! solves takes seven. The fixed point is the discrete steady solution the CPU's Newton method
//! finds: N(w) is exact (the 7-point rule integrates its degree-5 integrand). Read-backs: a few
//! norms and dot products per iteration, none inside a linear solve.

use super::convection::ConvectionTables;
use super::fluid::{GpuFluid, UzawaReport};
use super::ops::{run, Ops};
use super::pcg::reduction_slices;
use super::refine::Refinement;
use anyhow::{bail, Result};

/// Corrections kept for the mixing.
pub const DEPTH: usize = 20;

/// Iterations without a new smallest residual after which the solve has stalled.
const STALL: usize = 15;

/// Slots of the mixing's scalar buffer: 1.0, the new correction difference against each kept
/// one (velocity and pressure parts), each kept one against g_k, and the coefficients γ.
const ONE: usize = 0;
const GRAM: usize = 1;
const PROJ: usize = GRAM + 2 * DEPTH;
const GAMMA: usize = PROJ + 2 * DEPTH;
const SLOTS: usize = GAMMA + DEPTH;

/// How a steady solve went.
#[derive(Clone, Debug, Default)]
pub struct SteadyReport {
    pub iterations: usize,
    /// ‖F − N(u_k) − S x_k‖ / ‖F − N(u_k)‖ at each iterate, in f64 (N in f32).
    pub residuals: Vec<f64>,
    pub solver: UzawaReport,
}

/// A vector of the whole system on the device: its velocity and pressure parts.
struct Pair {
    v: wgpu::Buffer,
    p: wgpu::Buffer,
}

impl GpuFluid {
    /// The steady solution to a relative nonlinear residual of `tol` (at least the f32 limit
    /// `settings.steady_floor`), in at most `max_iter` iterations (at least
    /// `settings.steady_max_iter`: a Newton limit is too few); the host mirror holds it after.
    pub fn solve_steady(&mut self, tol: f64, max_iter: usize) -> Result<SteadyReport> {
        self.solve_steady_reporting(tol, max_iter, &mut |_, _| true)
    }

    /// As `solve_steady`, calling `progress(iteration, residual)` at every iterate; the solve
    /// stops with an error when it returns false (an interrupt).
    pub fn solve_steady_reporting(&mut self, tol: f64, max_iter: usize, progress: &mut dyn FnMut(usize, f64) -> bool) -> Result<SteadyReport> {
        self.choose_block_export();
        let residual = self.host.step_operators(self.step)?;
        let preconditioner = self.host.pseudo_time_operators(self.step, 1.0 / self.pseudo_time_step())?;
        let layout = self.cluster_layout(&preconditioner, None)?;
        self.build_device_step(&preconditioner, &layout, &residual, true)?;
        let mut refine = self.refinement.take().expect("prepared");
        // A correction only needs to be good to the next iterate's residual: looser than a
        // transient step's solve.
        let transient = self.settings;
        (self.settings.outer_tol, self.settings.inner_tol) = (transient.steady_outer_tol, transient.steady_inner_tol);
        let result = self.picard_anderson(&mut refine, tol.max(self.settings.steady_floor), max_iter.max(self.settings.steady_max_iter), progress);
        self.refinement = Some(refine);
        self.settings = transient;
        let report = result?;
        self.last = report.solver;
        self.sync_host()?;
        Ok(report)
    }

    /// Δτ of the preconditioner ρ/Δτ M + S: `settings.steady_cfl` cells per Δτ at the inflow's
    /// peak speed on the median element (the scene's Δt without an inlet).
    pub fn pseudo_time_step(&self) -> f64 {
        let h = &self.host;
        match h.problem.inlet {
            Some(inlet) if inlet.u_max > 0.0 => {
                let mut sizes: Vec<f64> = (0..h.space.mesh.triangles.len()).map(|t| h.space.mesh.element_size(t)).collect();
                sizes.sort_by(f64::total_cmp);
                self.settings.steady_cfl * sizes[sizes.len() / 2] / inlet.u_max
            }
            _ => h.problem.dt,
        }
    }

    fn picard_anderson(&self, refine: &mut Refinement, tol: f64, max_iter: usize, progress: &mut dyn FnMut(usize, f64) -> bool) -> Result<SteadyReport> {
        let d = self.device_step.as_ref().expect("prepared");
        let (gpu, k) = (&self.gpu, &self.kernels);
        let (nv, np) = (self.nv, self.np);
        let pair = |name: &str| -> Result<Pair> { Ok(Pair { v: gpu.zeros(name, 4 * nv as u64)?, p: gpu.zeros(name, 4 * np as u64)? }) };
        let mut init = [0.0f32; SLOTS];
        init[ONE] = 1.0;
        let scalars = gpu.upload("mixing scalars", &init)?;
        let staging = gpu.staging(4 * SLOTS as u64);
        let partials = gpu.zeros("mixing partials", 4 * reduction_slices(nv.max(np)).1 as u64)?;
        let o = Ops { gpu, k, scalars: &scalars, partials: &partials };
        let convection = gpu.zeros("convection load", 4 * nv as u64)?;
        let load = ConvectionTables::new(&self.host, self.t).dispatch(gpu, k, &self.u, &convection)?;
        self.write_inflow_ramp();
        let (x_k, g, g_prev, xt_prev, best) = (pair("x_k")?, pair("g")?, pair("g_prev")?, pair("x~_prev")?, pair("best")?);
        let mut dg = Vec::with_capacity(DEPTH);
        let mut e = Vec::with_capacity(DEPTH);
        for _ in 0..DEPTH {
            dg.push(pair("ΔG")?);
            e.push(pair("ΔX+ΔG")?);
        }
        // rhs = F − N(u_k), and x_k kept.
        let mut assemble = d.assemble.clone();
        assemble.extend([load, o.axpy(nv, ONE, -1.0, &convection, &d.rhs_v), o.copy(nv, &self.u, &x_k.v), o.copy(np, &self.p, &x_k.p)]);
        // g_k = x̃ − x_k, where the correction left x̃ in (u, p).
        let difference =
            |a: (&wgpu::Buffer, &wgpu::Buffer), b: &Pair, out: &Pair| vec![o.copy(nv, a.0, &out.v), o.axpy(nv, ONE, -1.0, &b.v, &out.v), o.copy(np, a.1, &out.p), o.axpy(np, ONE, -1.0, &b.p, &out.p)];
        let correction_of = difference((&self.u, &self.p), &x_k, &g);
        let keep = vec![o.copy(nv, &g.v, &g_prev.v), o.copy(np, &g.p, &g_prev.p), o.copy(nv, &self.u, &xt_prev.v), o.copy(np, &self.p, &xt_prev.p)];
        let mut report = SteadyReport::default();
        report.solver.on_device = refine.on_device();
        let keep_best = vec![o.copy(nv, &x_k.v, &best.v), o.copy(np, &x_k.p, &best.p)];
        let restore_best = vec![o.copy(nv, &best.v, &self.u), o.copy(np, &best.p, &self.p)];
        let mut gram = [[0.0f64; DEPTH]; DEPTH];
        let (mut best_rel, mut best_it) = (f64::INFINITY, 0);
        let clock = std::time::Instant::now();
        for it in 0..max_iter {
            run(gpu, k, &[&assemble]);
            refine.begin(gpu, k)?;
            let norm_b = self.check_sum(&d.rhs_norm, [2, 3])?.sqrt();
            let scale = if norm_b > 0.0 { norm_b as f32 } else { 1.0 };
            refine.residual(gpu, k, scale);
            let norm_r = scale as f64 * self.check_sum(&d.correction_norm, [0, 1])?.sqrt();
            let rel = if norm_b > 0.0 { norm_r / norm_b } else { norm_r };
            if !rel.is_finite() || rel > 1e8 {
                return Err(crate::backend::NumericalFailure(format!(
                    "steady solve on the GPU, Picard–Anderson iteration {it}, field velocity/pressure: the nonlinear residual is {rel:.3e} (diverged)"
                ))
                .into());
            }
            report.residuals.push(rel);
            if !progress(it, rel) {
                bail!("steady solve on the GPU: interrupted at Picard–Anderson iteration {it} (relative nonlinear residual {rel:.3e}); no output was written");
            }
            if rel < best_rel {
                (best_rel, best_it) = (rel, it);
                run(gpu, k, &[&keep_best]);
            }
            // Converged; or stalled at the f32 floor, where the mixing only stirs round-off:
            // the best iterate is the answer if it is within a decade of the target.
            let stalled = it >= best_it + STALL;
            if rel <= tol || norm_r == 0.0 || stalled {
                if stalled && best_rel > 10.0 * tol {
                    return Err(crate::backend::NumericalFailure(format!("steady solve on the GPU: Picard–Anderson stalled at a relative nonlinear residual of {best_rel:.3e} after {it} iterations (no smaller one in the last {STALL}; target {tol:.1e}); use --backend cpu")).into());
                }
                run(gpu, k, &[&restore_best]);
                report.iterations = best_it;
                report.solver.true_relative_residual = best_rel;
                gpu.wait()?;
                report.solver.refinement_seconds = clock.elapsed().as_secs_f64() - report.solver.correction_seconds;
                return Ok(report);
            }
            let t0 = std::time::Instant::now();
            self.correction_solve(&mut report.solver)?;
            report.solver.correction_seconds += t0.elapsed().as_secs_f64();
            refine.update(gpu, k, scale)?;
            refine.finish(gpu, k);
            report.solver.refinements += 1;
            // The correction and its differences from the last ones.
            let mut list = correction_of.clone();
            let m = it.min(DEPTH);
            let newest = if it == 0 { None } else { Some((it - 1) % DEPTH) };
            if let Some(s) = newest {
                list.extend(difference((&g.v, &g.p), &g_prev, &dg[s]));
                list.extend(difference((&self.u, &self.p), &xt_prev, &e[s]));
            }
            list.extend(keep.clone());
            if let Some(s) = newest {
                for j in 0..m {
                    list.extend(o.dot(nv, &dg[s].v, &dg[j].v, GRAM + 2 * j));
                    list.extend(o.dot(np, &dg[s].p, &dg[j].p, GRAM + 2 * j + 1));
                    list.extend(o.dot(nv, &dg[j].v, &g.v, PROJ + 2 * j));
                    list.extend(o.dot(np, &dg[j].p, &g.p, PROJ + 2 * j + 1));
                }
            }
            run(gpu, k, &[&list]);
            let Some(s) = newest else { continue };
            let c: Vec<f32> = gpu.read_via(&staging, &scalars, SLOTS)?;
            let pairs = |at: usize| c[at] as f64 + c[at + 1] as f64;
            let mut rhs = [0.0f64; DEPTH];
            for j in 0..m {
                gram[s][j] = pairs(GRAM + 2 * j);
                gram[j][s] = gram[s][j];
                rhs[j] = pairs(PROJ + 2 * j);
            }
            let gamma = least_squares(&gram, &rhs, m);
            let mut coefficients = [0.0f32; DEPTH];
            for j in 0..m {
                coefficients[j] = gamma[j] as f32;
            }
            gpu.queue.write_buffer(&scalars, (4 * GAMMA) as u64, bytemuck::cast_slice(&coefficients));
            let mut mix = Vec::with_capacity(2 * m);
            for (j, ej) in e.iter().enumerate().take(m) {
                mix.push(o.axpy(nv, GAMMA + j, -1.0, &ej.v, &self.u));
                mix.push(o.axpy(np, GAMMA + j, -1.0, &ej.p, &self.p));
            }
            run(gpu, k, &[&mix]);
        }
        let last = report.residuals.last().copied().unwrap_or(f64::NAN);
        Err(crate::backend::NumericalFailure(format!("steady solve on the GPU: Picard–Anderson did not reach a relative nonlinear residual of {tol:.1e} in {max_iter} iterations (last {last:.3e})"))
            .into())
    }
}

/// γ of the m×m normal equations G γ = b, by Cholesky with a relative Tikhonov shift (the
/// differences grow nearly dependent as the iteration converges).
fn least_squares(gram: &[[f64; DEPTH]; DEPTH], b: &[f64; DEPTH], m: usize) -> [f64; DEPTH] {
    let shift = 1e-10 * (0..m).map(|i| gram[i][i]).fold(0.0, f64::max);
    let mut l = [[0.0f64; DEPTH]; DEPTH];
    let mut gamma = [0.0f64; DEPTH];
    for i in 0..m {
        for j in 0..=i {
            let mut s = gram[i][j] + if i == j { shift } else { 0.0 };
            for q in 0..j {
                s -= l[i][q] * l[j][q];
            }
            if i == j {
                if s <= 0.0 {
                    return gamma;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    let mut y = [0.0f64; DEPTH];
    for i in 0..m {
        y[i] = (b[i] - (0..i).map(|q| l[i][q] * y[q]).sum::<f64>()) / l[i][i];
    }
    for i in (0..m).rev() {
        gamma[i] = (y[i] - (i + 1..m).map(|q| l[q][i] * gamma[q]).sum::<f64>()) / l[i][i];
    }
    gamma
}
