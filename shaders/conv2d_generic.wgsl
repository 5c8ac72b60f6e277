// Generic 2-D convolution (PyTorch cross-correlation, zero padding, any stride, groups and
// dilation: tap (ky, kx) reads input (oy·stride + ky·dil − pad, ox·stride + kx·dil − pad)),
// bias and fused activation; one thread per output element, 2-D dispatch.
// The fallback for shapes the fast paths (conv2d_dense, conv2d_pointwise, conv2d_depthwise)
// do not cover, e.g. grouped convs that are not depthwise, and every dilated conv.
// CPU twin: backend::cpu::ops::conv2d.

@group(0) @binding(0) var<uniform> p: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;   // [oc, icg, kh, kw]
@group(0) @binding(3) var<storage, read> bias: array<f32>; // [oc]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn conv2d_generic(@builtin(global_invocation_id) gid: vec3<u32>,
                  @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= p.n * p.oc * p.oh * p.ow { return; }
    let ox = i % p.ow;
    let oy = (i / p.ow) % p.oh;
    let o = (i / (p.ow * p.oh)) % p.oc;
    let b = i / (p.ow * p.oh * p.oc);
    let g = o / p.ocg;
    var acc = bias[o];
    for (var cl = 0u; cl < p.icg; cl++) {
        let ci = g * p.icg + cl;
        let xplane = (b * p.ic + ci) * p.ih;
        let wbase = (o * p.icg + cl) * p.kh * p.kw;
        for (var ky = 0u; ky < p.kh; ky++) {
            let iy = i32(oy * p.stride + ky * p.dil) - i32(p.pad);
            if iy < 0 || iy >= i32(p.ih) { continue; }
            let xrow = (xplane + u32(iy)) * p.iw;
            for (var kx = 0u; kx < p.kw; kx++) {
                let ix = i32(ox * p.stride + kx * p.dil) - i32(p.pad);
                if ix < 0 || ix >= i32(p.iw) { continue; }
                acc += w[wbase + ky * p.kw + kx] * x[xrow + u32(ix)];
            }
        }
    }
    y[i] = activate(acc, p.act, p.alpha);
}
