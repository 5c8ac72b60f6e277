//! The op set of the CPU backend, multi-threaded with rayon.
//!
//! Every op has a checked public form that takes and returns [`Tensor`]s (used by the trainer,
//! the tests and the GPU parity checks) and an unchecked `*_into` kernel writing into a
//! caller-provided buffer (used by [`super::CpuPlan`], which validates shapes once at compile
//! time). Semantics follow PyTorch; the GPU backend implements the same ones.

use super::conv::{self, ConvScratch};
use super::pool2x2;
use super::resize_rows::ResizeRows;
use crate::error::{Error, Result};
use crate::nn::graph::{
    Activation, Arity, BatchNorm, Conv2d, ConvTranspose2d, Op, ResizeMode, SizeRef,
};
use crate::tensor::{Shape, Tensor};
use rayon::prelude::*;

/// Elements per rayon task for element-wise work.
const CHUNK: usize = 16 * 1024;

fn shape_err(op: &str, msg: String) -> Error {
    Error::Shape(format!("{op}: {msg}"))
}

/// Errors when `s` has a zero dimension.
fn nonzero(op: &str, what: &str, s: Shape) -> Result<()> {
    if s.contains(&0) {
        Err(shape_err(op, format!("zero-sized {what} {s:?}")))
    } else {
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Shape checks (shared with the plan and available to other backends).
// ---------------------------------------------------------------------------------------------

/// Output shape of [`conv2d`] for an input of shape `xs` ([`Conv2d::output_shape`]).
pub fn conv2d_output_shape(xs: Shape, conv: &Conv2d) -> Result<Shape> {
    conv.output_shape(xs)
}

/// Output shape of [`conv_transpose2d`] for an input of shape `xs`
/// ([`ConvTranspose2d::output_shape`]).
pub fn conv_transpose2d_output_shape(xs: Shape, conv: &ConvTranspose2d) -> Result<Shape> {
    conv.output_shape(xs)
}

/// Output shape of `op` on inputs of shapes `ins` by the op's own rules
/// ([`Op::validate`], [`Op::output_shape`]), refusing zero-sized inputs.
pub(crate) fn op_output_shape(op: &Op, ins: &[Shape]) -> Result<Shape> {
    for &s in ins {
        nonzero(op.kind(), "input", s)?;
    }
    op.validate().map_err(|m| shape_err(op.kind(), m))?;
    match op.arity() {
        Arity::Exactly(k) if ins.len() != k => {
            return Err(shape_err(
                op.kind(),
                format!("{} inputs given, expects {k}", ins.len()),
            ))
        }
        Arity::AtLeastOne if ins.is_empty() => {
            return Err(shape_err(op.kind(), "no inputs".into()))
        }
        _ => {}
    }
    op.output_shape(ins, None)
}

/// Checks that `bn` has one value per channel of `xs`.
pub fn batch_norm_check(xs: Shape, bn: &BatchNorm) -> Result<()> {
    op_output_shape(&Op::BatchNorm(bn.clone()), &[xs]).map(|_| ())
}

/// Output shape of [`max_pool2x2`] (`floor(h/2) × floor(w/2)`).
pub fn max_pool2x2_output_shape(xs: Shape) -> Result<Shape> {
    op_output_shape(&Op::MaxPool2x2, &[xs])
}

/// Output shape of [`resize`] to `out_h × out_w`.
pub fn resize_output_shape(xs: Shape, out_h: usize, out_w: usize) -> Result<Shape> {
    let op = Op::Resize {
        mode: ResizeMode::Nearest,
        size: SizeRef::Fixed(out_h, out_w),
    };
    op_output_shape(&op, &[xs])
}

/// Output shape of [`concat`] over inputs of shapes `shapes` (same n, h, w).
pub fn concat_output_shape(shapes: &[Shape]) -> Result<Shape> {
    op_output_shape(&Op::Concat, shapes)
}

/// Checks that [`add`]'s operands have the same shape.
pub fn add_check(a: Shape, b: Shape) -> Result<()> {
    op_output_shape(&Op::Add, &[a, b]).map(|_| ())
}

// ---------------------------------------------------------------------------------------------
// Checked public ops.
// ---------------------------------------------------------------------------------------------

/// 2-D convolution (PyTorch `Conv2d`: cross-correlation, zero padding, stride, groups —
/// depthwise and pointwise are the same op) with bias and the fused `conv.activation` epilogue.
pub fn conv2d(x: &Tensor, conv: &Conv2d) -> Result<Tensor> {
    let os = conv2d_output_shape(x.shape(), conv)?;
    let mut out = Tensor::zeros(os);
    let mut scratch = ConvScratch::new();
    conv::conv2d_into(x.data(), x.shape(), conv, out.data_mut(), &mut scratch);
    Ok(out)
}

/// Transposed convolution (PyTorch `ConvTranspose2d`, groups 1): output size
/// `(h − 1)·stride − 2·padding + kh + output_padding`; bias and fused activation.
pub fn conv_transpose2d(x: &Tensor, conv: &ConvTranspose2d) -> Result<Tensor> {
    let os = conv_transpose2d_output_shape(x.shape(), conv)?;
    let mut out = Tensor::zeros(os);
    let mut scratch = ConvScratch::new();
    conv::conv_transpose2d_into(x.data(), x.shape(), conv, out.data_mut(), &mut scratch);
    Ok(out)
}

/// Eval-mode BatchNorm2d: `y = γ·(x − μ)/√(σ² + ε) + β` per channel (running statistics).
pub fn batch_norm_eval(x: &Tensor, bn: &BatchNorm) -> Result<Tensor> {
    batch_norm_check(x.shape(), bn)?;
    let mut out = Tensor::zeros(x.shape());
    batch_norm_into(x.data(), x.shape(), bn, out.data_mut());
    Ok(out)
}

/// Point-wise activation.
pub fn activation(x: &Tensor, a: Activation) -> Tensor {
    let mut out = Tensor::zeros(x.shape());
    activation_into(x.data(), a, out.data_mut());
    out
}

/// `y = scale·x + shift` on every element.
pub fn affine(x: &Tensor, scale: f32, shift: f32) -> Tensor {
    let mut out = Tensor::zeros(x.shape());
    affine_into(x.data(), scale, shift, out.data_mut());
    out
}

/// 2×2 max-pool, stride 2; an odd trailing row/column is dropped (PyTorch floor mode).
pub fn max_pool2x2(x: &Tensor) -> Result<Tensor> {
    let os = max_pool2x2_output_shape(x.shape())?;
    let mut out = Tensor::zeros(os);
    max_pool2x2_into(x.data(), x.shape(), out.data_mut());
    Ok(out)
}

/// Spatial resize to `out_h × out_w` with PyTorch `F.interpolate(size=…)` semantics:
/// `Nearest` uses `src = floor(dst·in/out)` (see [`nearest_source`]), `Bilinear` uses
/// `align_corners=False` half-pixel centres with the source clamped at 0 (see
/// [`bilinear_source`]).
pub fn resize(x: &Tensor, mode: ResizeMode, out_h: usize, out_w: usize) -> Result<Tensor> {
    let os = resize_output_shape(x.shape(), out_h, out_w)?;
    let mut out = Tensor::zeros(os);
    resize_into(x.data(), x.shape(), mode, out.data_mut(), os);
    Ok(out)
}

/// Channel concatenation of tensors with equal n, h, w.
pub fn concat(xs: &[&Tensor]) -> Result<Tensor> {
    let shapes: Vec<Shape> = xs.iter().map(|t| t.shape()).collect();
    let os = concat_output_shape(&shapes)?;
    let mut out = Tensor::zeros(os);
    let parts: Vec<(&[f32], Shape)> = xs.iter().map(|t| (t.data(), t.shape())).collect();
    concat_into(&parts, out.data_mut());
    Ok(out)
}

/// Element-wise sum of two tensors of equal shape.
pub fn add(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    add_check(a.shape(), b.shape())?;
    let mut out = Tensor::zeros(a.shape());
    add_into(a.data(), b.data(), out.data_mut());
    Ok(out)
}

/// Softmax over the channel dimension at every pixel, numerically stable (the channel maximum
/// is subtracted before exponentiating).
pub fn softmax_channels(x: &Tensor) -> Tensor {
    let mut out = Tensor::zeros(x.shape());
    softmax_channels_into(x.data(), x.shape(), out.data_mut());
    out
}

// ---------------------------------------------------------------------------------------------
// Resize index maths (shared with the GPU kernels' formulas).
// ---------------------------------------------------------------------------------------------

/// The f32 scale `in/out` PyTorch uses for `F.interpolate(size=…)` (bilinear source maths).
pub fn resize_scale(in_size: usize, out_size: usize) -> f32 {
    in_size as f32 / out_size as f32
}

/// Source index of output index `dst` for nearest resize: `floor(dst·in/out)` in exact
/// integer arithmetic (the GPU kernel uses the same formula). PyTorch's `nearest` computes the
/// product with an f32 scale; the two agree except where f32 rounding crosses an integer.
pub fn nearest_source(dst: usize, in_size: usize, out_size: usize) -> usize {
    (dst * in_size / out_size).min(in_size - 1)
}

/// Bilinear source for output index `dst` (`align_corners=False`):
/// `src = max(scale·(dst + 0.5) − 0.5, 0)`; returns `(i0, i1, λ1)` with `i1 = min(i0 + 1,
/// in − 1)` and the output `(1 − λ1)·x[i0] + λ1·x[i1]`.
pub fn bilinear_source(dst: usize, in_size: usize, out_size: usize) -> (usize, usize, f32) {
    let scale = resize_scale(in_size, out_size);
    let src = (scale * (dst as f32 + 0.5) - 0.5).max(0.0);
    let i0 = (src.floor() as usize).min(in_size - 1);
    let lambda = (src - i0 as f32).clamp(0.0, 1.0);
    let i1 = if i0 < in_size - 1 { i0 + 1 } else { i0 };
    (i0, i1, lambda)
}

/// The f32 scale `(in − 1)/(out − 1)` of `align_corners=True` (0 for a one-pixel output), as
/// PyTorch's `area_pixel_compute_scale` computes it.
pub fn align_corners_scale(in_size: usize, out_size: usize) -> f32 {
    if out_size > 1 {
        (in_size - 1) as f32 / (out_size - 1) as f32
    } else {
        0.0
    }
}

/// Bilinear source for output index `dst` with `align_corners=True`: `src = scale·dst`
/// ([`align_corners_scale`]); returns `(i0, i1, λ1)` as [`bilinear_source`] does.
pub fn bilinear_align_corners_source(
    dst: usize,
    in_size: usize,
    out_size: usize,
) -> (usize, usize, f32) {
    let src = align_corners_scale(in_size, out_size) * dst as f32;
    let i0 = (src.floor() as usize).min(in_size - 1);
    let lambda = (src - i0 as f32).clamp(0.0, 1.0);
    let i1 = if i0 < in_size - 1 { i0 + 1 } else { i0 };
    (i0, i1, lambda)
}

/// The bilinear source of `dst` for a bilinear `mode` (either corner convention).
pub fn bilinear_taps(
    mode: ResizeMode,
    dst: usize,
    in_size: usize,
    out_size: usize,
) -> (usize, usize, f32) {
    match mode {
        ResizeMode::BilinearAlignCorners => bilinear_align_corners_source(dst, in_size, out_size),
        ResizeMode::Nearest | ResizeMode::Bilinear => bilinear_source(dst, in_size, out_size),
    }
}

// ---------------------------------------------------------------------------------------------
// Unchecked kernels (shapes validated by the caller).
// ---------------------------------------------------------------------------------------------

/// Eval-mode BatchNorm of `x` (shape `xs`) into `out`.
pub(crate) fn batch_norm_into(x: &[f32], xs: Shape, bn: &BatchNorm, out: &mut [f32]) {
    let affine = bn.affine();
    let c = xs[1];
    let plane = xs[2] * xs[3];
    out.par_chunks_mut(plane)
        .zip(x.par_chunks(plane))
        .enumerate()
        .for_each(|(i, (o, xi))| {
            let (s, t) = affine[i % c];
            for (d, &v) in o.iter_mut().zip(xi) {
                *d = s * v + t;
            }
        });
}

/// Activation of `x` into `out` (same length); the match is outside the loop so each arm
/// vectorises (branch-free selects instead of data-dependent branches).
pub(crate) fn activation_into(x: &[f32], a: Activation, out: &mut [f32]) {
    fn map(x: &[f32], out: &mut [f32], f: impl Fn(f32) -> f32 + Sync) {
        out.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK))
            .for_each(|(o, xi)| {
                for (d, &v) in o.iter_mut().zip(xi) {
                    *d = f(v);
                }
            });
    }
    match a {
        Activation::None => map(x, out, |v| v),
        Activation::Relu => map(x, out, |v| v.max(0.0)),
        Activation::LeakyRelu(al) => map(x, out, move |v| if v >= 0.0 { v } else { al * v }),
        Activation::Sigmoid => map(x, out, |v| 1.0 / (1.0 + (-v).exp())),
        Activation::Tanh => map(x, out, f32::tanh),
    }
}

