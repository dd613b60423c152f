//! The backend a run drives: the CPU reference, or the GPU step with a host mirror that the
//! outputs, forces, checkpoints and the guard read after a read-back (at output steps only,
//! plus every step when the scene writes forces). The benches that measure both backends drive
//! it too.

use crate::backend::Stages;
use crate::checkpoint::FluidState;
use crate::cpu::CpuFluid;
use crate::gpu::fluid::GpuFluid;
use crate::gpu::Gpu;
use crate::problem::Problem;
use anyhow::Result;

pub(crate) enum Engine {
    Cpu(Box<CpuFluid>),
    Gpu(Box<GpuFluid>),
}

impl Engine {
    /// The CPU reference, or the GPU step on `gpu`.
    pub fn new(problem: Problem, gpu: Option<Gpu>) -> Result<Engine> {
        Ok(match gpu {
            None => Engine::Cpu(Box::new(CpuFluid::new(problem)?)),
            Some(g) => Engine::Gpu(Box::new(GpuFluid::new(problem, g)?)),
        })
    }

    pub fn stages(&mut self) -> &mut dyn Stages {
        match self {
            Engine::Cpu(f) => f.as_mut(),
            Engine::Gpu(g) => g.as_mut(),
        }
    }

    /// The state as the CPU types hold it; on the GPU valid after `sync`.
    pub fn host(&self) -> &CpuFluid {
        match self {
            Engine::Cpu(f) => f,
            Engine::Gpu(g) => g.host(),
        }
    }

    /// Brings the host mirror up to date (a read-back on the GPU).
    pub fn sync(&mut self) -> Result<()> {
        match self {
            Engine::Cpu(_) => Ok(()),
            Engine::Gpu(g) => g.sync_host(),
        }
    }

    pub fn restore(&mut self, s: FluidState) -> Result<()> {
        match self {
            Engine::Cpu(f) => f.restore(s),
            Engine::Gpu(g) => g.restore(s),
        }
    }

    /// A steady solve (CPU: Newton's method; GPU: Picard–Anderson) and its iteration count; the
    /// host mirror holds the solution after. The GPU's iterations (about a hundred) report to
    /// `progress`, which stops the solve by returning false.
    pub fn solve_steady(&mut self, tol: f64, max_iter: usize, progress: &mut dyn FnMut(usize, f64) -> bool) -> Result<usize> {
        match self {
            Engine::Cpu(f) => Ok(f.solve_steady_newton(tol, max_iter)?.iterations),
            Engine::Gpu(g) => Ok(g.solve_steady_reporting(tol, max_iter, progress)?.iterations),
        }
    }

    pub fn is_gpu(&self) -> bool {
        matches!(self, Engine::Gpu(_))
    }

    pub fn name(&self) -> String {
        match self {
            Engine::Cpu(_) => "cpu".into(),
            Engine::Gpu(g) => format!("gpu ({})", g.adapter_name()),
        }
    }

    pub fn step(&self) -> usize {
        match self {
            Engine::Cpu(f) => f.step,
            Engine::Gpu(g) => g.step,
        }
    }
}
