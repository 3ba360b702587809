// Coarse dual softmax, streamed: each workgroup holds 64 rows of X (one per
// invocation, in registers) and walks Y in tiles of 64 rows staged in
// workgroup memory, so no similarity is ever stored. Descriptors are 64-d.
// `lse`: out[i] = ln Σ_j exp <x_i, y_j> (online maximum, f32).
// `argmax`: out[i] = argmax_j (<x_i, y_j> − half[j]), lowest j on ties.
struct Params { n: u32, m: u32, _p0: u32, _p1: u32 }
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> xs: array<f32>;
@group(0) @binding(2) var<storage, read> ys: array<f32>;
@group(0) @binding(3) var<storage, read> halves: array<f32>;
@group(0) @binding(4) var<storage, read_write> out_f: array<f32>;
@group(0) @binding(5) var<storage, read_write> out_u: array<u32>;

const D: u32 = 64u;
const T: u32 = 64u;
var<workgroup> tile: array<f32, 4096>;
var<workgroup> tile_half: array<f32, 64>;

fn row_index(lid: vec3<u32>, wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return (wid.x + wid.y * nwg.x) * T + lid.x;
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
fn lse(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>,
       @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = row_index(lid, wid, nwg);
    var a: array<f32, 64>;
    if (i < p.n) { for (var d = 0u; d < D; d++) { a[d] = xs[i * D + d]; } }
    var mx = -3.0e38;
    var s = 0.0;
    for (var j0 = 0u; j0 < p.m; j0 += T) {
        load_tile(j0, lid.x);
        workgroupBarrier();
        let cnt = min(T, p.m - j0);
        for (var jj = 0u; jj < cnt; jj++) {
            var sd = 0.0;
            for (var d = 0u; d < D; d++) { sd += a[d] * tile[jj * D + d]; }
            if (sd > mx) {
                s = s * exp(mx - sd) + 1.0;
                mx = sd;
            } else {
                s += exp(sd - mx);
            }
        }
        workgroupBarrier();
    }
    if (i < p.n) { out_f[i] = mx + log(s); }
}

@compute @workgroup_size(64)
fn argmax(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>,
          @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = row_index(lid, wid, nwg);
    var a: array<f32, 64>;
    if (i < p.n) { for (var d = 0u; d < D; d++) { a[d] = xs[i * D + d]; } }
    var best = -3.0e38;
    var best_j = 0u;
    for (var j0 = 0u; j0 < p.m; j0 += T) {
        load_tile(j0, lid.x);
        var hv = 0.0;
        if (j0 + lid.x < p.m) { hv = halves[j0 + lid.x]; }
        tile_half[lid.x] = hv;
        workgroupBarrier();
        let cnt = min(T, p.m - j0);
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
    if (i < p.n) { out_u[i] = best_j; }
}