/// `scale·x + shift` into `out`.
pub(crate) fn affine_into(x: &[f32], scale: f32, shift: f32, out: &mut [f32]) {
    out.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK))
        .for_each(|(o, xi)| {
            for (d, &v) in o.iter_mut().zip(xi) {
                *d = scale * v + shift;
            }
        });
}

/// 2×2 max-pool of `x` (shape `xs`) into `out`, in parallel over planes ([`pool2x2::plane`]).
pub(crate) fn max_pool2x2_into(x: &[f32], xs: Shape, out: &mut [f32]) {
    let [_, _, h, w] = xs;
    out.par_chunks_mut((h / 2) * (w / 2))
        .zip(x.par_chunks(h * w))
        .for_each(|(o, p)| pool2x2::plane(p, (h, w), o));
}

/// Resize of `x` (shape `xs`) into `out` (shape `os`), in parallel over planes, each plane's
/// rows computed by [`ResizeRows`] (nearest: gathered, repeated rows copied; bilinear:
/// separable, bit-identical to interpolating each output pixel from its four taps).
pub(crate) fn resize_into(x: &[f32], xs: Shape, mode: ResizeMode, out: &mut [f32], os: Shape) {
    let [_, _, h, w] = xs;
    let [_, _, oh, ow] = os;
    let rows = ResizeRows::new(mode, (h, w), (oh, ow));
    let need = rows.buffer_floats(oh);
    out.par_chunks_mut(oh * ow)
        .zip(x.par_chunks(h * w))
        .for_each_init(
            || vec![0.0f32; need],
            |buf, (o, p)| rows.rows_into(p, 0..oh, o, buf),
        );
}

