//! A separable unit's 3×3 depthwise rows (stride 1 or 2, padding 1) written straight into the
//! panels of its pointwise product ([`super::panel_gemm`]), for AVX2 + FMA CPUs.
//!
//! The general path computes a channel's band rows into a row buffer (the taps in one chain
//! per output, then a pass for bias and activation; with stride 2 each source row split into
//! its even and odd columns once per tap row) and copies them into the panels. Here the band's
//! source rows are first copied into a zero-bordered buffer, so no column needs an edge case
//! and every tap is a contiguous run: with stride 1 the row between two zeros; with stride 2
//! its even columns, then a zero and its odd columns (output x reads odd column x − 1, even
//! column x and odd column x). Each 16 outputs are summed in six independent chains (three
//! rows × two vectors), biased and activated in registers, and stored once into their panel.

#[cfg(target_arch = "x86_64")]
use super::panel_gemm::activate;
use super::panel_gemm::PANEL;
use crate::nn::graph::Activation;

/// `f32`s per 64-byte cache line (the step of [`channel_rows`]' prefetches).
#[cfg(target_arch = "x86_64")]
const LINE_FLOATS: usize = 16;

/// Whether [`channel_rows`] computes this unit: a 3×3 depthwise conv of stride 1 or 2 padded
/// by 1, output width `ow` from input width `w`, whose output rows are whole panels (so no
/// panel spans two rows), on AVX2 + FMA.
pub(crate) fn applies(
    kernel: (usize, usize),
    stride: usize,
    padding: usize,
    (w, ow): (usize, usize),
) -> bool {
    kernel == (3, 3)
        && (stride == 1 || stride == 2)
        && padding == 1
        && ow == w.div_ceil(stride)
        && ow > 0
        && ow.is_multiple_of(PANEL)
        && super::panel_gemm::available()
}

/// Floats of one bordered source row of output width `ow` (`stride` 1 or 2).
fn border_row_floats(ow: usize, stride: usize) -> usize {
    match stride {
        1 => ow + 2,
        _ => 2 * ow + 1,
    }
}

/// Source rows of a band of `rows` output rows.
fn band_source_rows(rows: usize, stride: usize) -> usize {
    (rows - 1) * stride + 3
}

/// Floats of the bordered source rows of a band of `rows` output rows of width `ow`.
pub(crate) fn border_floats(rows: usize, ow: usize, stride: usize) -> usize {
    band_source_rows(rows.max(1), stride) * border_row_floats(ow, stride)
}

/// Where one channel's band goes: its channel index among the panels' `c` rows.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PanelRow {
    /// The channel (row of the product's right operand).
    pub ch: usize,
    /// Channels (rows of every panel).
    pub c: usize,
}

/// Output rows `rows` of one channel's depthwise plane of stride `stride` (input `h × w`,
/// output width `ow`) into `panels`: `source(iy)` gives input row `iy` (`w` values), `border`
/// is scratch of [`border_floats`]; `wk` the nine taps, then `bias` and `act`. The cache lines
/// of `next` (the rows the next call reads) are prefetched along the way, a few per 16
/// outputs, so their loads overlap the arithmetic instead of stalling on the line-fill buffers
/// all at once.
///
/// # Safety
/// [`applies`] must hold; `panels` must hold the band's `rows.len() · ow / 16` panels of
/// `at.c` rows.
#[allow(clippy::too_many_arguments)]
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn channel_rows<'a>(
    source: impl Fn(usize) -> &'a [f32],
    (h, w): (usize, usize),
    (ow, stride): (usize, usize),
    rows: std::ops::Range<usize>,
    wk: &[f32],
    bias: f32,
    act: Activation,
    border: &mut [f32],
    panels: &mut [f32],
    at: PanelRow,
    next: &[f32],
) {
    use std::arch::x86_64::*;
    let bw = border_row_floats(ow, stride);
    let first = rows.start;
    // Bordered row i holds input row first·stride − 1 + i (zeros outside the plane).
    for (i, brow) in border[..band_source_rows(rows.len(), stride) * bw]
        .chunks_exact_mut(bw)
        .enumerate()
    {
        let iy = (first * stride + i).checked_sub(1).filter(|&iy| iy < h);
        let Some(iy) = iy else {
            brow.fill(0.0);
            continue;
        };
        let row = &source(iy)[..w];
        if stride == 1 {
            brow[0] = 0.0;
            brow[1..=w].copy_from_slice(row);
            brow[w + 1] = 0.0;
        } else {
            // Even columns, then a zero and the odd columns (zero past the row's end).
            let (even, odd) = brow.split_at_mut(ow);
            let (odd_first, odd) = odd.split_at_mut(1);
            odd_first[0] = 0.0;
            let pairs = row.chunks_exact(2);
            if let [last] = pairs.remainder() {
                even[ow - 1] = *last;
                odd[ow - 1] = 0.0;
            }
            for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(pairs) {
                *e = pair[0];
                *o = pair[1];
            }
        }
    }
    // Each tap column's run within a bordered row.
    let tap_at = match stride {
        1 => [0, 1, 2],
        _ => [ow, 0, ow + 1],
    };
    let taps = Taps {
        border,
        bw,
        stride,
        ow,
        rows: rows.len(),
        tap_at,
    };
    // The activation is chosen once, outside the loops (a `match` per 16 outputs compiled to
    // an indirect jump and spilled the row pointers).
    // SAFETY: forwarded from this function's contract.
    unsafe {
        match act {
            Activation::Relu => taps.write_panels(wk, bias, panels, at, next, |t| {
                _mm256_max_ps(t, _mm256_setzero_ps())
            }),
            Activation::None => taps.write_panels(wk, bias, panels, at, next, |t| t),
            _ => {
                taps.write_panels(wk, bias, panels, at, next, |t| activate(t, act));
                if matches!(act, Activation::Sigmoid | Activation::Tanh) {
                    for p in 0..taps.rows * ow / PANEL {
                        let row = &mut panels[(p * at.c + at.ch) * PANEL..][..PANEL];
                        row.iter_mut().for_each(|v| *v = act.apply(*v));
                    }
                }
            }
        }
    }
}

