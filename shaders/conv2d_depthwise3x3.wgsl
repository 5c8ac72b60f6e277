// Depthwise 3×3 stride-1 convolution (groups = ic = oc), unrolled: each thread computes an
// 8 × 4 block of one channel's outputs, held as eight vec4 accumulators. Each of the block's
// six input rows is loaded once (ten values: 60 loads for 32 outputs) and its three shifted
// 8-wide windows serve every kernel row and output row that use it. No arrays and no loops: on a software adapter (one
// SIMD lane per invocation, every load a gather) local arrays are spilled and loop nests left
// rolled, which made the generic direct kernel ~1.6× slower here. Bias and activation fused.
// CPU twin: backend::cpu::ops::conv2d.
//
// Dispatch: x = ceil(ceil(ow / 8) / WGX), y = ceil(ceil(oh / 4) / WGY), z = n · c.

const WGX: u32 = 8u;
const WGY: u32 = 8u;

@group(0) @binding(0) var<uniform> p: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;   // [c, 1, 3, 3]
@group(0) @binding(3) var<storage, read> bias: array<f32>; // [c]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

/// One input row's three shifted windows for the 8 outputs: `lo*` for outputs 0–3, `hi*` for
/// 4–7, the digit the kernel column.
struct Windows {
    lo0: vec4<f32>, lo1: vec4<f32>, lo2: vec4<f32>,
    hi0: vec4<f32>, hi1: vec4<f32>, hi2: vec4<f32>,
}

/// Input value (row offset `row`, column `ix`), zero outside the image (`inside`: the row is).
fn tap_input(row: u32, inside: bool, ix: i32) -> f32 {
    let v = x[row + u32(clamp(ix, 0, i32(p.iw) - 1))];
    return select(0.0, v, inside && ix >= 0 && ix < i32(p.iw));
}

/// The windows of input row `iy` of `plane` starting at column `ix0`.
fn windows(plane: u32, iy: i32, ix0: i32) -> Windows {
    let inside = iy >= 0 && iy < i32(p.ih);
    let row = (plane + u32(clamp(iy, 0, i32(p.ih) - 1))) * p.iw;
    let s0 = tap_input(row, inside, ix0);
    let s1 = tap_input(row, inside, ix0 + 1);
    let s2 = tap_input(row, inside, ix0 + 2);
    let s3 = tap_input(row, inside, ix0 + 3);
    let s4 = tap_input(row, inside, ix0 + 4);
    let s5 = tap_input(row, inside, ix0 + 5);
    let s6 = tap_input(row, inside, ix0 + 6);
    let s7 = tap_input(row, inside, ix0 + 7);
    let s8 = tap_input(row, inside, ix0 + 8);
    let s9 = tap_input(row, inside, ix0 + 9);
    return Windows(
        vec4(s0, s1, s2, s3), vec4(s1, s2, s3, s4), vec4(s2, s3, s4, s5),
        vec4(s4, s5, s6, s7), vec4(s5, s6, s7, s8), vec4(s6, s7, s8, s9),
    );
}

/// `acc` plus one kernel row `k` applied to outputs 0–3 of the windows `r`.
fn row_lo(acc: vec4<f32>, r: Windows, k: vec3<f32>) -> vec4<f32> {
    return acc + k.x * r.lo0 + k.y * r.lo1 + k.z * r.lo2;
}

/// `acc` plus one kernel row `k` applied to outputs 4–7 of the windows `r`.
fn row_hi(acc: vec4<f32>, r: Windows, k: vec3<f32>) -> vec4<f32> {
    return acc + k.x * r.hi0 + k.y * r.hi1 + k.z * r.hi2;
}

