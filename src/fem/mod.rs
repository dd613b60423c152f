//! Taylor–Hood P2/P1 finite elements: quadrature, DOF numbering, the CSR pattern, element
//! matrices, and the body indicator's quadrature on cut elements.

pub mod basis;
pub mod cover;
pub mod element;
pub mod geometry;
pub mod moments;
pub mod pattern;
pub mod quadrature;
pub mod space;

pub use cover::{Cover, Disk};
pub use pattern::Pattern;
pub use space::Space;
