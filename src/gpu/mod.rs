//! The GPU backend's building blocks (DESIGN.md §5): the wgpu device, the WGSL kernels of
//! `shaders/` with their CPU twins, and the solvers built from them. All per-step data stays on
//! the device; read-backs happen at convergence checks and output steps only.

pub mod aggregation;
pub mod backflow;
pub mod bodies;
pub mod bodies_twins;
pub mod buffers;
pub mod cluster;
pub mod cluster_tables;
pub mod cluster_tables_twins;
pub mod cluster_twins;
pub mod contact;
pub mod contact_twins;
pub mod context;
pub mod convection;
pub mod convection_twins;
pub mod cover;
pub mod cover_twins;
pub mod fluid;
pub mod history;
pub mod history_twins;
pub mod kernels;
pub mod laplacian;
pub mod laplacian_twins;
pub mod locate;
pub mod multigrid;
pub mod multigrid_twins;
pub mod ops;
pub mod pcg;
pub mod penalized;
pub mod penalized_twins;
pub mod pool;
pub mod refine;
pub mod refine_twins;
pub mod schur_columns;
pub mod schur_columns_twins;
pub mod steady;
pub mod timer;
pub mod twins;

pub use context::{list_adapters, AdapterChoice, AdapterSummary, Gpu};
pub use kernels::Kernels;