/// Channel concatenation of `parts` (data, shape) into `out`, in parallel over output planes.
pub(crate) fn concat_into(parts: &[(&[f32], Shape)], out: &mut [f32]) {
    let parts: Vec<(Option<&[f32]>, Shape)> = parts.iter().map(|&(d, s)| (Some(d), s)).collect();
    concat_unplaced_into(&parts, out);
}

/// [`concat_into`] where a part without data (`None`) is already in its block of `out` and
/// is left as it is.
pub(crate) fn concat_unplaced_into(parts: &[(Option<&[f32]>, Shape)], out: &mut [f32]) {
    let [_, _, h, w] = parts[0].1;
    let plane = h * w;
    let total_c: usize = parts.iter().map(|p| p.1[1]).sum();
    // (part, channel within part) of every output channel.
    let source: Vec<(usize, usize)> = parts
        .iter()
        .enumerate()
        .flat_map(|(k, p)| (0..p.1[1]).map(move |c| (k, c)))
        .collect();
    out.par_chunks_mut(plane).enumerate().for_each(|(i, o)| {
        let (b, ch) = (i / total_c, i % total_c);
        let (k, c) = source[ch];
        if let (Some(data), s) = parts[k] {
            let start = (b * s[1] + c) * plane;
            o.copy_from_slice(&data[start..start + plane]);
        }
    });
}

