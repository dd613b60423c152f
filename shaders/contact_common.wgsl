// Shared by broad_phase.wgsl and contact.wgsl, which are compiled with this file in front
// (gpu::kernels::SHADERS), after grid_common.wgsl: their uniform block
// (gpu::contact::ContactParams) and the key that marks a wall or obstacle constraint.

struct Params {
    n_particles: u32,
    grid_nx: u32,
    grid_ny: u32,
    n_walls: u32,
    lo: vec2<f32>,
    cell: f32,
    dt: f32,
    n_obstacles: u32,
    capacity: u32,
    safety_rmin: f32,
    r_max: f32,
    // x-period (0 without one): the columns tile [0, L) exactly and wrap.
    period: f32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

// Second index of a constraint at or above this: a wall or obstacle, keyed by its normal's sector.
const FIRST_WALL_KEY: u32 = 0xFFFFFF00u;
