// The scalar updates of preconditioned CG, on the device so the iteration never reads back.
// Slots: 0 r.z, 1 p.Ap, 2 alpha, 3 new r.z, 4 beta. CPU twins: gpu::twins::{cg_alpha, cg_beta}.

@group(0) @binding(0) var<storage, read_write> s: array<f32>;

@compute @workgroup_size(1)
fn cg_alpha() {
    let d = s[1];
    s[2] = select(0.0, s[0] / d, d != 0.0);
}

@compute @workgroup_size(1)
fn cg_beta() {
    let d = s[0];
    s[4] = select(0.0, s[3] / d, d != 0.0);
    s[0] = s[3];
}
