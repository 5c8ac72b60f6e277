// Transposed 2-D convolution (PyTorch nn.ConvTranspose2d, groups = 1) as a gather: output
// (o, y, x) sums in[i, iy, ix] · w[i, o, ky, kx] over iy·s − pad + ky = y (same for x).
// Bias and activation fused; one thread per output element, 2-D dispatch.
// CPU twin: backend::cpu::ops::conv_transpose2d.
// Why not conv2d_generic.wgsl with an input dilation (a transposed conv is a conv over the
// input with s − 1 zeros between pixels, a flipped kernel and padding k − 1 − pad): it would
// need the weights flipped and re-laid out to [oc, ic, kh, kw], and it sums channel-outer,
// tap-inner, where this kernel sums tap-outer, channel-inner with the stride test once per tap;
// the order changes the f32 rounding of every output. The two share the uniform block
// (conv_params.wgsl) and the activation (activate.wgsl) preludes.

@group(0) @binding(0) var<uniform> p: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;   // [ic, oc, kh, kw]
@group(0) @binding(3) var<storage, read> bias: array<f32>; // [oc]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn conv_transpose2d(@builtin(global_invocation_id) gid: vec3<u32>,
                    @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.n * p.oc * p.oh * p.ow { return; }
    let ox = i % p.ow;
    let oy = (i / p.ow) % p.oh;
    let o = (i / (p.ow * p.oh)) % p.oc;
    let b = i / (p.ow * p.oh * p.oc);
    var acc = bias[o];
    for (var ky = 0u; ky < p.kh; ky++) {
        let ty = i32(oy + p.pad) - i32(ky);
        if ty < 0 || ty % i32(p.stride) != 0 { continue; }
        let iy = u32(ty) / p.stride;
        if iy >= p.ih { continue; }
        for (var kx = 0u; kx < p.kw; kx++) {
            let tx = i32(ox + p.pad) - i32(kx);
            if tx < 0 || tx % i32(p.stride) != 0 { continue; }
            let ix = u32(tx) / p.stride;
            if ix >= p.iw { continue; }
            for (var ci = 0u; ci < p.ic; ci++) {
                let xv = x[((b * p.ic + ci) * p.ih + iy) * p.iw + ix];
                let wv = w[((ci * p.oc + o) * p.kh + ky) * p.kw + kx];
                acc += xv * wv;
            }
        }
    }
    y[i] = activate(acc, p.act, p.alpha);
}
