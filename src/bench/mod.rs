//! `pipeflow bench`: what kernels cost on each backend, and how the GPU's inner solver's
//! iteration count behaves as ε and h fall.

pub mod accuracy;
pub mod kernels;
pub mod scale;
pub mod skips;
pub mod stability;
pub mod solver;

/// Mesh sizes of `bench kernels`: pipe-100's channel at a quarter, half and full resolution,
/// or tiny ones for tests.
pub fn kernel_sizes(small: bool) -> Vec<(usize, usize)> {
    if small {
        vec![(14, 3), (28, 6), (56, 12)]
    } else {
        vec![(70, 12), (140, 24), (280, 48)]
    }
}
