// Dense (groups = 1) 2-D convolution, register-blocked: each thread computes OCB output
// channels × XB horizontally adjacent output pixels, reading OCB weights as vec4s from a
// weight tensor re-laid out on the host as [ic, kh, kw, oc_padded] (oc padded to OCB).
// The kernel width KW and horizontal stride SX are compile-time constants (one pipeline per
// pair), so the row segment a thread needs for one kernel row, (XB − 1)·SX + KW inputs, is
// loaded once into registers and every tap reads it at a constant index. Bias and activation
// fused in the epilogue. Used for the 3×3 / 5×5 convs. CPU twin: backend::cpu::ops::conv2d.
//
// Dispatch: x = ceil(ceil(ow / XB) / WGX), y = ceil(oh / WGY), z = n · ceil(oc / OCB).
// OCB, XB, WGX, WGY are the tiling constants (backend::gpu::kernels::Tiling), KW and SX the
// node's kernel width and stride; the host substitutes all of them.

const OCB: u32 = 8u;   // output channels per thread (multiple of 4)
const XB: u32 = 4u;    // output pixels per thread along x
const WGX: u32 = 8u;
const WGY: u32 = 8u;
const KW: u32 = 3u;    // kernel width (= p.kw)
const SX: u32 = 1u;    // stride (= p.stride)
const OCV: u32 = OCB / 4u;
const SEG: u32 = (XB - 1u) * SX + KW;

@group(0) @binding(0) var<uniform> p: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;  // [ic, kh, kw, ocp / 4]
@group(0) @binding(3) var<storage, read> bias: array<f32>;     // [oc]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WGX, WGY, 1)
fn conv2d_dense(@builtin(global_invocation_id) gid: vec3<u32>,
                @builtin(workgroup_id) wid: vec3<u32>) {
    let ox0 = gid.x * XB;
    let oy = gid.y;
    // Batch and channel block come from the workgroup id (the workgroup is 1 deep in z), so
    // the compiler sees the weight addresses as uniform and issues scalar loads, not gathers.
    let ocb_count = (p.oc + OCB - 1u) / OCB;
    let b = wid.z / ocb_count;
    let oc0 = (wid.z % ocb_count) * OCB;
    if ox0 >= p.ow || oy >= p.oh || b >= p.n { return; }
    let ocv_total = (ocb_count * OCB) / 4u;
    let vbase = oc0 / 4u;

    var acc: array<vec4<f32>, XB * OCV>;
    for (var k = 0u; k < XB * OCV; k++) {
        acc[k] = vec4<f32>(0.0);
    }
    let ix_base = i32(ox0 * p.stride) - i32(p.pad);
    for (var ci = 0u; ci < p.ic; ci++) {
        let xplane = (b * p.ic + ci) * p.ih;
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
            let wrow = (ci * p.kh + ky) * KW;
            for (var kx = 0u; kx < KW; kx++) {
                let wi = (wrow + kx) * ocv_total + vbase;
                for (var q = 0u; q < OCV; q++) {
                    let wq = w[wi + q];
                    for (var j = 0u; j < XB; j++) {
                        acc[j * OCV + q] += wq * seg[j * SX + kx];
                    }
                }
            }
        }
    }
    for (var q = 0u; q < OCV; q++) {
        for (var l = 0u; l < 4u; l++) {
            let o = oc0 + 4u * q + l;
            if o >= p.oc { continue; }
            let bo = bias[o];
            let ybase = ((b * p.oc + o) * p.oh + oy) * p.ow;
            for (var j = 0u; j < XB; j++) {
                if ox0 + j < p.ow {
                    y[ybase + ox0 + j] = activate(acc[j * OCV + q][l] + bo, p.act, p.alpha);
                }
            }
        }
    }
}
