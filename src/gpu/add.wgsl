// `dst += src`, elementwise.
struct Params { total: u32, row_threads: u32, _p0: u32, _p1: u32 }
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * p.row_threads;
    if (idx >= p.total) { return; }
    dst[idx] = dst[idx] + src[idx];
}
