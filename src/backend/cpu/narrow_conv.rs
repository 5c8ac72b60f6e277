//! Dense stride-1 convolutions with few output channels (a classifier or a one-channel head
//! with a 3×3 kernel) computed directly, without im2col: the im2col matrix of such a conv is
//! `icg·kh·kw` times larger than its output and the GEMM does almost nothing with it.
//!
//! Per band of output rows, every output channel accumulates `w[o, ci, ky, kx] · x[ci]` tap by
//! tap over each tap's valid column range (one shifted contiguous run per row), in the order
//! `ci, ky, kx` for every output whatever the thread count; then bias and activation.

use super::conv::{Fused, MulAdd, Separate, Simd};
use crate::nn::graph::{Activation, Conv2d};
use crate::tensor::Shape;

/// Most output channels a conv may have to run directly.
pub(crate) const MAX_OUTPUTS: usize = 4;

/// Target number of accumulator `f32`s per band (stays in L1/L2 with the source rows).
const BAND_FLOATS: usize = 8 * 1024;

/// Whether `conv` on an input of `icg` channels per group runs directly: ungrouped, stride 1,
/// undilated, at most [`MAX_OUTPUTS`] outputs, a kernel larger than 1×1 (a 1×1 conv reads its
/// input as the GEMM operand already).
pub(crate) fn applies(conv: &Conv2d) -> bool {
    conv.groups == 1
        && conv.stride == 1
        && conv.dilation == 1
        && conv.out_channels() <= MAX_OUTPUTS
        && conv.kernel() != (1, 1)
}

/// Output rows per band for output width `ow` and `oc` outputs.
pub(crate) fn band_rows(oc: usize, ow: usize, oh: usize) -> usize {
    (BAND_FLOATS / (oc * ow).max(1)).clamp(1, oh.max(1))
}

/// Output rows `rows` (of width `ow`) of image `xb` (`[ic, h, w]`, `xs` the batch's shape)
/// into `dst` (`[oc][rows.len() · ow]`, one output channel's rows consecutive), bias and
/// activation applied, with the variant compiled for `simd`.
pub(crate) fn band(
    simd: Simd,
    xb: &[f32],
    xs: Shape,
    conv: &Conv2d,
    ow: usize,
    rows: std::ops::Range<usize>,
    dst: &mut [f32],
) {
    match simd {
        // SAFETY: `Simd::detect` found the features these variants are compiled for.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx512 => unsafe { band_avx512(xb, xs, conv, ow, rows, dst) },
        #[cfg(target_arch = "x86_64")]
        Simd::Avx2 => unsafe { band_avx2(xb, xs, conv, ow, rows, dst) },
        _ => band_generic::<Separate>(xb, xs, conv, ow, rows, dst),
    }
}

/// [`band_generic`] compiled for AVX-512F.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn band_avx512(
    xb: &[f32],
    xs: Shape,
    conv: &Conv2d,
    ow: usize,
    rows: std::ops::Range<usize>,
    dst: &mut [f32],
) {
    band_generic::<Fused>(xb, xs, conv, ow, rows, dst)
}

/// [`band_generic`] compiled for AVX2 + FMA.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn band_avx2(
    xb: &[f32],
    xs: Shape,
    conv: &Conv2d,
    ow: usize,
    rows: std::ops::Range<usize>,
    dst: &mut [f32],
) {
    band_generic::<Fused>(xb, xs, conv, ow, rows, dst)
}

/// See [`band`].
#[inline(always)]
fn band_generic<M: MulAdd>(
    xb: &[f32],
    xs: Shape,
    conv: &Conv2d,
    ow: usize,
    rows: std::ops::Range<usize>,
    dst: &mut [f32],
) {
    let [_, ic, h, w] = xs;
    let oc = conv.out_channels();
    let (kh, kw) = conv.kernel();
    let p = conv.padding;
    let wt = conv.weight.data();
    let len = rows.len() * ow;
    let dst = &mut dst[..oc * len];
    dst.fill(0.0);
    // Valid output columns of each kernel column: `ox + kx − p ∈ [0, w)`.
    let cols: Vec<(usize, usize)> = (0..kw)
        .map(|kx| {
            let lo = p.saturating_sub(kx).min(ow);
            let hi = (w + p).saturating_sub(kx).min(ow).max(lo);
            (lo, hi)
        })
        .collect();
    for ci in 0..ic {
        let plane = &xb[ci * h * w..(ci + 1) * h * w];
        for ky in 0..kh {
            for (r, oy) in rows.clone().enumerate() {
                let iy = (oy + ky) as isize - p as isize;
                if iy < 0 || iy >= h as isize {
                    continue;
                }
                let srow = &plane[iy as usize * w..(iy as usize + 1) * w];
                for (kx, &(lo, hi)) in cols.iter().enumerate() {
                    if lo >= hi {
                        continue;
                    }
                    let src = &srow[lo + kx - p..hi + kx - p];
                    for o in 0..oc {
                        let wv = wt[((o * ic + ci) * kh + ky) * kw + kx];
                        let acc = &mut dst[o * len + r * ow + lo..o * len + r * ow + hi];
                        for (a, &v) in acc.iter_mut().zip(src) {
                            *a = M::madd(wv, v, *a);
                        }
                    }
                }
            }
        }
    }
    for o in 0..oc {
        let bias = conv.bias.as_ref().map_or(0.0, |b| b[o]);
        let row = &mut dst[o * len..(o + 1) * len];
        match conv.activation {
            Activation::None => row.iter_mut().for_each(|v| *v += bias),
            act => row.iter_mut().for_each(|v| *v = act.apply(*v + bias)),
        }
    }
}
