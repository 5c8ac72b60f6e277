//! Dense stride-1 convolutions with few output channels (a classifier or a one-channel head
//! with a 3×3 kernel) computed directly, without im2col: the im2col matrix of such a conv is
//! `icg·kh·kw` times larger than its output and the GEMM does almost nothing with it.
//!
//! Per band of output rows, every output channel accumulates `w[o, ci, ky, kx] · x[ci]` tap by
//! tap over each tap's valid column range (one shifted contiguous run per row), in the order
//! `ci, ky, kx` for every output whatever the thread count; then bias and activation. On AVX2
//! the same sums are kept in registers, a block of columns × every output at a time
//! ([`band_avx2`]), for the same bits.

use super::conv::{Fused, MulAdd, Separate};
use super::isa::Isa;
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
    simd: Isa,
    xb: &[f32],
    xs: Shape,
    conv: &Conv2d,
    ow: usize,
    rows: std::ops::Range<usize>,
    dst: &mut [f32],
) {
    match simd {
        // SAFETY: `isa::level` found the features these variants are compiled for.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { band_avx512(xb, xs, conv, ow, rows, dst) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { band_avx2(xb, xs, conv, ow, rows, dst) },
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

/// [`band_generic`]'s sums in registers, on AVX2 + FMA: each output row in blocks of `V`
/// vectors of columns × every output channel (`O` · `V` = 8 or 9 accumulators, the rest of
/// the sixteen ymm registers for the block's input vectors and one broadcast weight), summed
/// over a chunk of input channels at a time ([`CHUNK_CHANNELS`]) and carried in memory from one
/// chunk to the next. Columns whose taps all lie inside the row take the blocks (a last block
/// overlapping the one before it where the run is not a whole number of blocks); the `padding`
/// columns at each end are summed one by one. Every output is summed in [`band_generic`]'s
/// order with the same fused multiply-adds, so the band is bit for bit the same.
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
    let geometry = Geometry::of(xs, conv, ow);
    // SAFETY (every arm): AVX2 + FMA are available; `rows` lie in the output.
    unsafe {
        match conv.out_channels() {
            1 => band_blocked::<1, 8>(xb, &geometry, conv, rows, dst),
            2 => band_blocked::<2, 4>(xb, &geometry, conv, rows, dst),
            3 => band_blocked::<3, 3>(xb, &geometry, conv, rows, dst),
            4 => band_blocked::<4, 2>(xb, &geometry, conv, rows, dst),
            _ => band_generic::<Fused>(xb, xs, conv, ow, rows, dst),
        }
    }
}

/// Input channels [`band_blocked`] sums over before it moves to the next block of the row: the
/// chunk's `kh` rows of each channel stay in L1 while every block of the row reads them.
#[cfg(target_arch = "x86_64")]
const CHUNK_CHANNELS: usize = 8;

/// The shapes [`band_blocked`] works on.
#[cfg(target_arch = "x86_64")]
struct Geometry {
    ic: usize,
    h: usize,
    w: usize,
    kh: usize,
    kw: usize,
    p: usize,
    ow: usize,
}

#[cfg(target_arch = "x86_64")]
impl Geometry {
    fn of(xs: Shape, conv: &Conv2d, ow: usize) -> Self {
        let [_, ic, h, w] = xs;
        let (kh, kw) = conv.kernel();
        Self {
            ic,
            h,
            w,
            kh,
            kw,
            p: conv.padding,
            ow,
        }
    }

    /// The input row output row `oy` reads at kernel row `ky`, if inside the image.
    fn source_row(&self, oy: usize, ky: usize) -> Option<usize> {
        (oy + ky).checked_sub(self.p).filter(|&iy| iy < self.h)
    }
}

/// [`band_avx2`] for `O` outputs in blocks of `V` vectors.
///
/// # Safety
/// AVX2 + FMA must be available; `conv` has `O` outputs; `rows` lie in the output.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn band_blocked<const O: usize, const V: usize>(
    xb: &[f32],
    g: &Geometry,
    conv: &Conv2d,
    rows: std::ops::Range<usize>,
    dst: &mut [f32],
) {
    use std::arch::x86_64::*;
    let (ic, w, kh, kw, p, ow) = (g.ic, g.w, g.kh, g.kw, g.p, g.ow);
    let wt = conv.weight.data();
    let taps = ic * kh * kw;
    let len = rows.len() * ow;
    let dst = &mut dst[..O * len];
    // Columns whose every tap is inside the row: ox − p ≥ 0 and ox + kw − 1 − p < w.
    let inner = p..(w + p + 1).saturating_sub(kw).min(ow).max(p.min(ow));
    let block = 8 * V;
    let starts: Vec<usize> = if inner.len() >= block {
        let last = inner.end - block;
        let mut s: Vec<usize> = (inner.start..last).step_by(block).collect();
        s.push(last);
        s
    } else {
        Vec::new()
    };
    let blocked = if starts.is_empty() {
        0..0
    } else {
        inner.clone()
    };
    // Each block's sums, block after block (a block overlapping the one before it keeps its
    // own), carried from one chunk of input channels to the next.
    let mut sums = vec![0.0f32; starts.len() * O * block];
    for (r, oy) in rows.enumerate() {
        sums.fill(0.0);
        for c0 in (0..ic).step_by(CHUNK_CHANNELS) {
            for (&x0, slot) in starts.iter().zip(sums.chunks_exact_mut(O * block)) {
                // SAFETY: the slot holds O·V vectors.
                let mut acc: [[__m256; V]; O] = std::array::from_fn(|o| {
                    std::array::from_fn(|v| unsafe {
                        _mm256_loadu_ps(slot.as_ptr().add((o * V + v) * 8))
                    })
                });
                for ci in c0..(c0 + CHUNK_CHANNELS).min(ic) {
                    for ky in 0..kh {
                        let Some(iy) = g.source_row(oy, ky) else {
                            continue;
                        };
                        let row = &xb[(ci * g.h + iy) * w..][..w];
                        for kx in 0..kw {
                            // Columns x0 + kx − p … + block − 1 of the row: inside it (x0 ≥ p,
                            // and x0 + block ≤ inner.end ≤ w + p + 1 − kw).
                            let src = &row[x0 + kx - p..][..block];
                            let x: [__m256; V] = std::array::from_fn(|v| {
                                // SAFETY: src holds 8·V values.
                                unsafe { _mm256_loadu_ps(src.as_ptr().add(8 * v)) }
                            });
                            for (o, a) in acc.iter_mut().enumerate() {
                                let k = _mm256_set1_ps(wt[o * taps + (ci * kh + ky) * kw + kx]);
                                for (av, &xv) in a.iter_mut().zip(&x) {
                                    *av = _mm256_fmadd_ps(k, xv, *av);
                                }
                            }
                        }
                    }
                }
                for (o, a) in acc.iter().enumerate() {
                    for (v, &av) in a.iter().enumerate() {
                        // SAFETY: the slot holds O·V vectors.
                        unsafe { _mm256_storeu_ps(slot.as_mut_ptr().add((o * V + v) * 8), av) };
                    }
                }
            }
        }
        for (&x0, slot) in starts.iter().zip(sums.chunks_exact(O * block)) {
            for (o, part) in slot.chunks_exact(block).enumerate() {
                dst[o * len + r * ow + x0..][..block].copy_from_slice(part);
            }
        }
        for ox in (0..ow).filter(|ox| !blocked.contains(ox)) {
            for o in 0..O {
                let mut sum = 0.0f32;
                for ci in 0..ic {
                    for ky in 0..kh {
                        let Some(iy) = g.source_row(oy, ky) else {
                            continue;
                        };
                        let row = &xb[(ci * g.h + iy) * w..][..w];
                        for kx in 0..kw {
                            if let Some(ix) = (ox + kx).checked_sub(p).filter(|&ix| ix < w) {
                                let k = wt[o * taps + (ci * kh + ky) * kw + kx];
                                sum = k.mul_add(row[ix], sum);
                            }
                        }
                    }
                }
                dst[o * len + r * ow + ox] = sum;
            }
        }
    }
    bias_and_activation(conv, len, dst);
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
    bias_and_activation(conv, len, dst);
}

