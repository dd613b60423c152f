// Shared by penalized.wgsl and history.wgsl, which are compiled with this file in front
// (gpu::kernels): the P2 basis in f64 at barycentric coordinates, nodes in the order vertices,
// then edges (0,1), (1,2), (2,0). CPU twin: gpu::penalized_twins::p2_value.

fn p2_value(a: u32, l: vec3<f64>) -> f64 {
    switch a {
        case 0u: { return l.x * (f64(2.0) * l.x - f64(1.0)); }
        case 1u: { return l.y * (f64(2.0) * l.y - f64(1.0)); }
        case 2u: { return l.z * (f64(2.0) * l.z - f64(1.0)); }
        case 3u: { return f64(4.0) * l.x * l.y; }
        case 4u: { return f64(4.0) * l.y * l.z; }
        default: { return f64(4.0) * l.z * l.x; }
    }
}
