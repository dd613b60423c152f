// Shared by broad_phase.wgsl, contact.wgsl, bodies.wgsl, schur.wgsl, cluster.wgsl and
// laplacian.wgsl, which are compiled with this file in front (gpu::kernels): the linear
// invocation index over a 2D grid of 64-wide workgroups, and the particle grid's periodic
// columns. CPU twins: gpu::contact_twins.

fn index(g: vec3<u32>, w: vec3<u32>) -> u32 {
    return g.x + g.y * w.x * 64u;
}

// The shortest periodic offset along x (the plain difference without a period).
fn periodic_dx(dx: f32, period: f32) -> f32 {
    if (period > 0.0) {
        return dx - period * floor(dx / period + 0.5);
    }
    return dx;
}

// The columns within k of column cx: the first (maybe negative, to wrap) and how many, each
// visited once even where 2k + 1 exceeds a periodic grid's width.
fn column_span(cx: i32, k: i32, nx: u32, period: f32) -> vec2<i32> {
    if (period > 0.0) {
        if (2 * k + 1 >= i32(nx)) {
            return vec2<i32>(0, i32(nx));
        }
        return vec2<i32>(cx - k, 2 * k + 1);
    }
    let x0 = max(cx - k, 0);
    return vec2<i32>(x0, min(cx + k, i32(nx) - 1) - x0 + 1);
}

fn column(x: i32, nx: u32) -> u32 {
    return u32(((x % i32(nx)) + i32(nx)) % i32(nx));
}
