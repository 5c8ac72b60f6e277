// Dense (groups = 1) 2-D convolution, register-blocked like conv2d_dense.wgsl (OCB output
// channels × XB adjacent output pixels per thread, weights as vec4s of OCB channels laid out
// [ic, kh, kw, oc_padded]), with its input and weights read as texels (conv_texels.wgsl). The
// input width is a multiple of 4 and XB a multiple of 4, so a thread's row segment of
// (XB − 1)·SX + KW inputs starts at a fixed offset LEAD in its first texel and takes NT fetches.
// Bias and activation fused. CPU twin: backend::cpu::ops::conv2d.
//
// Dispatch: x = ceil(ceil(ow / XB) / WGX), y = ceil(oh / WGY), z = n · ceil(oc / OCB).
// OCB, XB, WGX, WGY are the tiling constants (backend::gpu::kernels::Tiling), KW, SX and PAD
// the node's kernel width, stride and padding; the host substitutes all of them.

const OCB: u32 = 8u;   // output channels per thread (multiple of 4)
const XB: u32 = 4u;    // output pixels per thread along x (multiple of 4)
const WGX: u32 = 8u;
const WGY: u32 = 8u;
const KW: u32 = 3u;    // kernel width (= p.kw)
const SX: u32 = 1u;    // stride (= p.stride)
const PAD: u32 = 1u;   // padding (= p.pad)
const OCV: u32 = OCB / 4u;
const SEG: u32 = (XB - 1u) * SX + KW;
// Whole texels left of the segment's first output column, the segment's offset in the first
// texel fetched, and the fetches per segment.
const PADT: u32 = (PAD + 3u) / 4u;
const LEAD: u32 = PADT * 4u - PAD;
const NT: u32 = (LEAD + SEG + 3u) / 4u;

@group(0) @binding(0) var<uniform> p: ConvParams;
@group(0) @binding(3) var<storage, read> bias: array<f32>;     // [oc]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WGX, WGY, 1)
fn conv2d_dense_texel(@builtin(global_invocation_id) gid: vec3<u32>,
                      @builtin(workgroup_id) wid: vec3<u32>) {
    let ox0 = gid.x * XB;
    let oy = gid.y;
    // Batch and channel block from the workgroup id (1 deep in z): uniform weight addresses.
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
    // Whether the segment's column is inside the image (not in the padding).
    let ix_base = i32(ox0 * SX) - i32(PAD);
    var inside: array<bool, SEG>;
    for (var k = 0u; k < SEG; k++) {
        let ix = ix_base + i32(k);
        inside[k] = ix >= 0 && ix < i32(p.iw);
    }
    for (var ci = 0u; ci < p.ic; ci++) {
        let xplane = (b * p.ic + ci) * p.ih;
        for (var ky = 0u; ky < p.kh; ky++) {
            let iy = i32(oy * p.stride + ky) - i32(p.pad);
            if iy < 0 || iy >= i32(p.ih) { continue; }
            // The texel holding column ox0·SX of the row, less PADT (the row starts a texel).
            let t0 = i32(((xplane + u32(iy)) * p.iw + ox0 * SX) / 4u) - i32(PADT);
            var v: array<vec4<f32>, NT>;
            for (var t = 0u; t < NT; t++) {
                v[t] = x_texel(u32(max(t0 + i32(t), 0)));
            }
            var seg: array<f32, SEG>;
            for (var k = 0u; k < SEG; k++) {
                let e = LEAD + k;
                seg[k] = select(0.0, v[e / 4u][e % 4u], inside[k]);
            }
            let wrow = (ci * p.kh + ky) * KW;
            for (var kx = 0u; kx < KW; kx++) {
                let wi = (wrow + kx) * ocv_total + vbase;
                for (var q = 0u; q < OCV; q++) {
                    let wq = w_texel(wi + q);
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
