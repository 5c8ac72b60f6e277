// Depthwise 3×3 stride-1 padding-1 convolution (groups = ic = oc), unrolled like
// conv2d_depthwise3x3.wgsl (an 8 × 4 block of one channel's outputs per thread, eight vec4
// accumulators, no arrays or loops), with its input and weights read as texels
// (conv_texels.wgsl) and its outputs written as vec4s. The width is a multiple of 4, so an
// input row's ten values for the block, columns ox0 − 1 … ox0 + 8, are in four texels. The
// weights are three texels per channel, one kernel row each (xyz). Bias and activation fused.
// CPU twin: backend::cpu::ops::conv2d.
//
// Dispatch: x = ceil(ceil(ow / 8) / WGX), y = ceil(ceil(oh / 4) / WGY), z = n · c.

const WGX: u32 = 8u;
const WGY: u32 = 8u;

@group(0) @binding(0) var<uniform> p: ConvParams;
@group(0) @binding(3) var<storage, read> bias: array<f32>;        // [c]
@group(0) @binding(4) var<storage, read_write> y: array<vec4<f32>>;

/// One input row's three shifted windows for the 8 outputs: `lo*` for outputs 0–3, `hi*` for
/// 4–7, the digit the kernel column.
struct Windows {
    lo0: vec4<f32>, lo1: vec4<f32>, lo2: vec4<f32>,
    hi0: vec4<f32>, hi1: vec4<f32>, hi2: vec4<f32>,
}

/// The windows of input row `iy` of `plane` for outputs from column `ox0` (a multiple of 8):
/// texels `a` … `d` hold columns ox0 − 4 … ox0 + 11, zero outside the image.
fn windows(plane: u32, iy: i32, ox0: u32) -> Windows {
    let inside = iy >= 0 && iy < i32(p.ih);
    let t = ((plane + u32(clamp(iy, 0, i32(p.ih) - 1))) * p.iw + ox0) / 4u;
    let zero = vec4<f32>(0.0);
    let a = select(zero, x_texel(max(t, 1u) - 1u), inside && ox0 > 0u);
    let b = select(zero, x_texel(t), inside);
    let c = select(zero, x_texel(t + 1u), inside && ox0 + 4u < p.iw);
    let d = select(zero, x_texel(t + 2u), inside && ox0 + 8u < p.iw);
    return Windows(
        vec4(a.w, b.x, b.y, b.z), b, vec4(b.y, b.z, b.w, c.x),
        vec4(b.w, c.x, c.y, c.z), c, vec4(c.y, c.z, c.w, d.x),
    );
}

/// `acc` plus one kernel row `k` applied to outputs 0–3 of the windows `r`.
fn row_lo(acc: vec4<f32>, r: Windows, k: vec4<f32>) -> vec4<f32> {
    return acc + k.x * r.lo0 + k.y * r.lo1 + k.z * r.lo2;
}

/// `acc` plus one kernel row `k` applied to outputs 4–7 of the windows `r`.
fn row_hi(acc: vec4<f32>, r: Windows, k: vec4<f32>) -> vec4<f32> {
    return acc + k.x * r.hi0 + k.y * r.hi1 + k.z * r.hi2;
}

/// Writes the four outputs of row `oy` from column `ox0`, activated, unless outside.
fn store4(plane: u32, oy: u32, ox0: u32, v: vec4<f32>) {
    if oy >= p.oh || ox0 >= p.ow { return; }
    y[((plane + oy) * p.ow + ox0) / 4u] = vec4(
        activate(v.x, p.act, p.alpha),
        activate(v.y, p.act, p.alpha),
        activate(v.z, p.act, p.alpha),
        activate(v.w, p.act, p.alpha),
    );
}

@compute @workgroup_size(WGX, WGY, 1)
fn conv2d_depthwise3x3_texel(@builtin(global_invocation_id) gid: vec3<u32>,
                             @builtin(workgroup_id) wid: vec3<u32>) {
    let ox0 = gid.x * 8u;
    let oy0 = gid.y * 4u;
    // Channel and batch from the workgroup id (1 deep in z): uniform weight addresses.
    let c = wid.z % p.oc;
    let b = wid.z / p.oc;
    if ox0 >= p.ow || oy0 >= p.oh || b >= p.n { return; }
    let k0 = w_texel(3u * c);
    let k1 = w_texel(3u * c + 1u);
    let k2 = w_texel(3u * c + 2u);
    let bc = vec4(bias[c]);
    let iplane = (b * p.ic + c) * p.ih;
    let iy0 = i32(oy0) - 1;
    // Input rows iy0 … iy0 + 5: row r is kernel row r − j of output row j (0 ≤ r − j ≤ 2).
    var r = windows(iplane, iy0, ox0);
    var lo0 = row_lo(bc, r, k0);
    var hi0 = row_hi(bc, r, k0);
    r = windows(iplane, iy0 + 1, ox0);
    lo0 = row_lo(lo0, r, k1);
    hi0 = row_hi(hi0, r, k1);
    var lo1 = row_lo(bc, r, k0);
    var hi1 = row_hi(bc, r, k0);
    r = windows(iplane, iy0 + 2, ox0);
    lo0 = row_lo(lo0, r, k2);
    hi0 = row_hi(hi0, r, k2);
    lo1 = row_lo(lo1, r, k1);
    hi1 = row_hi(hi1, r, k1);
    var lo2 = row_lo(bc, r, k0);
    var hi2 = row_hi(bc, r, k0);
    let oplane = (b * p.oc + c) * p.oh;
    store4(oplane, oy0, ox0, lo0);
    store4(oplane, oy0, ox0 + 4u, hi0);
    r = windows(iplane, iy0 + 3, ox0);
    lo1 = row_lo(lo1, r, k2);
    hi1 = row_hi(hi1, r, k2);
    lo2 = row_lo(lo2, r, k1);
    hi2 = row_hi(hi2, r, k1);
    var lo3 = row_lo(bc, r, k0);
    var hi3 = row_hi(bc, r, k0);
    store4(oplane, oy0 + 1u, ox0, lo1);
    store4(oplane, oy0 + 1u, ox0 + 4u, hi1);
    r = windows(iplane, iy0 + 4, ox0);
    lo2 = row_lo(lo2, r, k2);
    hi2 = row_hi(hi2, r, k2);
    lo3 = row_lo(lo3, r, k1);
    hi3 = row_hi(hi3, r, k1);
    store4(oplane, oy0 + 2u, ox0, lo2);
    store4(oplane, oy0 + 2u, ox0 + 4u, hi2);
    r = windows(iplane, iy0 + 5, ox0);
    lo3 = row_lo(lo3, r, k2);
    hi3 = row_hi(hi3, r, k2);
    store4(oplane, oy0 + 3u, ox0, lo3);
    store4(oplane, oy0 + 3u, ox0 + 4u, hi3);
}
