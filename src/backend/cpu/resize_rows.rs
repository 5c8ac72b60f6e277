//! [`ResizeRows`]: any range of output rows of one resized plane, computed from the source
//! plane alone. [`super::ops::resize_into`] runs it over whole planes; a separable conv that
//! reads a resize ([`super::conv::separable_into`] with a [`ResizeRows`]) runs it per band, so
//! the resized tensor is never written.
//!
//! Nearest gathers `src[sy][sx]` (an output row whose source row equals the previous row's
//! within the range is a copy of it). Bilinear is separable: each source row the range reads is
//! interpolated horizontally once (`(1 − λx)·x[x0] + λx·x[x1]`), then every output row blends its
//! two interpolated rows (`(1 − λy)·top + λy·bottom`); the same products and sums as
//! interpolating each output pixel from its four taps, so any range gives, bit for bit, the rows
//! of the whole-plane resize. Exact ×2 widths (the models' upsamplings) fill their columns in
//! pairs from contiguous source runs instead of gathering each tap, and the loops are compiled
//! for AVX-512 / AVX2 and picked at run time ([`isa::level`]).

use super::isa::{self, Isa};
use super::ops::{bilinear_taps, nearest_source};
use crate::nn::graph::ResizeMode;
use std::ops::Range;

/// The per-row and per-column source taps of a resize from `h × w` to `oh × ow`.
#[derive(Clone, Debug)]
pub(crate) struct ResizeRows {
    /// Source columns.
    w: usize,
    /// Output columns.
    ow: usize,
    taps: Taps,
    /// Exactly twice the source width with the ×2 tap pattern: nearest, column `2j` and
    /// `2j + 1` read `j`; bilinear, the `(λ1)` of even and of odd interior columns (column `2j`
    /// blends `j − 1, j`, column `2j + 1` blends `j, j + 1`).
    double: Option<(f32, f32)>,
    simd: Isa,
}

/// Source taps of every output row (`ys`) and column (`xs`).
#[derive(Clone, Debug)]
enum Taps {
    /// The source index.
    Nearest { ys: Vec<usize>, xs: Vec<usize> },
    /// `(i0, i1, λ1)`: the output is `(1 − λ1)·x[i0] + λ1·x[i1]`.
    Bilinear {
        ys: Vec<(usize, usize, f32)>,
        xs: Vec<(usize, usize, f32)>,
    },
}

impl ResizeRows {
    /// The taps of a `mode` resize of `(h, w)` planes to `(oh, ow)` (all non-zero).
    pub fn new(mode: ResizeMode, (h, w): (usize, usize), (oh, ow): (usize, usize)) -> Self {
        let taps = match mode {
            ResizeMode::Nearest => Taps::Nearest {
                ys: (0..oh).map(|d| nearest_source(d, h, oh)).collect(),
                xs: (0..ow).map(|d| nearest_source(d, w, ow)).collect(),
            },
            ResizeMode::Bilinear | ResizeMode::BilinearAlignCorners => Taps::Bilinear {
                ys: (0..oh).map(|d| bilinear_taps(mode, d, h, oh)).collect(),
                xs: (0..ow).map(|d| bilinear_taps(mode, d, w, ow)).collect(),
            },
        };
        let double = double_pattern(&taps, w, ow);
        Self {
            w,
            ow,
            taps,
            double,
            simd: isa::level(),
        }
    }

    /// Output rows.
    pub fn out_rows(&self) -> usize {
        match &self.taps {
            Taps::Nearest { ys, .. } => ys.len(),
            Taps::Bilinear { ys, .. } => ys.len(),
        }
    }

    /// The source rows a bilinear range of output rows interpolates (empty for nearest, which
    /// interpolates nothing).
    fn source_span(&self, rows: Range<usize>) -> Range<usize> {
        match &self.taps {
            Taps::Nearest { .. } => 0..0,
            Taps::Bilinear { ys, .. } => {
                let taps = &ys[rows];
                let lo = taps.iter().map(|t| t.0.min(t.1)).min().unwrap_or(0);
                let hi = taps.iter().map(|t| t.0.max(t.1) + 1).max().unwrap_or(0);
                lo..hi
            }
        }
    }

