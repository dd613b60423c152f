//! The saddle point of a step on the device: f64 iterative refinement (refine.rs) of f32
//! Uzawa-CG corrections with inner PCG solves of A and the Cahouet–Chabard preconditioner;
//! convergence is read from one small buffer per outer iteration.

use super::{DeviceStep, GpuFluid, UzawaReport, RAMP};
use crate::gpu::kernels::Dispatch;
use crate::gpu::ops::run;
use crate::gpu::refine::Refinement;
use crate::gpu::twins::slot;
use anyhow::{bail, Result};
impl GpuFluid {
    fn precondition(&self, d: &DeviceStep, report: &mut UzawaReport) -> Result<()> {
        run(&self.gpu, &self.kernels, &[&d.precondition_before]);
        report.laplacian_cycles += d.multigrid as usize;
        if let Some(l) = &d.pcg_l {
            let s = &self.settings;
            let r = l.solve_device(&self.gpu, &self.kernels, s.laplacian_tol, s.inner_max_iter, s.check_every)?;
            report.laplacian_iterations += r.iterations;
            run(&self.gpu, &self.kernels, &[&d.precondition_after]);
        }
        Ok(())
    }

    fn inner_solve(&self, d: &DeviceStep, report: &mut UzawaReport, what: &str) -> Result<()> {
        let s = &self.settings;
        let r = d.pcg_a.solve_device(&self.gpu, &self.kernels, s.inner_tol, s.inner_max_iter, s.check_every)?;
        report.inner_iterations += r.iterations;
        if !r.true_relative_residual.is_finite() {
            // Before any iteration the right-hand side itself is not finite (what came before overflowed).
            let how = match r.iterations {
                0 => "was given a right-hand side that is not finite",
                _ => "diverged",
            };
            bail!("step {}, t = {:.6e} s, stage solve, field velocity: the inner PCG ({what}) {how}: true relative residual {:.3e} after {} iterations (with a small penalty.epsilon the f32 copy of the system cannot hold it: raise the key or use --backend cpu)", self.step, self.t, r.true_relative_residual, r.iterations);
        }
        if r.true_relative_residual > 1e2 * s.inner_tol {
            bail!(
                "step {}, t = {:.6e} s, stage solve, field velocity: the inner PCG ({what}) stalled at true relative residual {:.3e} after {} iterations",
                self.step,
                self.t,
                r.true_relative_residual,
                r.iterations
            );
        }
        Ok(())
    }

    /// The inflow ramp s(t) of the right-hand side H·history + f₀ + s(t)·lift, for the assembly.
    pub(in crate::gpu) fn write_inflow_ramp(&self) {
        let d = self.device_step.as_ref().expect("prepared");
        let ramp = self.host.problem.inlet.map_or(0.0, |i| i.ramp(self.t)) as f32;
        self.gpu.queue.write_buffer(&d.outer, (4 * RAMP) as u64, bytemuck::bytes_of(&ramp));
    }

    /// The f32 Uzawa-CG on the correction K [δu; δp] = [corr_v; corr_p], from zero.
    pub(in crate::gpu) fn correction_solve(&self, report: &mut UzawaReport) -> Result<()> {
        let d = self.device_step.as_ref().expect("prepared");
        let (gpu, k) = (&self.gpu, &self.kernels);
        run(gpu, k, &[&d.start]);
        self.inner_solve(d, report, "initial velocity")?;
        run(gpu, k, &[&d.after_first_solve]);
        self.precondition(d, report)?;
        run(gpu, k, &[&d.first_direction]);
        let rr0 = gpu.read_via::<f32>(&d.staging, &d.outer, slot::COUNT)?[slot::TRUE_RR] as f64;
        let mut rr = rr0;
        let mut iterations = 0;
        while rr > (self.settings.outer_tol * self.settings.outer_tol) * rr0 && rr > 0.0 && iterations < self.settings.outer_max_iter {
            run(gpu, k, &[&d.direction_rhs]);
            self.inner_solve(d, report, "Schur direction")?;
            run(gpu, k, &[&d.update]);
            self.precondition(d, report)?;
            run(gpu, k, &[&d.next_direction]);
            iterations += 1;
            rr = gpu.read_via::<f32>(&d.staging, &d.outer, slot::COUNT)?[slot::TRUE_RR] as f64;
            if !rr.is_finite() {
                bail!("step {}, t = {:.6e} s, stage solve, field pressure: Uzawa-CG produced a non-finite residual after {} iterations", self.step, self.t, report.outer_iterations + iterations);
            }
        }
        report.outer_iterations += iterations;
        Ok(())
    }

    /// Runs `list` and reads the sum of check slots `slots` back.
    pub(in crate::gpu) fn check_sum(&self, list: &[Dispatch], slots: [usize; 2]) -> Result<f64> {
        let d = self.device_step.as_ref().expect("prepared");
        run(&self.gpu, &self.kernels, &[list]);
        let c: Vec<f32> = self.gpu.read_via(&d.staging, &d.check, slot::COUNT)?;
        Ok(c[slots[0]] as f64 + c[slots[1]] as f64)
    }

    /// The step's saddle point by mixed-precision iterative refinement (refine.rs): the residual
    /// of the f64 iterate, scaled by the previous residual's norm, is corrected by the f32
    /// Uzawa-CG until it is below `refine_tol` of the right-hand side or stops falling.
    pub(super) fn solve_refined(&mut self) -> Result<UzawaReport> {
        let mut refine = self.refinement.take().expect("prepared");
        let result = self.refinement_loop(&mut refine);
        self.refinement = Some(refine);
        result
    }

    fn refinement_loop(&self, refine: &mut Refinement) -> Result<UzawaReport> {
        let d = self.device_step.as_ref().expect("prepared");
        let (gpu, k, s) = (&self.gpu, &self.kernels, &self.settings);
        let mut report = UzawaReport { on_device: refine.on_device(), ..Default::default() };
        refine.begin(gpu, k)?;
        let norm_b = self.check_sum(&d.rhs_norm, [2, 3])?.sqrt();
        let mut scale = if norm_b > 0.0 { norm_b as f32 } else { 1.0 };
        let mut previous = f64::INFINITY;
        let clock = std::time::Instant::now();
        let mut correcting = 0.0;
        loop {
            refine.residual(gpu, k, scale);
            let norm_r = scale as f64 * self.check_sum(&d.correction_norm, [0, 1])?.sqrt();
            let rel = if norm_b > 0.0 { norm_r / norm_b } else { norm_r };
            if !rel.is_finite() {
                bail!("step {}, t = {:.6e} s, stage solve, field velocity/pressure: the refinement's residual is not finite after {} refinements", self.step, self.t, report.refinements);
            }
            report.true_relative_residual = rel;
            // Stop at the target, or when a correction no longer halves the residual (f32
            // cannot resolve this matrix any further).
            if rel <= s.refine_tol || report.refinements >= s.max_refinements || rel > 0.5 * previous || norm_r == 0.0 {
                break;
            }
            previous = rel;
            let t0 = std::time::Instant::now();
            self.correction_solve(&mut report)?;
            correcting += t0.elapsed().as_secs_f64();
            refine.update(gpu, k, scale)?;
            scale = norm_r as f32;
            report.refinements += 1;
        }
        run(gpu, k, &[&d.keep_previous]);
        refine.finish(gpu, k);
        gpu.wait()?;
        report.correction_seconds = correcting;
        report.refinement_seconds = clock.elapsed().as_secs_f64() - correcting;
        Ok(report)
    }
}
