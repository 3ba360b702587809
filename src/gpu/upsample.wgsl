// `dst += bilinear(src)` with PyTorch's align_corners = False rule: source
// coordinate (d + 0.5) · in/out − 0.5, clamped at 0, far neighbour clamped
// to the last pixel. Channel-last maps with equal channel counts.
struct Params { sh: u32, sw: u32, dh: u32, dw: u32, c: u32, total: u32, row_threads: u32, _p0: u32 }
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

fn tap(d: u32, n_in: u32, n_out: u32) -> vec3<f32> {
    let scale = f32(n_in) / f32(n_out);
    let s = max((f32(d) + 0.5) * scale - 0.5, 0.0);
    let i0 = min(u32(s), n_in - 1u);
    var i1 = i0;
    if (i0 < n_in - 1u) { i1 = i0 + 1u; }
    return vec3<f32>(f32(i0), f32(i1), s - f32(i0));
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * p.row_threads;
    if (idx >= p.total) { return; }
    let ch = idx % p.c;
    let pix = idx / p.c;
    let y = pix / p.dw;
    let x = pix % p.dw;
    let ty = tap(y, p.sh, p.dh);
    let tx = tap(x, p.sw, p.dw);
    let y0 = u32(ty.x); let y1 = u32(ty.y); let ly = ty.z; let hy = 1.0 - ly;
    let x0 = u32(tx.x); let x1 = u32(tx.y); let lx = tx.z; let hx = 1.0 - lx;
    let a = src[(y0 * p.sw + x0) * p.c + ch];
    let b = src[(y0 * p.sw + x1) * p.c + ch];
    let d = src[(y1 * p.sw + x0) * p.c + ch];
    let e = src[(y1 * p.sw + x1) * p.c + ch];
    dst[idx] = dst[idx] + (hy * (hx * a + lx * b) + ly * (hx * d + lx * e));
}
