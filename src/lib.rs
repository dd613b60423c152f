//! pipeflow: rigid particles carried by an incompressible fluid in a 2D pipe.
//!
//! The numerics follow `../shared/DESIGN.md`: penalized P2/P1 finite elements on one fixed
//! mesh, the method of characteristics, and a stage-structured time step that every backend
//! implements.

pub mod backend;
pub mod bench;
pub mod checkpoint;
pub mod compare;
pub mod cpu;
pub mod fem;
pub mod gpu;
pub mod memory;
pub mod mesh;
pub mod output;
pub mod parallel;
pub mod particles;
pub mod problem;
pub mod report;
pub mod run;
pub mod scene;
pub mod validate;
