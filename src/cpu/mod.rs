//! The CPU reference backend (f64, faer sparse direct solves).

mod advect;
mod assemble;
mod backflow;
mod blocks;
mod bodies;
pub mod direct;
mod energy;
mod fluid;
mod export;
mod laplacian_layout;
mod penalized;
mod schur_blocks;
mod forces;
mod state;
mod steady;

pub use backflow::{BackflowPoint, BackflowTable};
pub use blocks::{Block, MAX_BLOCK};
pub use export::{Csr32, SchurPatch, StepOperators};
pub use laplacian_layout::{LaplacianOnDevice, DEVICE_ROW_MAX};
pub(crate) use export::spd_inverse;
pub use fluid::{CpuFluid, CPU_REFERENCE};
pub use penalized::{PenalizedElements, PenalizedPart, NO_SLOT};
pub use steady::NewtonReport;
