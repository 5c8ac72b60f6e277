//! A separable unit's 3×3 stride-1 depthwise rows written straight into the panels of its
//! pointwise product ([`super::panel_gemm`]), for AVX2 + FMA CPUs.
//!
//! The general path computes a channel's band rows into a row buffer (the taps in one chain
//! per output, then a pass for bias and activation) and copies them into the panels. Here the
//! band's source rows are first copied into a zero-bordered buffer (so no column needs an edge
//! case), and each 16 outputs are summed in six independent chains (three rows × two vectors),
//! biased and activated in registers, and stored once into their panel.

#[cfg(target_arch = "x86_64")]
use super::panel_gemm::activate;
use super::panel_gemm::PANEL;
use crate::nn::graph::Activation;

/// Whether [`channel_rows`] computes this unit: a 3×3 stride-1 depthwise conv padded by 1
/// whose output rows are whole panels (so no panel spans two rows), on AVX2 + FMA.
pub(crate) fn applies(kernel: (usize, usize), stride: usize, padding: usize, ow: usize) -> bool {
    kernel == (3, 3)
        && stride == 1
        && padding == 1
        && ow > 0
        && ow.is_multiple_of(PANEL)
        && super::panel_gemm::available()
}

/// Floats of the bordered source rows of a band of `rows` output rows of width `w`.
pub(crate) fn border_floats(rows: usize, w: usize) -> usize {
    (rows + 2) * (w + 2)
}

/// Where one channel's band goes: its channel index among the panels' `c` rows.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PanelRow {
    /// The channel (row of the product's right operand).
    pub ch: usize,
    /// Channels (rows of every panel).
    pub c: usize,
}

/// Output rows `rows` of one channel's depthwise plane (width `w` = output width, height `h`)
/// into `panels`: `source(iy)` gives input row `iy` (`w` values), `border` is scratch of
/// [`border_floats`]; `wk` the nine taps, then `bias` and `act`.
///
/// # Safety
/// [`applies`] must hold; `panels` must hold the band's `rows.len() · w / 16` panels of
/// `at.c` rows.
#[allow(clippy::too_many_arguments)]
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn channel_rows<'a>(
    source: impl Fn(usize) -> &'a [f32],
    h: usize,
    w: usize,
    rows: std::ops::Range<usize>,
    wk: &[f32],
    bias: f32,
    act: Activation,
    border: &mut [f32],
    panels: &mut [f32],
    at: PanelRow,
) {
    use std::arch::x86_64::*;
    let bw = w + 2;
    let first = rows.start;
    // Bordered rows: row i holds input row first − 1 + i between two zeros (zeros outside the
    // plane).
    for (i, brow) in border[..(rows.len() + 2) * bw]
        .chunks_exact_mut(bw)
        .enumerate()
    {
        let iy = (first + i).checked_sub(1).filter(|&iy| iy < h);
        match iy {
            Some(iy) => {
                brow[0] = 0.0;
                brow[1..=w].copy_from_slice(&source(iy)[..w]);
                brow[w + 1] = 0.0;
            }
            None => brow.fill(0.0),
        }
    }
    let k: [__m256; 9] = std::array::from_fn(|t| _mm256_set1_ps(wk[t]));
    let (b, zero) = (_mm256_set1_ps(bias), _mm256_setzero_ps());
    let per_row = w / PANEL;
    let base = border.as_ptr();
    for r in 0..rows.len() {
        let src = [0, 1, 2].map(|d| base.wrapping_add((r + d) * bw));
        for q in 0..per_row {
            let x = q * PANEL;
            let mut out = [zero; 2];
            for (hv, o) in out.iter_mut().enumerate() {
                let xv = x + 8 * hv;
                let mut acc = [zero; 3];
                for (d, a) in acc.iter_mut().enumerate() {
                    // SAFETY: bordered row r + d holds w + 2 values; xv + 2 + 7 ≤ w + 1.
                    let (l0, l1, l2) = unsafe {
                        (
                            _mm256_loadu_ps(src[d].add(xv)),
                            _mm256_loadu_ps(src[d].add(xv + 1)),
                            _mm256_loadu_ps(src[d].add(xv + 2)),
                        )
                    };
                    *a = _mm256_mul_ps(k[3 * d], l0);
                    *a = _mm256_fmadd_ps(k[3 * d + 1], l1, *a);
                    *a = _mm256_fmadd_ps(k[3 * d + 2], l2, *a);
                }
                let t = _mm256_add_ps(_mm256_add_ps(acc[0], acc[1]), _mm256_add_ps(acc[2], b));
                *o = activate(t, act);
            }
            let p = r * per_row + q;
            let dst = &mut panels[(p * at.c + at.ch) * PANEL..][..PANEL];
            // SAFETY: dst holds 16 values.
            unsafe {
                _mm256_storeu_ps(dst.as_mut_ptr(), out[0]);
                _mm256_storeu_ps(dst.as_mut_ptr().add(8), out[1]);
            }
            if matches!(act, Activation::Sigmoid | Activation::Tanh) {
                dst.iter_mut().for_each(|v| *v = act.apply(*v));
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
    _h: usize,
    _w: usize,
    _rows: std::ops::Range<usize>,
    _wk: &[f32],
    _bias: f32,
    _act: Activation,
    _border: &mut [f32],
    _panels: &mut [f32],
    _at: PanelRow,
) {
    unreachable!("depthwise_panels::channel_rows without AVX2")
}