/// A band's bordered source rows and where each tap reads in them.
#[cfg(target_arch = "x86_64")]
struct Taps<'a> {
    border: &'a [f32],
    /// Floats per bordered row.
    bw: usize,
    stride: usize,
    ow: usize,
    /// Output rows of the band.
    rows: usize,
    /// Each tap column's run within a bordered row.
    tap_at: [usize; 3],
}

#[cfg(target_arch = "x86_64")]
impl Taps<'_> {
    /// The band's outputs for one channel, `act` applied in registers, into `panels` (see
    /// [`channel_rows`]).
    ///
    /// # Safety
    /// As [`channel_rows`].
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn write_panels(
        &self,
        wk: &[f32],
        bias: f32,
        panels: &mut [f32],
        at: PanelRow,
        next: &[f32],
        act: impl Fn(std::arch::x86_64::__m256) -> std::arch::x86_64::__m256,
    ) {
        use std::arch::x86_64::*;
        let (bw, tap_at) = (self.bw, self.tap_at);
        let k: [__m256; 9] = std::array::from_fn(|t| _mm256_set1_ps(wk[t]));
        let (b, zero) = (_mm256_set1_ps(bias), _mm256_setzero_ps());
        let per_row = self.ow / PANEL;
        let total = self.rows * per_row;
        let base = self.border.as_ptr();
        let lines = next.len().div_ceil(LINE_FLOATS);
        let per_chunk = lines.div_ceil(total.max(1));
        let mut line = 0;
        for r in 0..self.rows {
            let src = [0, 1, 2].map(|d| base.wrapping_add((r * self.stride + d) * bw));
            for q in 0..per_row {
                let p = r * per_row + q;
                for _ in 0..per_chunk.min(lines - line) {
                    // Inside `next` (line < lines); a prefetch never faults or writes anyway.
                    _mm_prefetch::<_MM_HINT_T0>(
                        next.as_ptr().wrapping_add(line * LINE_FLOATS).cast(),
                    );
                    line += 1;
                }
                let x = q * PANEL;
                let mut v = [zero; 2];
                for (hv, o) in v.iter_mut().enumerate() {
                    let xv = x + 8 * hv;
                    let mut acc = [zero; 3];
                    for (d, a) in acc.iter_mut().enumerate() {
                        // SAFETY: bordered row r·stride + d holds bw values; each tap's run of
                        // ow values starts at tap_at[k] ≤ bw − ow, and xv + 8 ≤ ow.
                        let (l0, l1, l2) = unsafe {
                            (
                                _mm256_loadu_ps(src[d].add(tap_at[0] + xv)),
                                _mm256_loadu_ps(src[d].add(tap_at[1] + xv)),
                                _mm256_loadu_ps(src[d].add(tap_at[2] + xv)),
                            )
                        };
                        *a = _mm256_mul_ps(k[3 * d], l0);
                        *a = _mm256_fmadd_ps(k[3 * d + 1], l1, *a);
                        *a = _mm256_fmadd_ps(k[3 * d + 2], l2, *a);
                    }
                    let t = _mm256_add_ps(_mm256_add_ps(acc[0], acc[1]), _mm256_add_ps(acc[2], b));
                    *o = act(t);
                }
                let dst = &mut panels[(p * at.c + at.ch) * PANEL..][..PANEL];
                // SAFETY: dst holds 16 values.
                unsafe {
                    _mm256_storeu_ps(dst.as_mut_ptr(), v[0]);
                    _mm256_storeu_ps(dst.as_mut_ptr().add(8), v[1]);
                }
            }
        }
    }
}

/// Unreachable without AVX2 ([`applies`] is false).
///
/// # Safety
/// Never callable: [`applies`] is false on this architecture.
#[allow(clippy::too_many_arguments)]
#[cfg(not(target_arch = "x86_64"))]
pub(crate) unsafe fn channel_rows<'a>(
    _source: impl Fn(usize) -> &'a [f32],
    _hw: (usize, usize),
    _ow_stride: (usize, usize),
    _rows: std::ops::Range<usize>,
    _wk: &[f32],
    _bias: f32,
    _act: Activation,
    _border: &mut [f32],
    _panels: &mut [f32],
    _at: PanelRow,
    _next: &[f32],
) {
    unreachable!("depthwise_panels::channel_rows without AVX2")
}
