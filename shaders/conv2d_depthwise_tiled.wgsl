// Depthwise 2-D convolution (groups = ic = oc) with its input tile in workgroup memory: a
// workgroup computes a TW × TH block of one channel's outputs. Its threads first stage the
// block's input window, halo and zero padding included ((TW − 1)·SX + KW by (TH − 1)·SX + KH
// values), in workgroup memory, each reading the global input about once; then every thread
// computes XB × YB adjacent outputs from it: each window row it needs is read once into
// registers and serves every kernel row and output row that uses it. The channel's KH·KW
// weights are held in registers. Bias and activation fused. CPU twin: backend::cpu::ops::conv2d.
//
// Dispatch: x = ceil(ow / TW), y = ceil(oh / TH), z = n · c; workgroup (WGX, WGY) threads.
// WGX, WGY, XB, YB are the tiling constants (backend::gpu::kernels::DepthwiseTile), KH, KW,
// SX the node's kernel and stride; the host substitutes them and checks the window against
// the device's workgroup-memory limit.

const WGX: u32 = 8u;
const WGY: u32 = 8u;
const XB: u32 = 4u;    // outputs per thread along x
const YB: u32 = 2u;    // outputs per thread along y
const KH: u32 = 3u;    // kernel height (= p.kh)
const KW: u32 = 3u;    // kernel width (= p.kw)
const SX: u32 = 1u;    // stride (= p.stride)
const TW: u32 = WGX * XB;
const TH: u32 = WGY * YB;
const WIN_W: u32 = (TW - 1u) * SX + KW;
const WIN_H: u32 = (TH - 1u) * SX + KH;
const SEG: u32 = (XB - 1u) * SX + KW;
const ROWS: u32 = (YB - 1u) * SX + KH;

@group(0) @binding(0) var<uniform> p: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;   // [c, 1, kh, kw]
@group(0) @binding(3) var<storage, read> bias: array<f32>; // [c]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

var<workgroup> window: array<f32, WIN_W * WIN_H>;

@compute @workgroup_size(WGX, WGY, 1)
fn conv2d_depthwise_tiled(@builtin(local_invocation_id) lid: vec3<u32>,
                          @builtin(local_invocation_index) li: u32,
                          @builtin(workgroup_id) wid: vec3<u32>) {
    // Channel and batch from the workgroup id: uniform weight addresses.
    let c = wid.z % p.oc;
    let b = wid.z / p.oc;
    let ox_t = wid.x * TW;
    let oy_t = wid.y * TH;
    let iy_t = i32(oy_t * SX) - i32(p.pad);
    let ix_t = i32(ox_t * SX) - i32(p.pad);
    let plane = (b * p.ic + c) * p.ih * p.iw;
    for (var e = li; e < WIN_W * WIN_H; e += WGX * WGY) {
        let iy = iy_t + i32(e / WIN_W);
        let ix = ix_t + i32(e % WIN_W);
        let ok = iy >= 0 && iy < i32(p.ih) && ix >= 0 && ix < i32(p.iw);
        let g = plane + u32(iy) * p.iw + u32(ix);
        window[e] = select(0.0, x[select(0u, g, ok)], ok);
    }
    workgroupBarrier();

    var wk: array<f32, KH * KW>;
    let wbase = c * KH * KW;
    for (var t = 0u; t < KH * KW; t++) {
        wk[t] = w[wbase + t];
    }
    let bc = bias[c];
    var acc: array<f32, XB * YB>;
    for (var k = 0u; k < XB * YB; k++) {
        acc[k] = bc;
    }
    let col0 = lid.x * XB * SX;
    let row0 = lid.y * YB * SX;
    for (var r = 0u; r < ROWS; r++) {
        var seg: array<f32, SEG>;
        let base = (row0 + r) * WIN_W + col0;
        for (var t = 0u; t < SEG; t++) {
            seg[t] = window[base + t];
        }
        for (var j = 0u; j < YB; j++) {
            // Window row r is kernel row r − j·SX of output row j.
            let ky = i32(r) - i32(j * SX);
            if ky < 0 || ky >= i32(KH) { continue; }
            for (var kx = 0u; kx < KW; kx++) {
                let wv = wk[u32(ky) * KW + kx];
                for (var q = 0u; q < XB; q++) {
                    acc[j * XB + q] += wv * seg[q * SX + kx];
                }
            }
        }
    }
    let ox0 = ox_t + lid.x * XB;
    let oy0 = oy_t + lid.y * YB;
    for (var j = 0u; j < YB; j++) {
        let oy = oy0 + j;
        if oy >= p.oh { break; }
        let ybase = ((b * p.oc + c) * p.oh + oy) * p.ow;
        for (var q = 0u; q < XB; q++) {
            if ox0 + q < p.ow {
                y[ybase + ox0 + q] = activate(acc[j * XB + q], p.act, p.alpha);
            }
        }
    }
}
