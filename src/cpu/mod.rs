//! The CPU reference backend (f64, faer sparse direct solves).

mod advect;
mod assemble;
mod backflow;
mod blocks;
mod bodies;
pub mod direct;
mod energy;
mod export;
mod fluid;
mod forces;
mod laplacian_layout;
mod penalized;
mod schur_blocks;
mod state;
mod steady;

pub use backflow::{BackflowPoint, BackflowTable};
pub use blocks::{Block, MAX_BLOCK};
pub(crate) use export::spd_inverse;
pub use export::{Csr32, SchurPatch, StepOperators};
pub use fluid::{CpuFluid, CPU_REFERENCE};
pub use laplacian_layout::{LaplacianOnDevice, DEVICE_ROW_MAX};
pub use penalized::{PenalizedElements, PenalizedPart, NO_SLOT};
pub use steady::NewtonReport;
