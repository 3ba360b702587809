// Direct 2-D convolution on channel-last (HWC) maps, four output channels
// per invocation. Weights are `K × C_out/4` vec4 rows with K ordered
// (ky, kx, c_in); batch norm is already folded into weight and bias.
struct Params {
    h: u32, w: u32, c_in: u32, c_out4: u32,
    oh: u32, ow: u32, k: u32, stride: u32,
    pad: u32, relu: u32, total: u32, row_threads: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> weight: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> dst: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * p.row_threads;
    if (idx >= p.total) { return; }
    let co4 = idx % p.c_out4;
    let pix = idx / p.c_out4;
    let oy = pix / p.ow;
    let ox = pix % p.ow;
    var acc = bias[co4];
    for (var ky = 0u; ky < p.k; ky++) {
        let iy = i32(oy * p.stride + ky) - i32(p.pad);
        if (iy < 0 || iy >= i32(p.h)) { continue; }
        for (var kx = 0u; kx < p.k; kx++) {
            let ix = i32(ox * p.stride + kx) - i32(p.pad);
            if (ix < 0 || ix >= i32(p.w)) { continue; }
            let sbase = (u32(iy) * p.w + u32(ix)) * p.c_in;
            let wbase = (ky * p.k + kx) * p.c_in * p.c_out4 + co4;
            for (var ci = 0u; ci < p.c_in; ci++) {
                acc += src[sbase + ci] * weight[wbase + ci * p.c_out4];
            }
        }
    }
    if (p.relu != 0u) { acc = max(acc, vec4<f32>(0.0)); }
    dst[idx] = acc;
}
