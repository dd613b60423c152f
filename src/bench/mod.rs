//! `pipeflow bench`: what settings cost and what they buy. Kernel throughput per backend, the
//! GPU solver's iterations against ε and h, scaling with particle count, the stability stress
//! suite, run time against error, and what each shortcut saves.

pub mod accuracy;
pub mod kernels;
pub mod saddle;
pub mod scale;
pub mod skips;
pub mod solver;
pub mod stability;

/// Mesh sizes of `bench kernels`: pipe-100's channel at a quarter, half and full resolution,
/// or tiny ones for tests.
pub fn kernel_sizes(small: bool) -> Vec<(usize, usize)> {
    if small {
        vec![(14, 3), (28, 6), (56, 12)]
    } else {
        vec![(70, 12), (140, 24), (280, 48)]
    }
}
