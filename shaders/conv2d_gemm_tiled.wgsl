// Dense and pointwise (groups = 1) 2-D convolution as an implicit GEMM tiled in workgroup
// memory: Y (oc × N) = Wᵀ (oc × K) · X̂ (K × N), N = n·oh·ow output pixels (the batch folded
// in), K = ic·KH·KW taps, X̂ the im2col of the input (never materialised: each workgroup
// gathers the part it needs). A workgroup computes a BM × BN block of Y: for every chunk of
// BK taps its threads stage the BK × BM weights and the BK × BN im2col inputs in workgroup
// memory (one vec4 per thread and slot), then each thread accumulates its TM × TN register
// block from them. A thread's output channels are the vec4 groups ty, ty + TY, …, its pixels
// the vec4 groups tx, tx + TX, …, so neighbouring threads read neighbouring vec4s of the tiles
// and write neighbouring pixels. Bias and activation fused in the epilogue.
// CPU twin: backend::cpu::ops::conv2d.
//
// Weights re-laid out on the host as [Kp, ocp] (`relayout_oc_last`, K padded with zero rows to
// a multiple of BK, oc with zeros to a multiple of BM), so weight reads need no guards.
// Dispatch: x = ceil(N / BN), y = ceil(oc / BM), z = 1; workgroup (TX, TY) threads.
// BM, BN, BK, TM, TN are the tiling constants (backend::gpu::kernels::GemmTile), KH, KW, SX
// the node's kernel and stride; the host substitutes all of them and checks that BN / 4
// divides THREADS (each thread then stages the same four pixels in every chunk, decoded once).

const BM: u32 = 64u;   // output channels per workgroup (multiple of TM)
const BN: u32 = 64u;   // output pixels per workgroup (multiple of TN)
const BK: u32 = 16u;   // taps per workgroup-memory chunk
const TM: u32 = 4u;    // output channels per thread (multiple of 4)
const TN: u32 = 4u;    // output pixels per thread (multiple of 4)
const KH: u32 = 3u;    // kernel height (= p.kh)
const KW: u32 = 3u;    // kernel width (= p.kw)
const SX: u32 = 1u;    // stride (= p.stride)
const TX: u32 = BN / TN;
const TY: u32 = BM / TM;
const THREADS: u32 = TX * TY;
const MV: u32 = TM / 4u;
const NV: u32 = TN / 4u;
const A_SLOTS: u32 = BK * BM / 4u;
const B_SLOTS: u32 = BK * BN / 4u;

@group(0) @binding(0) var<uniform> p: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;  // [Kp, ocp / 4]
@group(0) @binding(3) var<storage, read> bias: array<f32>;     // [oc]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

var<workgroup> a_tile: array<vec4<f32>, A_SLOTS>;  // [kk, oc / 4]
var<workgroup> b_tile: array<vec4<f32>, B_SLOTS>;  // [kk, pixel / 4]

@compute @workgroup_size(TX, TY, 1)
fn conv2d_gemm_tiled(@builtin(local_invocation_id) lid: vec3<u32>,
                     @builtin(local_invocation_index) li: u32,
                     @builtin(workgroup_id) wid: vec3<u32>) {
    let ohw = p.oh * p.ow;
    let npix = p.n * ohw;
    let taps = p.ic * KH * KW;
    let p0 = wid.x * BN;
    let oc0 = wid.y * BM;
    let ocv_total = ((p.oc + BM - 1u) / BM) * (BM / 4u);

    // The four pixels this thread stages in every chunk: column group li % (BN / 4).
    let pv = li % (BN / 4u);
    let kk0 = li / (BN / 4u);
    var in_base: array<u32, 4>;
    var iy0: array<i32, 4>;
    var ix0: array<i32, 4>;
    var live: array<bool, 4>;
    for (var l = 0u; l < 4u; l++) {
        let q = p0 + 4u * pv + l;
        live[l] = q < npix;
        let qc = min(q, npix - 1u);
        let b = qc / ohw;
        let r = qc % ohw;
        in_base[l] = b * p.ic * p.ih * p.iw;
        iy0[l] = i32((r / p.ow) * SX) - i32(p.pad);
        ix0[l] = i32((r % p.ow) * SX) - i32(p.pad);
    }

    var acc: array<vec4<f32>, TM * NV>;
    for (var k = 0u; k < TM * NV; k++) {
        acc[k] = vec4<f32>(0.0);
    }
    for (var k0 = 0u; k0 < taps; k0 += BK) {
        for (var s = li; s < A_SLOTS; s += THREADS) {
            let kk = s / (BM / 4u);
            a_tile[s] = w[(k0 + kk) * ocv_total + oc0 / 4u + s % (BM / 4u)];
        }
        for (var s = kk0; s < BK; s += THREADS / (BN / 4u)) {
            let k = k0 + s;
            let ci = k / (KH * KW);
            let ky = i32((k / KW) % KH);
            let kx = i32(k % KW);
            var v = vec4<f32>(0.0);
            for (var l = 0u; l < 4u; l++) {
                let iy = iy0[l] + ky;
                let ix = ix0[l] + kx;
                let ok = live[l] && k < taps && iy >= 0 && iy < i32(p.ih) && ix >= 0
                    && ix < i32(p.iw);
                let e = in_base[l] + (ci * p.ih + u32(iy)) * p.iw + u32(ix);
                v[l] = select(0.0, x[select(0u, e, ok)], ok);
            }
            b_tile[s * (BN / 4u) + pv] = v;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < BK; kk++) {
            var a: array<vec4<f32>, MV>;
            for (var u = 0u; u < MV; u++) {
                a[u] = a_tile[kk * (BM / 4u) + u * TY + lid.y];
            }
            var bv: array<vec4<f32>, NV>;
            for (var v = 0u; v < NV; v++) {
                bv[v] = b_tile[kk * (BN / 4u) + v * TX + lid.x];
            }
            for (var u = 0u; u < MV; u++) {
                for (var l = 0u; l < 4u; l++) {
                    for (var v = 0u; v < NV; v++) {
                        acc[(4u * u + l) * NV + v] += a[u][l] * bv[v];
                    }
                }
            }
        }
        workgroupBarrier();
    }
    for (var v = 0u; v < NV; v++) {
        for (var j = 0u; j < 4u; j++) {
            let q = p0 + 4u * (v * TX + lid.x) + j;
            if q >= npix { continue; }
            let b = q / ohw;
            let r = q % ohw;
            for (var u = 0u; u < MV; u++) {
                for (var l = 0u; l < 4u; l++) {
                    let o = oc0 + 4u * (u * TY + lid.y) + l;
                    if o < p.oc {
                        let val = acc[(4u * u + l) * NV + v][j] + bias[o];
                        y[(b * p.oc + o) * ohw + r] = activate(val, p.act, p.alpha);
                    }
                }
            }
        }
    }
}