/// Writes up to four outputs of row `oy` from column `ox0`, activated; those outside are skipped.
fn store4(plane: u32, oy: u32, ox0: u32, v: vec4<f32>) {
    if oy >= p.oh || ox0 >= p.ow { return; }
    let base = (plane + oy) * p.ow + ox0;
    y[base] = activate(v.x, p.act, p.alpha);
    if ox0 + 1u < p.ow { y[base + 1u] = activate(v.y, p.act, p.alpha); }
    if ox0 + 2u < p.ow { y[base + 2u] = activate(v.z, p.act, p.alpha); }
    if ox0 + 3u < p.ow { y[base + 3u] = activate(v.w, p.act, p.alpha); }
}

@compute @workgroup_size(WGX, WGY, 1)
fn conv2d_depthwise3x3(@builtin(global_invocation_id) gid: vec3<u32>,
                       @builtin(workgroup_id) wid: vec3<u32>) {
    let ox0 = gid.x * 8u;
    let oy0 = gid.y * 4u;
    // Channel and batch from the workgroup id (1 deep in z): uniform weight addresses.
    let c = wid.z % p.oc;
    let b = wid.z / p.oc;
    if ox0 >= p.ow || oy0 >= p.oh || b >= p.n { return; }
    let wb = c * 9u;
    let k0 = vec3(w[wb], w[wb + 1u], w[wb + 2u]);
    let k1 = vec3(w[wb + 3u], w[wb + 4u], w[wb + 5u]);
    let k2 = vec3(w[wb + 6u], w[wb + 7u], w[wb + 8u]);
    let bc = vec4(bias[c]);
    let iplane = (b * p.ic + c) * p.ih;
    let ix0 = i32(ox0) - i32(p.pad);
    let iy0 = i32(oy0) - i32(p.pad);
    // Input rows iy0 … iy0 + 5: row r is kernel row r − j of output row j (0 ≤ r − j ≤ 2).
    var r = windows(iplane, iy0, ix0);
    var lo0 = row_lo(bc, r, k0);
    var hi0 = row_hi(bc, r, k0);
    r = windows(iplane, iy0 + 1, ix0);
    lo0 = row_lo(lo0, r, k1);
    hi0 = row_hi(hi0, r, k1);
    var lo1 = row_lo(bc, r, k0);
    var hi1 = row_hi(bc, r, k0);
    r = windows(iplane, iy0 + 2, ix0);
    lo0 = row_lo(lo0, r, k2);
    hi0 = row_hi(hi0, r, k2);
    lo1 = row_lo(lo1, r, k1);
    hi1 = row_hi(hi1, r, k1);
    var lo2 = row_lo(bc, r, k0);
    var hi2 = row_hi(bc, r, k0);
    let oplane = (b * p.oc + c) * p.oh;
    store4(oplane, oy0, ox0, lo0);
    store4(oplane, oy0, ox0 + 4u, hi0);
    r = windows(iplane, iy0 + 3, ix0);
    lo1 = row_lo(lo1, r, k2);
    hi1 = row_hi(hi1, r, k2);
    lo2 = row_lo(lo2, r, k1);
    hi2 = row_hi(hi2, r, k1);
    var lo3 = row_lo(bc, r, k0);
    var hi3 = row_hi(bc, r, k0);
    store4(oplane, oy0 + 1u, ox0, lo1);
    store4(oplane, oy0 + 1u, ox0 + 4u, hi1);
    r = windows(iplane, iy0 + 4, ix0);
    lo2 = row_lo(lo2, r, k2);
    hi2 = row_hi(hi2, r, k2);
    lo3 = row_lo(lo3, r, k1);
    hi3 = row_hi(hi3, r, k1);
    store4(oplane, oy0 + 2u, ox0, lo2);
    store4(oplane, oy0 + 2u, ox0 + 4u, hi2);
    r = windows(iplane, iy0 + 5, ix0);
    lo3 = row_lo(lo3, r, k2);
    hi3 = row_hi(hi3, r, k2);
    store4(oplane, oy0 + 3u, ox0, lo3);
    store4(oplane, oy0 + 3u, ox0 + 4u, hi3);
}
