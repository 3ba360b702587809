// Coarse dual softmax, streamed: workgroup (x, y) holds 64 rows of X (one per
// invocation, in registers) and walks column chunk y of Y (`chunk` rows of Y) in
// tiles of 64 rows staged in workgroup memory, so no similarity is ever stored.
// Descriptors are 64-d. Per row i and chunk c, at o = c · n + i:
// `lse`: out_f[o] = max_j S, out_g[o] = Σ_j exp(S − max) over the chunk (f32);
// `argmax`: out_f[o] = max_j (S − half[j]), out_u[o] = its j (lowest on ties).
// The CPU merges the chunks.
struct Params { n: u32, m: u32, chunk: u32, _p0: u32 }
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> xs: array<f32>;
@group(0) @binding(2) var<storage, read> ys: array<f32>;
@group(0) @binding(3) var<storage, read> halves: array<f32>;
@group(0) @binding(4) var<storage, read_write> out_f: array<f32>;
@group(0) @binding(5) var<storage, read_write> out_u: array<u32>;
@group(0) @binding(6) var<storage, read_write> out_g: array<f32>;

const D: u32 = 64u;
const T: u32 = 64u;
var<workgroup> tile: array<f32, 4096>;
var<workgroup> tile_half: array<f32, 64>;

// e^x for x ≤ 0, 0 below −87 (f32 underflow). Computed here (Cody–Waite
// reduction, degree-7 Taylor polynomial, relative error ≤ 2e-7) rather than by the
// driver's exp(), whose precision WGSL leaves to the implementation.
fn exp_nonpositive(x: f32) -> f32 {
    if (x < -87.0) { return 0.0; }
    let k = round(x * 1.4426950408889634);
    let r = (x - k * 0.693145751953125) - k * 1.428606765330187e-6;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (0.16666667 + r * (0.041666668
        + r * (0.008333334 + r * (0.0013888889 + r * 0.0001984127))))));
    return ldexp(p, i32(k));
}



fn load_tile(j0: u32, t: u32) {
    let limit = p.m * D;
    for (var e = 0u; e < T; e++) {
        let k = e * T + t;
        var v = 0.0;
        if (j0 * D + k < limit) { v = ys[j0 * D + k]; }
        tile[k] = v;
    }
}

@compute @workgroup_size(64)
fn lse(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let i = wid.x * T + lid.x;
    let j_begin = wid.y * p.chunk;
    let j_end = min(j_begin + p.chunk, p.m);
    let o = wid.y * p.n + i;
    var a: array<f32, 64>;
    if (i < p.n) { for (var d = 0u; d < D; d++) { a[d] = xs[i * D + d]; } }
    var mx = -3.0e38;
    var s = 0.0;
    for (var j0 = j_begin; j0 < j_end; j0 += T) {
        load_tile(j0, lid.x);
        workgroupBarrier();
        let cnt = min(T, j_end - j0);
        for (var jj = 0u; jj < cnt; jj++) {
            var sd = 0.0;
            for (var d = 0u; d < D; d++) { sd += a[d] * tile[jj * D + d]; }
            if (sd > mx) {
                s = s * exp_nonpositive(mx - sd) + 1.0;
                mx = sd;
            } else {
                s += exp_nonpositive(sd - mx);
            }
        }
        workgroupBarrier();
    }
    if (i < p.n) {
        out_f[o] = mx;
        out_g[o] = s;
    }
}

@compute @workgroup_size(64)
fn argmax(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let i = wid.x * T + lid.x;
    let j_begin = wid.y * p.chunk;
    let j_end = min(j_begin + p.chunk, p.m);
    let o = wid.y * p.n + i;
    var a: array<f32, 64>;
    if (i < p.n) { for (var d = 0u; d < D; d++) { a[d] = xs[i * D + d]; } }
    var best = -3.0e38;
    var best_j = 0u;
    for (var j0 = j_begin; j0 < j_end; j0 += T) {
        load_tile(j0, lid.x);
        var hv = 0.0;
        if (j0 + lid.x < p.m) { hv = halves[j0 + lid.x]; }
        tile_half[lid.x] = hv;
        workgroupBarrier();
        let cnt = min(T, j_end - j0);
        for (var jj = 0u; jj < cnt; jj++) {
            var sd = 0.0;
            for (var d = 0u; d < D; d++) { sd += a[d] * tile[jj * D + d]; }
            let v = sd - tile_half[jj];
            if (v > best) {
                best = v;
                best_j = j0 + jj;
            }
        }
        workgroupBarrier();
    }
    if (i < p.n) {
        out_f[o] = best;
        out_u[o] = best_j;
    }
}
