// `AvgPool2d(f, stride = f)` (floor mode) on a single-channel map.
struct Params { h: u32, w: u32, f: u32, ow: u32, total: u32, row_threads: u32, _p0: u32, _p1: u32 }
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * p.row_threads;
    if (idx >= p.total) { return; }
    let oy = idx / p.ow;
    let ox = idx % p.ow;
    var s = 0.0;
    for (var dy = 0u; dy < p.f; dy++) {
        let base = (oy * p.f + dy) * p.w + ox * p.f;
        for (var dx = 0u; dx < p.f; dx++) { s += src[base + dx]; }
    }
    dst[idx] = s / f32(p.f * p.f);
}