/// `conv`'s bias and activation on each output channel's `len` sums in `dst`.
#[inline(always)]
fn bias_and_activation(conv: &Conv2d, len: usize, dst: &mut [f32]) {
    if len == 0 {
        return;
    }
    for (o, row) in dst
        .chunks_exact_mut(len)
        .take(conv.out_channels())
        .enumerate()
    {
        let bias = conv.bias.as_ref().map_or(0.0, |b| b[o]);
        match conv.activation {
            Activation::None => row.iter_mut().for_each(|v| *v += bias),
            act => row.iter_mut().for_each(|v| *v = act.apply(*v + bias)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    /// The AVX2 register blocks give [`band_generic`]'s band bit for bit: one to four
    /// outputs, kernels 3×3, 5×5 and 3×5, paddings 0–2, rows too narrow for a block, a whole
    /// number of blocks and an overlapping last one, first, middle and last bands, into
    /// NaN-filled bands.
    #[test]
    fn register_blocks_equal_the_generic_band_bit_for_bit() {
        if !(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")) {
            eprintln!("skipped: no AVX2 + FMA");
            return;
        }
        // (input, oc, kernel, padding)
        let cases: [(Shape, usize, (usize, usize), usize); 7] = [
            ([1, 5, 9, 70], 1, (3, 3), 1),
            ([1, 6, 11, 66], 2, (3, 3), 1),
            ([1, 7, 8, 50], 3, (5, 5), 2),
            ([1, 3, 10, 41], 4, (3, 5), 0),
            ([1, 9, 6, 12], 2, (3, 3), 1),
            ([1, 4, 7, 100], 2, (5, 5), 1),
            ([1, 2, 5, 35], 4, (3, 3), 2),
        ];
        for (i, (xs, oc, (kh, kw), p)) in cases.into_iter().enumerate() {
            let x = Tensor::random(xs, 80 + i as u64, -1.0, 1.0);
            let conv = Conv2d {
                weight: Tensor::random([oc, xs[1], kh, kw], 90 + i as u64, -1.0, 1.0),
                bias: Some((0..oc).map(|o| o as f32 * 0.2 - 0.3).collect()),
                stride: 1,
                padding: p,
                groups: 1,
                activation: Activation::LeakyRelu(0.1),
                dilation: 1,
            };
            let (oh, ow) = conv.output_hw(xs[2], xs[3]).unwrap();
            for rows in [0..2.min(oh), 1..oh - 1, oh - 2..oh, 0..oh] {
                let len = rows.len() * ow;
                let mut want = vec![f32::NAN; oc * len];
                band_generic::<Fused>(x.data(), xs, &conv, ow, rows.clone(), &mut want);
                let mut got = vec![f32::NAN; oc * len];
                // SAFETY: AVX2 + FMA detected above.
                unsafe { band_avx2(x.data(), xs, &conv, ow, rows.clone(), &mut got) };
                let same = want
                    .iter()
                    .zip(&got)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "case {i}, rows {rows:?}: the bands differ");
            }
        }
    }
}
