//! `pipeflow bench`: what kernels cost on each backend (issue 6; only the kernel mode exists).

pub mod kernels;

/// Mesh sizes of `bench kernels`: pipe-100's channel at a quarter, half and full resolution,
/// or tiny ones for tests.
pub fn kernel_sizes(small: bool) -> Vec<(usize, usize)> {
    if small {
        vec![(14, 3), (28, 6), (56, 12)]
    } else {
        vec![(70, 12), (140, 24), (280, 48)]
    }
}
