// Depthwise 2-D convolution (groups = ic = oc), direct: each thread computes XB horizontally
// adjacent outputs of one channel. The kernel width KW and stride SX are compile-time
// constants (the host substitutes them per node), so each kernel row's (XB − 1)·SX + KW inputs
// are loaded once into registers and reused by every tap. Bias and activation fused.
// CPU twin: backend::cpu::ops::conv2d.
//
// Dispatch: x = ceil(ceil(ow / XB) / WGX), y = ceil(oh / WGY), z = n · c.

const XB: u32 = 8u;
const WGX: u32 = 8u;
const WGY: u32 = 8u;
const KW: u32 = 3u;    // kernel width (= p.kw)
const SX: u32 = 1u;    // stride (= p.stride)
const SEG: u32 = (XB - 1u) * SX + KW;

@group(0) @binding(0) var<uniform> p: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;   // [c, 1, kh, kw]
@group(0) @binding(3) var<storage, read> bias: array<f32>; // [c]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WGX, WGY, 1)
fn conv2d_depthwise(@builtin(global_invocation_id) gid: vec3<u32>,
                    @builtin(workgroup_id) wid: vec3<u32>) {
    let ox0 = gid.x * XB;
    let oy = gid.y;
    // Channel and batch from the workgroup id (1 deep in z): uniform weight addresses.
    let c = wid.z % p.oc;
    let b = wid.z / p.oc;
    if ox0 >= p.ow || oy >= p.oh || b >= p.n { return; }
    var acc: array<f32, XB>;
    let bc = bias[c];
    for (var j = 0u; j < XB; j++) {
        acc[j] = bc;
    }
    let xplane = (b * p.ic + c) * p.ih;
    let wbase = c * p.kh * p.kw;
    let ix_base = i32(ox0 * p.stride) - i32(p.pad);
    for (var ky = 0u; ky < p.kh; ky++) {
        let iy = i32(oy * p.stride + ky) - i32(p.pad);
        if iy < 0 || iy >= i32(p.ih) { continue; }
        let xrow = (xplane + u32(iy)) * p.iw;
        var seg: array<f32, SEG>;
        for (var t = 0u; t < SEG; t++) {
            let ix = ix_base + i32(t);
            let v = x[xrow + u32(clamp(ix, 0, i32(p.iw) - 1))];
            seg[t] = select(0.0, v, ix >= 0 && ix < i32(p.iw));
        }
        for (var kx = 0u; kx < KW; kx++) {
            let wv = w[wbase + ky * KW + kx];
            for (var j = 0u; j < XB; j++) {
                acc[j] += wv * seg[j * SX + kx];
            }
        }
    }
    let ybase = ((b * p.oc + c) * p.oh + oy) * p.ow;
    for (var j = 0u; j < XB; j++) {
        if ox0 + j < p.ow {
            y[ybase + ox0 + j] = activate(acc[j], p.act, p.alpha);
        }
    }
}
