// Shared by broad_phase.wgsl and contact.wgsl, which are compiled with this file in front
// (gpu::kernels::SHADERS): their uniform block (gpu::contact::ContactParams), the key that marks
// a wall or obstacle constraint, and the linear invocation index over a 2D grid of 64-wide
// workgroups.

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
}

// Second index of a constraint at or above this: a wall or obstacle, keyed by its normal's sector.
const FIRST_WALL_KEY: u32 = 0xFFFFFF00u;

fn index(g: vec3<u32>, w: vec3<u32>) -> u32 {
    return g.x + g.y * w.x * 64u;
}
