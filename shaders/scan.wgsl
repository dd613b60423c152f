// Exclusive prefix sums of u32 counts; out[n] is the total. Integers only, so every result is
// exact and deterministic whatever order the workgroups run in. CPU twins:
// gpu::contact_twins (exclusive_scan, scan_tile_sums, scan_tiles).
//
// Up to one tile of counts, `exclusive_scan` alone in one workgroup. Beyond it
// (gpu::ops::scan), three passes so no workgroup walks more than a tile: `scan_tile_sums`
// sums each tile of TILE counts (one workgroup per tile, coalesced loads), `exclusive_scan`
// scans those sums, and `scan_tiles` scans each tile from its offset.
// A single workgroup over all counts runs on one compute unit, each lane walking n/256 of
// them (pipe-10k's cover: 2.7M elements twice per step). On lavapipe, whose workgroups run on
// CPU threads and pay most for barriers, 2.75M counts take 57 ms this way against 50 ms in
// one workgroup (2 cores); tiles of 2,048 with a 16-barrier Hillis–Steele scan took 162 ms.

struct ScanDims {
    n: u32,
    tiles: u32,
    pad0: u32,
    pad1: u32,
}

const LANES: u32 = 256u;
const PER_LANE: u32 = 32u;
const TILE: u32 = 8192u;

@group(0) @binding(0) var<uniform> dims: ScanDims;
@group(0) @binding(1) var<storage, read> counts: array<u32>;
@group(0) @binding(2) var<storage, read_write> offsets: array<u32>;
// Per tile its sum (scan_tile_sums), and per tile its offset with the total after them.
@group(0) @binding(3) var<storage, read_write> tile_sums: array<u32>;
@group(0) @binding(4) var<storage, read> tile_offsets: array<u32>;

var<workgroup> totals: array<u32, 256>;
// Per run of 16 totals, the sum of the runs before it.
var<workgroup> carry: array<u32, 16>;

// totals[0..256] becomes its inclusive prefix sum, in two levels of 16 so that it takes four
// barriers (a barrier is what a software adapter pays most for) and 30 serial additions.
fn scan_totals(lane: u32) {
    workgroupBarrier();
    if (lane < 16u) {
        for (var i = lane * 16u + 1u; i < lane * 16u + 16u; i = i + 1u) {
            totals[i] = totals[i] + totals[i - 1u];
        }
    }
    workgroupBarrier();
    if (lane == 0u) {
        carry[0] = 0u;
        for (var g = 1u; g < 16u; g = g + 1u) {
            carry[g] = carry[g - 1u] + totals[g * 16u - 1u];
        }
    }
    workgroupBarrier();
    totals[lane] = totals[lane] + carry[lane / 16u];
    workgroupBarrier();
}

// Each lane's counts[start..end] (consecutive runs, in lane order) get their exclusive sums
// from `base`; returns the sum of all the lanes' runs.
fn scan_runs(lane: u32, start: u32, end: u32, base: u32) -> u32 {
    var s = 0u;
    for (var i = start; i < end; i = i + 1u) {
        s = s + counts[i];
    }
    totals[lane] = s;
    scan_totals(lane);
    var run = base;
    if (lane > 0u) {
        run = run + totals[lane - 1u];
    }
    for (var i = start; i < end; i = i + 1u) {
        offsets[i] = run;
        run = run + counts[i];
    }
    return totals[255];
}

@compute @workgroup_size(256)
fn exclusive_scan(@builtin(local_invocation_id) l: vec3<u32>) {
    let per = (dims.n + 255u) / 256u;
    let start = min(l.x * per, dims.n);
    let total = scan_runs(l.x, start, min(start + per, dims.n), 0u);
    if (l.x == 255u) {
        offsets[dims.n] = total;
    }
}

// One workgroup per tile: the sum of its counts.
@compute @workgroup_size(256)
fn scan_tile_sums(@builtin(local_invocation_id) l: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let t = wg.x + wg.y * w.x;
    if (t >= dims.tiles) {
        return;
    }
    var s = 0u;
    for (var j = 0u; j < PER_LANE; j = j + 1u) {
        let i = t * TILE + j * LANES + l.x;
        if (i < dims.n) {
            s = s + counts[i];
        }
    }
    totals[l.x] = s;
    scan_totals(l.x);
    if (l.x == 255u) {
        tile_sums[t] = totals[255];
    }
}

// One workgroup per tile: its exclusive sums from the tile's offset, each lane over its own
// PER_LANE consecutive counts (a warp's loads and stores span one contiguous stretch).
@compute @workgroup_size(256)
fn scan_tiles(@builtin(local_invocation_id) l: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) w: vec3<u32>) {
    let t = wg.x + wg.y * w.x;
    if (t >= dims.tiles) {
        return;
    }
    let first = t * TILE + l.x * PER_LANE;
    scan_runs(l.x, first, min(first + PER_LANE, dims.n), tile_offsets[t]);
    if (t == 0u && l.x == 0u) {
        offsets[dims.n] = tile_offsets[dims.tiles];
    }
}