    /// Every source row that output rows `rows` read (nearest or bilinear).
    pub(crate) fn source_rows(&self, rows: Range<usize>) -> Range<usize> {
        match &self.taps {
            Taps::Nearest { ys, .. } => {
                let taps = &ys[rows];
                let lo = taps.iter().copied().min().unwrap_or(0);
                lo..taps.iter().map(|&t| t + 1).max().unwrap_or(lo)
            }
            Taps::Bilinear { .. } => self.source_span(rows),
        }
    }

    /// Floats of the buffer [`Self::rows_into`] needs for any `count` consecutive output rows.
    pub fn buffer_floats(&self, count: usize) -> usize {
        let n = self.out_rows();
        let count = count.clamp(1, n.max(1));
        let widest = (0..=n.saturating_sub(count))
            .map(|r| self.source_span(r..r + count).len())
            .max()
            .unwrap_or(0);
        widest * self.ow
    }

    /// Output rows `rows` of the resized `plane` (one source plane, `h·w` values) into `dst`
    /// (`rows.len()·ow` values); `buf` holds at least [`Self::buffer_floats`]`(rows.len())`.
    pub fn rows_into(&self, plane: &[f32], rows: Range<usize>, dst: &mut [f32], buf: &mut [f32]) {
        match self.simd {
            // SAFETY: `isa::level` found the features these variants are compiled for.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { self.rows_avx512(plane, rows, dst, buf) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { self.rows_avx2(plane, rows, dst, buf) },
            _ => self.rows_generic(plane, rows, dst, buf),
        }
    }

    /// [`Self::rows_generic`] compiled for AVX-512F.
    ///
    /// # Safety
    /// The CPU must support AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn rows_avx512(
        &self,
        plane: &[f32],
        rows: Range<usize>,
        dst: &mut [f32],
        buf: &mut [f32],
    ) {
        self.rows_generic(plane, rows, dst, buf)
    }

    /// [`Self::rows_generic`] compiled for AVX2.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn rows_avx2(
        &self,
        plane: &[f32],
        rows: Range<usize>,
        dst: &mut [f32],
        buf: &mut [f32],
    ) {
        self.rows_generic(plane, rows, dst, buf)
    }

    /// [`Self::rows_into`] for whatever instruction set the caller is compiled for.
    #[inline(always)]
    fn rows_generic(&self, plane: &[f32], rows: Range<usize>, dst: &mut [f32], buf: &mut [f32]) {
        let (w, ow) = (self.w, self.ow);
        match &self.taps {
            Taps::Nearest { ys, xs } => {
                for (k, oy) in rows.clone().enumerate() {
                    let sy = ys[oy];
                    if k > 0 && ys[oy - 1] == sy {
                        dst.copy_within((k - 1) * ow..k * ow, k * ow);
                        continue;
                    }
                    let src = &plane[sy * w..(sy + 1) * w];
                    let drow = &mut dst[k * ow..(k + 1) * ow];
                    if self.double.is_some() {
                        for (d, &v) in drow.chunks_exact_mut(2).zip(src) {
                            d[0] = v;
                            d[1] = v;
                        }
                    } else {
                        for (d, &sx) in drow.iter_mut().zip(xs) {
                            *d = src[sx];
                        }
                    }
                }
            }
            Taps::Bilinear { ys, xs } => {
                let span = self.source_span(rows.clone());
                let lo = span.start;
                for (y, hrow) in span.zip(buf.chunks_exact_mut(ow)) {
                    let r = &plane[y * w..(y + 1) * w];
                    let tap = |c: usize| {
                        let (x0, x1, lx) = xs[c];
                        (1.0 - lx) * r[x0] + lx * r[x1]
                    };
                    match self.double {
                        Some((even, odd)) => {
                            // Interior pairs from contiguous runs; the two columns at each
                            // edge from their own taps.
                            let (ke, ko) = (1.0 - even, 1.0 - odd);
                            for (d, s) in hrow[2..ow - 2].chunks_exact_mut(2).zip(r.windows(3)) {
                                d[0] = ke * s[0] + even * s[1];
                                d[1] = ko * s[1] + odd * s[2];
                            }
                            for c in [0, 1, ow - 2, ow - 1] {
                                hrow[c] = tap(c);
                            }
                        }
                        None => {
                            for (c, d) in hrow.iter_mut().enumerate() {
                                *d = tap(c);
                            }
                        }
                    }
                }
                for (orow, &(y0, y1, ly)) in dst.chunks_exact_mut(ow).zip(&ys[rows]) {
                    let top = &buf[(y0 - lo) * ow..][..ow];
                    let bot = &buf[(y1 - lo) * ow..][..ow];
                    for ((d, &t), &b) in orow.iter_mut().zip(top).zip(bot) {
                        *d = (1.0 - ly) * t + ly * b;
                    }
                }
            }
        }
    }
}

