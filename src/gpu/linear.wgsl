// `y = relu?(x · W + b)`: x is n × n_in, W is n_in × n_out (row-major,
// batch norm folded), 16 × 16 output tiles through workgroup memory.
struct Params { n: u32, n_in: u32, n_out: u32, relu: u32 }
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;
@group(0) @binding(3) var<storage, read> b: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

var<workgroup> ta: array<f32, 256>;
var<workgroup> tb: array<f32, 256>;

@compute @workgroup_size(16, 16)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let r = wid.y * 16u + lid.y;
    let c = wid.x * 16u + lid.x;
    var acc = 0.0;
    for (var k0 = 0u; k0 < p.n_in; k0 += 16u) {
        var va = 0.0;
        if (r < p.n && k0 + lid.x < p.n_in) { va = x[r * p.n_in + k0 + lid.x]; }
        ta[lid.y * 16u + lid.x] = va;
        var vb = 0.0;
        if (k0 + lid.y < p.n_in && c < p.n_out) { vb = w[(k0 + lid.y) * p.n_out + c]; }
        tb[lid.y * 16u + lid.x] = vb;
        workgroupBarrier();
        for (var kk = 0u; kk < 16u; kk++) {
            acc += ta[lid.y * 16u + kk] * tb[kk * 16u + lid.x];
        }
        workgroupBarrier();
    }
    if (r < p.n && c < p.n_out) {
        var v = acc + b[c];
        if (p.relu != 0u) { v = max(v, 0.0); }
        y[r * p.n_out + c] = v;
    }
}
