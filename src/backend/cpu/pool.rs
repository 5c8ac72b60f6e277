//! General max-pool on the CPU ([`Op::MaxPool2d`](crate::nn::graph::Op::MaxPool2d): any
//! square window, stride and −∞ padding, PyTorch floor mode). GPU twin:
//! `shaders/max_pool2d.wgsl`.

use super::conv;
use super::phases::tap_phase;
use crate::error::{Error, Result};
use crate::nn::graph::Op;
use crate::tensor::{Shape, Tensor};
use rayon::prelude::*;

/// Window of a [`max_pool2d`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PoolWindow {
    /// Side of the square window.
    pub kernel: usize,
    /// Step between windows.
    pub stride: usize,
    /// Implicit −∞ border on every side.
    pub padding: usize,
}

impl PoolWindow {
    /// The graph op of this window.
    pub fn op(self) -> Op {
        Op::MaxPool2d {
            kernel: self.kernel,
            stride: self.stride,
            padding: self.padding,
        }
    }
}

/// Max-pool of `x`; returns the output and, per output element, the flat index into `x` of
/// the window's first maximum (what the backward routes the gradient to).
pub fn max_pool2d(x: &Tensor, win: PoolWindow) -> Result<(Tensor, Vec<u32>)> {
    let op = win.op();
    op.validate()
        .map_err(|m| Error::Shape(format!("max_pool2d: {m}")))?;
    if x.shape().contains(&0) {
        return Err(Error::Shape(format!(
            "max_pool2d: zero-sized input {:?}",
            x.shape()
        )));
    }
    let os = op.output_shape(&[x.shape()], None)?;
    let mut out = Tensor::zeros(os);
    let mut arg = vec![0u32; out.len()];
    max_pool2d_into(x.data(), x.shape(), win, out.data_mut(), Some(&mut arg), os);
    Ok((out, arg))
}

/// Max-pool of `x` (shape `xs`) into `out` (shape `os`), in parallel over planes; also writes
/// the flat argmax indices into `arg` when given. Every window holds at least one input
/// element (padding ≤ kernel / 2).
pub(crate) fn max_pool2d_into(
    x: &[f32],
    xs: Shape,
    win: PoolWindow,
    out: &mut [f32],
    arg: Option<&mut [u32]>,
    os: Shape,
) {
    let [_, _, h, w] = xs;
    let [_, _, oh, ow] = os;
    let PoolWindow {
        kernel: k,
        stride: s,
        padding: p,
    } = win;
    let plane = |q: usize, o: &mut [f32], mut a: Option<&mut [u32]>| {
        let src = &x[q * h * w..(q + 1) * h * w];
        for oy in 0..oh {
            let y0 = (oy * s).saturating_sub(p);
            let y1 = (oy * s + k - p).min(h);
            for ox in 0..ow {
                let x0 = (ox * s).saturating_sub(p);
                let x1 = (ox * s + k - p).min(w);
                let mut best = y0 * w + x0;
                for y in y0..y1 {
                    for xx in x0..x1 {
                        if src[y * w + xx] > src[best] {
                            best = y * w + xx;
                        }
                    }
                }
                o[oy * ow + ox] = src[best];
                if let Some(a) = a.as_deref_mut() {
                    a[oy * ow + ox] = (q * h * w + best) as u32;
                }
            }
        }
    };
    match arg {
        Some(arg) => out
            .par_chunks_mut(oh * ow)
            .zip(arg.par_chunks_mut(oh * ow))
            .enumerate()
            .for_each(|(q, (o, a))| plane(q, o, Some(a))),
        None => out.par_chunks_mut(oh * ow).enumerate().for_each_init(
            || vec![0.0f32; h * ow + w.next_multiple_of(s)],
            |buf, (q, o)| {
                let (rows, phases) = buf.split_at_mut(h * ow);
                let src = &x[q * h * w..(q + 1) * h * w];
                separable_plane(src, (h, w, ow), win, (rows, phases), o)
            },
        ),
    }
}

/// The later value only when greater, or when the running maximum is NaN: folded from a
/// window's first value, the first of equal maxima in row-major order, NaNs skipped.
#[inline(always)]
fn keep_first(a: f32, b: f32) -> f32 {
    if b > a || a.is_nan() {
        b
    } else {
        a
    }
}

