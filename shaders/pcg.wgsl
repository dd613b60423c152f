// The scalar updates of preconditioned CG, on the device so the iteration never reads back,
// and the gate that ends a solve on the device. Slots: 0 r.z, 1 p.Ap, 2 alpha, 3 new r.z,
// 4 beta, 5 true r.r, 6 b.b, 7 recurrence r.r; the gate's 8 tol², 9 done, 10 iterations,
// 11 best true r.r, 12 iterations since it, 13 converged. CPU twins: gpu::twins::{cg_alpha,
// cg_beta, cg_open, cg_check}.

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

struct Gate {
    // Iterations between two checks (0 for the check before the first iteration).
    every: u32,
    // Words of the indirect arguments: three per gated dispatch.
    words: u32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(1) var<uniform> gate: Gate;
// The gated dispatches' workgroup counts, read by dispatch_workgroups_indirect.
@group(0) @binding(2) var<storage, read_write> args: array<u32>;
// Their counts while the solve runs.
@group(0) @binding(3) var<storage, read> full: array<u32>;

// The stall rule (pcg::Pcg::solve_device), in squares: a recurrence residual below
// FLOOR_GAP times the true one is the f32 floor from FLOOR_AFTER iterations on, and so is one
// below STALL_GAP times it where the true one, below 1e-2, has not fallen by 1% in STALL
// iterations; none falls in GIVE_UP.
const FLOOR_GAP2: f32 = 1e-4;
const FLOOR_AFTER: f32 = 10.0;
const STALL_GAP2: f32 = 1e-2;
const STALL: f32 = 30.0;
const GIVE_UP: f32 = 1000.0;

// Opens the gate for a solve: every gated dispatch gets its counts, the state its start.
@compute @workgroup_size(64)
fn cg_open(@builtin(local_invocation_index) lane: u32) {
    for (var w = lane; w < gate.words; w += 64u) {
        args[w] = full[w];
    }
    if lane == 0u {
        s[9] = 0.0;
        s[10] = 0.0;
        s[11] = -1.0;
        s[12] = 0.0;
        s[13] = 0.0;
    }
}

fn not_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) == 0x7f800000u;
}

// After a check's true and recurrence residuals: counts the iterations since the last check
// and, when the solve has converged, reached its f32 floor, stalled or overflowed, closes the
// gate (every gated dispatch gets zero workgroups, so what is left of the batch is empty).
@compute @workgroup_size(64)
fn cg_check(@builtin(local_invocation_index) lane: u32) {
    let done = s[9] != 0.0;
    let bb = select(1.0, s[6], s[6] > 0.0);
    let rel2 = s[5] / bb;
    let rec2 = s[7] / bb;
    let improved = s[11] < 0.0 || rel2 < 0.9801 * s[11];
    let since = select(s[12] + f32(gate.every), 0.0, improved);
    let best = select(s[11], rel2, improved);
    let converged = rel2 <= s[8];
    let iterations = s[10] + f32(gate.every);
    let stop = converged || not_finite(rel2) || (rec2 < FLOOR_GAP2 * rel2 && iterations >= FLOOR_AFTER) || (since >= STALL && best < 1e-4 && rec2 < STALL_GAP2 * rel2) || since >= GIVE_UP;
    storageBarrier();
    if done {
        return;
    }
    if lane == 0u {
        s[10] = iterations;
        s[11] = best;
        s[12] = since;
        s[13] = select(0.0, 1.0, converged);
        s[9] = select(0.0, 1.0, stop);
    }
    if stop {
        for (var w = lane; w < gate.words; w += 64u) {
            args[w] = 0u;
        }
    }
}
