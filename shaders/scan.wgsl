// Exclusive prefix sum of u32 counts in one workgroup: each lane sums a contiguous chunk, a
// Hillis–Steele scan over the 256 chunk totals gives each chunk its offset, and the lanes then
// write their chunk. out[n] is the total. Integers only, so the result is exact and
// deterministic. CPU twin: gpu::contact_twins::exclusive_scan.

struct ScanDims {
    n: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> dims: ScanDims;
@group(0) @binding(1) var<storage, read> counts: array<u32>;
@group(0) @binding(2) var<storage, read_write> offsets: array<u32>;

var<workgroup> totals: array<u32, 256>;

@compute @workgroup_size(256)
fn exclusive_scan(@builtin(local_invocation_id) l: vec3<u32>) {
    let per = (dims.n + 255u) / 256u;
    let start = min(l.x * per, dims.n);
    let end = min(start + per, dims.n);
    var s = 0u;
    for (var i = start; i < end; i = i + 1u) {
        s = s + counts[i];
    }
    totals[l.x] = s;
    workgroupBarrier();
    for (var off = 1u; off < 256u; off = off << 1u) {
        var add = 0u;
        if (l.x >= off) {
            add = totals[l.x - off];
        }
        workgroupBarrier();
        totals[l.x] = totals[l.x] + add;
        workgroupBarrier();
    }
    var run = 0u;
    if (l.x > 0u) {
        run = totals[l.x - 1u];
    }
    for (var i = start; i < end; i = i + 1u) {
        offsets[i] = run;
        run = run + counts[i];
    }
    if (l.x == 255u) {
        offsets[dims.n] = totals[255];
    }
}