/// One input row's window maxima at the `maxima.len()` output columns, each folded with
/// [`keep_first`] from its window's first column on. The columns whose window lies inside the
/// row run as one vector pass per tap over the row split into its stride phases (`phases`, at
/// least `row.len()` rounded up to the stride); the few at the borders one by one.
fn row_maxima(row: &[f32], win: PoolWindow, phases: &mut [f32], maxima: &mut [f32]) {
    let PoolWindow {
        kernel: k,
        stride: s,
        padding: p,
    } = win;
    let (w, ow) = (row.len(), maxima.len());
    let span = |o: usize| (o * s).saturating_sub(p)..(o * s + k - p).min(w);
    // Output columns whose every tap falls inside the row.
    let (lo, hi) = (0..k)
        .map(|t| conv::valid_range(ow, w, s, t, p))
        .fold((0, ow), |(lo, hi), (l, h)| (lo.max(l), hi.min(h)));
    let (lo, hi) = (lo.min(ow), hi.max(lo.min(ow)));
    for ox in (0..lo).chain(hi..ow) {
        let cols = span(ox);
        maxima[ox] = row[cols.start + 1..cols.end]
            .iter()
            .copied()
            .fold(row[cols.start], keep_first);
    }
    if lo == hi {
        return;
    }
    conv::split_row(row, s, phases);
    let len = w.div_ceil(s);
    // Tap t of output column ox reads input column s·ox − p + t: phase (t − p) mod s, at
    // index ox + ⌊(t − p) / s⌋.
    let tap = |t: usize| {
        let (r, q) = tap_phase(t as isize - p as isize, s);
        let start = (lo as isize + q) as usize;
        &phases[r * len + start..r * len + start + (hi - lo)]
    };
    let interior = &mut maxima[lo..hi];
    interior.copy_from_slice(tap(0));
    for t in 1..k {
        for (m, &v) in interior.iter_mut().zip(tap(t)) {
            *m = keep_first(*m, v);
        }
    }
}

/// One plane's max-pool without the argmax, as two passes: each input row's window maxima at
/// the output columns into `rows` (`h × ow`, [`row_maxima`]), then each output row the
/// element-wise maximum of its window's rows. The result is the argmax path's value bit for
/// bit: the first of equal maxima in row-major order (signed zeros), NaNs skipped, and NaN
/// where one opens the window.
fn separable_plane(
    src: &[f32],
    (h, w, ow): (usize, usize, usize),
    win: PoolWindow,
    (rows, phases): (&mut [f32], &mut [f32]),
    out: &mut [f32],
) {
    let PoolWindow {
        kernel: k,
        stride: s,
        padding: p,
    } = win;
    // The input rows or columns (of `n`) under output position `o`'s window.
    let span = |o: usize, n: usize| (o * s).saturating_sub(p)..(o * s + k - p).min(n);
    for (row, maxima) in src.chunks_exact(w).zip(rows.chunks_exact_mut(ow)) {
        row_maxima(row, win, phases, maxima);
    }
    for (oy, o) in out.chunks_exact_mut(ow).enumerate() {
        let y0 = span(oy, h).start;
        o.copy_from_slice(&rows[y0 * ow..(y0 + 1) * ow]);
        for y in y0 + 1..span(oy, h).end {
            for (a, &b) in o.iter_mut().zip(&rows[y * ow..(y + 1) * ow]) {
                *a = keep_first(*a, b);
            }
        }
        for (ox, a) in o.iter_mut().enumerate() {
            let opening = src[y0 * w + span(ox, w).start];
            if opening.is_nan() {
                *a = opening;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Without the argmax (a plan's path) the pool gives the argmax path's values bit for bit,
    /// NaNs included, on odd shapes and every window of the models.
    #[test]
    fn separable_path_equals_the_argmax_path() {
        for (i, (k, s, p)) in [(3, 2, 1), (2, 2, 0), (3, 1, 1), (5, 3, 2)]
            .into_iter()
            .enumerate()
        {
            let xs = if i % 2 == 0 {
                [2, 3, 13, 17]
            } else {
                [1, 2, 9, 70]
            };
            let mut x = Tensor::random(xs, 60 + i as u64, -1.0, 1.0);
            for j in (0..x.len()).step_by(37) {
                x.data_mut()[j] = f32::NAN;
            }
            let win = PoolWindow {
                kernel: k,
                stride: s,
                padding: p,
            };
            let (want, _) = max_pool2d(&x, win).unwrap();
            let mut got = vec![0.5f32; want.len()];
            max_pool2d_into(x.data(), xs, win, &mut got, None, want.shape());
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(want.data()), "window {k}/{s}/{p}");
        }
    }

    #[test]
    fn resnet_stem_window_halves_rounding_up_and_pads_with_minus_infinity() {
        let win = PoolWindow {
            kernel: 3,
            stride: 2,
            padding: 1,
        };
        // All-negative input: a zero padding would win, −∞ padding does not.
        let x = Tensor::new([1, 1, 3, 3], (1..=9).map(|v| -(v as f32)).collect()).unwrap();
        let (y, arg) = max_pool2d(&x, win).unwrap();
        assert_eq!(y.shape(), [1, 1, 2, 2]);
        assert_eq!(y.data(), &[-1.0, -2.0, -4.0, -5.0]);
        assert_eq!(arg, [0, 1, 3, 4]);
        let bad = PoolWindow { padding: 2, ..win };
        let e = max_pool2d(&x, bad).unwrap_err().to_string();
        assert!(e.contains("at most half"), "{e}");
    }
}