/// [`ResizeRows::double`] of `taps` from `w` to `ow` columns.
fn double_pattern(taps: &Taps, w: usize, ow: usize) -> Option<(f32, f32)> {
    if ow != 2 * w {
        return None;
    }
    match taps {
        Taps::Nearest { xs, .. } => xs
            .iter()
            .enumerate()
            .all(|(c, &sx)| sx == c / 2)
            .then_some((0.0, 0.0)),
        Taps::Bilinear { xs, .. } if w >= 3 => {
            let (even, odd) = (xs[2].2, xs[3].2);
            (1..w - 1)
                .all(|j| xs[2 * j] == (j - 1, j, even) && xs[2 * j + 1] == (j, j + 1, odd))
                .then_some((even, odd))
        }
        Taps::Bilinear { .. } => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    /// Every range of output rows (one row, a few, all), in every mode, up and down on odd
    /// sizes, equals bit for bit the same rows of the whole-plane resize, into NaN-filled rows.
    #[test]
    fn any_row_range_equals_the_whole_plane_rows() {
        let modes = [
            ResizeMode::Nearest,
            ResizeMode::Bilinear,
            ResizeMode::BilinearAlignCorners,
        ];
        for (hw, ohw) in [
            ((7, 9), (15, 19)),
            ((13, 11), (5, 4)),
            ((8, 10), (16, 20)),
            ((5, 3), (10, 6)),
            ((3, 2), (6, 4)),
            ((4, 37), (9, 74)),
        ] {
            let plane = Tensor::random([1, 1, hw.0, hw.1], 5, -1.0, 1.0);
            for mode in modes {
                let rr = ResizeRows::new(mode, hw, ohw);
                let (oh, ow) = ohw;
                let doubled = ow == 2 * hw.1 && (mode == ResizeMode::Nearest || hw.1 >= 3);
                if mode != ResizeMode::BilinearAlignCorners {
                    assert_eq!(rr.double.is_some(), doubled, "{mode:?} {hw:?} → {ohw:?}");
                }
                let mut whole = vec![f32::NAN; oh * ow];
                let mut buf = vec![f32::NAN; rr.buffer_floats(oh)];
                rr.rows_into(plane.data(), 0..oh, &mut whole, &mut buf);
                assert!(whole.iter().all(|v| v.is_finite()), "{mode:?} {hw:?}");
                for count in [1, 3, oh] {
                    for start in 0..=oh - count {
                        let mut part = vec![f32::NAN; count * ow];
                        let mut buf = vec![f32::NAN; rr.buffer_floats(count)];
                        rr.rows_into(plane.data(), start..start + count, &mut part, &mut buf);
                        let want = &whole[start * ow..(start + count) * ow];
                        let same = part
                            .iter()
                            .zip(want)
                            .all(|(a, b)| a.to_bits() == b.to_bits());
                        assert!(same, "{mode:?} {hw:?} → {ohw:?}: rows {start}+{count}");
                    }
                }
            }
        }
    }
}
