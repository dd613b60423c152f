//! The CPU reference backend (f64, faer sparse direct solves).

mod advect;
mod assemble;
mod backflow;
mod bodies;
pub mod direct;
mod fluid;
mod forces;
mod state;
mod steady;

pub use fluid::CpuFluid;
pub use steady::NewtonReport;