/// `a + b` into `out`.
pub(crate) fn add_into(a: &[f32], b: &[f32], out: &mut [f32]) {
    out.par_chunks_mut(CHUNK)
        .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)))
        .for_each(|(o, (ai, bi))| {
            for ((d, &u), &v) in o.iter_mut().zip(ai).zip(bi) {
                *d = u + v;
            }
        });
}

/// Channel softmax of `x` (shape `xs`) into `out`: a parallel pass over pixel chunks finds
/// each pixel's channel maximum `m` and `1/Σ exp(x − m)`, a second pass over output planes
/// writes `exp(x − m)/Σ`.
pub(crate) fn softmax_channels_into(x: &[f32], xs: Shape, out: &mut [f32]) {
    let [n, c, h, w] = xs;
    let plane = h * w;
    if n * c * plane == 0 {
        return;
    }
    const PIX: usize = 4096;
    // (max, 1/sum) per pixel of every image.
    let mut stats = vec![(0.0f32, 0.0f32); n * plane];
    stats
        .par_chunks_mut(plane)
        .enumerate()
        .flat_map(|(b, st)| {
            st.par_chunks_mut(PIX)
                .enumerate()
                .map(move |(k, s)| (b, k, s))
        })
        .for_each(|(b, k, st)| {
            let p0 = k * PIX;
            let img = &x[b * c * plane..(b + 1) * c * plane];
            let len = st.len();
            let px = |ch: usize| &img[ch * plane + p0..ch * plane + p0 + len];
            for (s, &v) in st.iter_mut().zip(px(0)) {
                *s = (v, 0.0);
            }
            for ch in 1..c {
                for (s, &v) in st.iter_mut().zip(px(ch)) {
                    s.0 = s.0.max(v);
                }
            }
            for ch in 0..c {
                for (s, &v) in st.iter_mut().zip(px(ch)) {
                    s.1 += (v - s.0).exp();
                }
            }
            for s in st.iter_mut() {
                s.1 = 1.0 / s.1;
            }
        });
    out.par_chunks_mut(plane)
        .zip(x.par_chunks(plane))
        .enumerate()
        .for_each(|(i, (o, xi))| {
            let st = &stats[(i / c) * plane..(i / c + 1) * plane];
            for ((d, &v), &(m, inv)) in o.iter_mut().zip(xi).zip(st) {
                *d = (v - m).exp() * inv;
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The separable bilinear and row-copying nearest resizes give, bit for bit, each output
    /// pixel interpolated from its own taps; the pair-wise max-pool the four-way maximum; on
    /// odd sizes, up and down, into NaN-filled outputs.
    #[test]
    fn resize_and_pool_equal_the_per_pixel_formulas() {
        let modes = [
            ResizeMode::Nearest,
            ResizeMode::Bilinear,
            ResizeMode::BilinearAlignCorners,
        ];
        for (xs, (oh, ow)) in [
            ([2, 3, 7, 9], (15, 19)),
            ([1, 2, 13, 11], (5, 4)),
            ([1, 1, 1, 5], (3, 1)),
            ([1, 4, 16, 20], (32, 40)),
            ([1, 3, 5, 7], (10, 14)),
        ] {
            let x = Tensor::random(xs, 3, -1.0, 1.0);
            let [n, c, h, w] = xs;
            let p = |i: usize, y: usize, xc: usize| x.data()[(i * h + y) * w + xc];
            for mode in modes {
                let os = [n, c, oh, ow];
                let mut got = vec![f32::NAN; os.iter().product()];
                resize_into(x.data(), xs, mode, &mut got, os);
                for (k, &g) in got.iter().enumerate() {
                    let (i, oy, ox) = (k / (oh * ow), k / ow % oh, k % ow);
                    let want = if mode == ResizeMode::Nearest {
                        p(i, nearest_source(oy, h, oh), nearest_source(ox, w, ow))
                    } else {
                        let (y0, y1, ly) = bilinear_taps(mode, oy, h, oh);
                        let (x0, x1, lx) = bilinear_taps(mode, ox, w, ow);
                        let top = (1.0 - lx) * p(i, y0, x0) + lx * p(i, y0, x1);
                        let bot = (1.0 - lx) * p(i, y1, x0) + lx * p(i, y1, x1);
                        (1.0 - ly) * top + ly * bot
                    };
                    assert_eq!(
                        g.to_bits(),
                        want.to_bits(),
                        "{mode:?} {xs:?} → {oh}×{ow} at {k}"
                    );
                }
            }
            let (ph, pw) = (h / 2, w / 2);
            if ph == 0 {
                continue;
            }
            let mut got = vec![f32::NAN; n * c * ph * pw];
            max_pool2x2_into(x.data(), xs, &mut got);
            for (k, &g) in got.iter().enumerate() {
                let (i, oy, ox) = (k / (ph * pw), k / pw % ph, k % pw);
                let (y, xc) = (2 * oy, 2 * ox);
                let want =
                    p(i, y, xc)
                        .max(p(i, y, xc + 1))
                        .max(p(i, y + 1, xc).max(p(i, y + 1, xc + 1)));
                assert_eq!(g.to_bits(), want.to_bits(), "max-pool {xs:?} at {k}");
            }
        }
    }
}
