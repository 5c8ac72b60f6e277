//! Reverse-mode gradients of convolution and transposed convolution, lowered to matrix
//! products with `im2col` / `col2im` (PyTorch semantics, zero padding). The forward passes are
//! the CPU backend's.

use super::gemm::{matmul, Layout};
use crate::backend::cpu::ops;
use crate::nn::graph::{Activation, Conv2d, ConvTranspose2d};
use crate::tensor::Tensor;
use rayon::prelude::*;

/// Geometry of one sliding-window lowering: a `c×h×w` image read by a `kh×kw` window with
/// `stride` and `pad` at `oh×ow` positions.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Window {
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: usize,
    pub pad: usize,
    pub oh: usize,
    pub ow: usize,
    /// Spacing of the window's taps (a dilated conv's `dilation`; 1 otherwise).
    pub dilation: usize,
}

impl Window {
    /// Rows of the column matrix (`c·kh·kw`).
    fn rows(&self) -> usize {
        self.c * self.kh * self.kw
    }
    /// Columns of the column matrix (`oh·ow`).
    fn cols(&self) -> usize {
        self.oh * self.ow
    }
    /// Source pixel of window offset `(ky, kx)` at output `(oy, ox)`, if inside the image.
    #[inline]
    fn src(&self, oy: usize, ox: usize, ky: usize, kx: usize) -> Option<(usize, usize)> {
        let y = (oy * self.stride + ky * self.dilation).checked_sub(self.pad)?;
        let x = (ox * self.stride + kx * self.dilation).checked_sub(self.pad)?;
        (y < self.h && x < self.w).then_some((y, x))
    }
}

/// Lowers `img` (`c×h×w`) to the `(c·kh·kw) × (oh·ow)` column matrix `out` (channels in
/// parallel).
pub(crate) fn im2col(img: &[f32], g: &Window, out: &mut [f32]) {
    let p = g.cols();
    let plane_len = g.h * g.w;
    out[..g.rows() * p]
        .par_chunks_mut(g.kh * g.kw * p)
        .enumerate()
        .for_each(|(c, rows)| {
            let plane = &img[c * plane_len..(c + 1) * plane_len];
            for ky in 0..g.kh {
                for kx in 0..g.kw {
                    let row = &mut rows[(ky * g.kw + kx) * p..][..p];
                    for oy in 0..g.oh {
                        for ox in 0..g.ow {
                            row[oy * g.ow + ox] = match g.src(oy, ox, ky, kx) {
                                Some((y, x)) => plane[y * g.w + x],
                                None => 0.0,
                            };
                        }
                    }
                }
            }
        });
}

/// Adjoint of [`im2col`]: scatters-and-adds the column matrix `cols` into `img` (`c×h×w`,
/// channels in parallel).
pub(crate) fn col2im(cols: &[f32], g: &Window, img: &mut [f32]) {
    let p = g.cols();
    img[..g.c * g.h * g.w]
        .par_chunks_mut(g.h * g.w)
        .enumerate()
        .for_each(|(c, plane)| {
            for ky in 0..g.kh {
                for kx in 0..g.kw {
                    let row = &cols[((c * g.kh + ky) * g.kw + kx) * p..][..p];
                    for oy in 0..g.oh {
                        for ox in 0..g.ow {
                            if let Some((y, x)) = g.src(oy, ox, ky, kx) {
                                plane[y * g.w + x] += row[oy * g.ow + ox];
                            }
                        }
                    }
                }
            }
        });
}

/// Window of a conv's input group for an input of `h×w`.
fn conv_window(conv: &Conv2d, h: usize, w: usize, oh: usize, ow: usize) -> Window {
    let (kh, kw) = conv.kernel();
    Window {
        c: conv.weight.shape()[1],
        h,
        w,
        kh,
        kw,
        stride: conv.stride,
        pad: conv.padding,
        oh,
        ow,
        dilation: conv.dilation,
    }
}

/// Gradients of a conv (without its epilogue): returns `dx` when `want_dx`, and adds `dW`, `db` into
/// `dw` / `db` when given.
///
/// Depthwise convs take a direct kernel ([`depthwise_backward`]). For ungrouped convs `dx` is
/// the adjoint of the conv, computed by the CPU backend's transposed convolution with the same
/// weight, stride and padding ([`dense_input_grad`]), and `dW` a product of `dy` with the
/// im2col patches of `x`. Other grouped convs go through im2col / col2im per group.
pub(crate) fn conv2d_backward(
    conv: &Conv2d,
    x: &Tensor,
    dy: &Tensor,
    want_dx: bool,
    dw: Option<&mut [f32]>,
    db: Option<&mut [f32]>,
) -> Option<Tensor> {
    if let Some(db) = db {
        add_bias_grad(dy, db);
    }
    if conv.groups > 1 && conv.weight.shape()[1] == 1 && conv.dilation == 1 {
        return depthwise_backward(conv, x, dy, want_dx, dw);
    }
    // Dilated convs go through im2col / col2im, whose window spaces the taps.
    if conv.groups > 1 || conv.dilation > 1 {
        return grouped_backward(conv, x, dy, want_dx, dw);
    }
    let dx = want_dx
        .then(|| dense_input_grad(conv, x.shape(), dy))
        .flatten();
    let fallback_dx = want_dx && dx.is_none();
    let dx_fallback = grouped_backward(conv, x, dy, fallback_dx, dw);
    dx.or(dx_fallback)
}

/// `db[o] += Σ dy[·, o, ·, ·]` (output channels in parallel).
fn add_bias_grad(dy: &Tensor, db: &mut [f32]) {
    let [n, oc, oh, ow] = dy.shape();
    let p = oh * ow;
    db.par_iter_mut().enumerate().for_each(|(o, d)| {
        for b in 0..n {
            *d += dy.data()[(b * oc + o) * p..][..p].iter().sum::<f32>();
        }
    });
}

/// `dx` of an ungrouped conv as its adjoint, the transposed convolution of `dy` with the same
/// weight (`[oc, ic, kh, kw]` is a transposed conv's `[in, out, kh, kw]`), stride and padding.
/// The transposed conv's size `(o − 1)·s − 2p + k` falls short of the input by the rows the
/// forward's floor division dropped (fewer than `s`); output padding adds them, and a longer
/// side is cropped. `None` when the adjoint has no valid size (the caller falls back).
fn dense_input_grad(conv: &Conv2d, xs: [usize; 4], dy: &Tensor) -> Option<Tensor> {
    let [n, cin, h, w] = xs;
    let [_, _, oh, ow] = dy.shape();
    let (kh, kw) = conv.kernel();
    let (s, p) = (conv.stride, conv.padding);
    let natural = |o: usize, k: usize| ((o - 1) * s + k).checked_sub(2 * p).filter(|&v| v > 0);
    let (nh, nw) = (natural(oh, kh)?, natural(ow, kw)?);
    let pad = h.checked_sub(nh)?.max(w.checked_sub(nw)?);
    let adjoint = ConvTranspose2d {
        weight: conv.weight.clone(),
        bias: None,
        stride: s,
        padding: p,
        output_padding: pad,
        activation: Activation::None,
    };
    let full = ops::conv_transpose2d(dy, &adjoint).ok()?;
    let [_, _, fh, fw] = full.shape();
    if (fh, fw) == (h, w) {
        return Some(full);
    }
    let mut dx = Tensor::zeros(xs);
    dx.data_mut()
        .par_chunks_mut(h * w)
        .zip(full.data().par_chunks(fh * fw))
        .for_each(|(dst, src)| {
            for y in 0..h {
                dst[y * w..][..w].copy_from_slice(&src[y * fw..][..w]);
            }
        });
    debug_assert_eq!(dx.len(), n * cin * h * w);
    Some(dx)
}

/// Weight (and, when `want_dx`, input) gradients of a conv through im2col / col2im, one group
/// at a time; the products run on the parallel gemm.
fn grouped_backward(
    conv: &Conv2d,
    x: &Tensor,
    dy: &Tensor,
    want_dx: bool,
    mut dw: Option<&mut [f32]>,
) -> Option<Tensor> {
    let [n, cin, h, w] = x.shape();
    let [_, oc, oh, ow] = dy.shape();
    let g = conv_window(conv, h, w, oh, ow);
    let groups = conv.groups;
    let ocg = oc / groups;
    let (k, p) = (g.rows(), g.cols());
    if dw.is_none() && !want_dx {
        return None;
    }
    let mut dx = want_dx.then(|| Tensor::zeros(x.shape()));
    let mut cols = vec![0.0; k * p];
    let wdata = conv.weight.data();
    for b in 0..n {
        for gi in 0..groups {
            let dyg = &dy.data()[(b * oc + gi * ocg) * p..][..ocg * p];
            if let Some(dw) = dw.as_deref_mut() {
                let xin = &x.data()[(b * cin + gi * g.c) * h * w..][..g.c * h * w];
                im2col(xin, &g, &mut cols);
                let dwg = &mut dw[gi * ocg * k..][..ocg * k];
                matmul(
                    ocg,
                    k,
                    p,
                    dyg,
                    Layout::Normal,
                    &cols,
                    Layout::Transposed,
                    dwg,
                    true,
                );
            }
            if let Some(dx) = dx.as_mut() {
                let wg = &wdata[gi * ocg * k..][..ocg * k];
                matmul(
                    k,
                    p,
                    ocg,
                    wg,
                    Layout::Transposed,
                    dyg,
                    Layout::Normal,
                    &mut cols,
                    false,
                );
                let dxg = &mut dx.data_mut()[(b * cin + gi * g.c) * h * w..][..g.c * h * w];
                col2im(&cols, &g, dxg);
            }
        }
    }
    dx
}

/// The `[lo, hi)` output positions `o < n_out` whose source `o·s + k − p` lies in `[0, n_in)`.
fn valid_outputs(n_out: usize, n_in: usize, s: usize, k: usize, p: usize) -> (usize, usize) {
    let lo = p.saturating_sub(k).div_ceil(s);
    let hi = (n_in + p).saturating_sub(k).div_ceil(s).min(n_out);
    (lo.min(hi), hi)
}

/// Weight and input gradients of a depthwise conv (one input channel per group, `ocg`
/// outputs per group; the caller adds the bias gradient), computed directly, tap by tap over
/// each tap's valid output range, input channels in parallel:
/// `dW[o, ky, kx] = Σ dy[o]·x[shifted]`, `dx[shifted] += W[o, ky, kx]·dy[o]`.
fn depthwise_backward(
    conv: &Conv2d,
    x: &Tensor,
    dy: &Tensor,
    want_dx: bool,
    dw: Option<&mut [f32]>,
) -> Option<Tensor> {
    let [n, cin, h, w] = x.shape();
    let [_, oc, oh, ow] = dy.shape();
    let (kh, kw) = conv.kernel();
    let (s, p) = (conv.stride, conv.padding);
    let ocg = oc / cin;
    let taps = kh * kw;
    let want_dw = dw.is_some();
    let weight = conv.weight.data();
    // Per input channel: its dx planes (every sample) and its `ocg·taps` weight gradients.
    let per_channel: Vec<(Vec<f32>, Vec<f32>)> = (0..cin)
        .into_par_iter()
        .map(|gi| {
            let mut dxg = vec![0.0f32; if want_dx { n * h * w } else { 0 }];
            let mut dwg = vec![0.0f32; if want_dw { ocg * taps } else { 0 }];
            for b in 0..n {
                let xp = x.plane(b, gi);
                for j in 0..ocg {
                    let o = gi * ocg + j;
                    let g = dy.plane(b, o);
                    for ky in 0..kh {
                        let (oy0, oy1) = valid_outputs(oh, h, s, ky, p);
                        for kx in 0..kw {
                            let (ox0, ox1) = valid_outputs(ow, w, s, kx, p);
                            if ox0 >= ox1 {
                                continue;
                            }
                            let t = ky * kw + kx;
                            let wv = weight[o * taps + t];
                            let mut acc = 0.0f32;
                            for oy in oy0..oy1 {
                                let y = oy * s + ky - p;
                                let grow = &g[oy * ow + ox0..oy * ow + ox1];
                                let x0 = ox0 * s + kx - p;
                                if s == 1 {
                                    let xrow = &xp[y * w + x0..][..grow.len()];
                                    if want_dw {
                                        acc +=
                                            grow.iter().zip(xrow).map(|(a, b)| a * b).sum::<f32>();
                                    }
                                    if want_dx {
                                        let drow = &mut dxg[b * h * w + y * w + x0..][..grow.len()];
                                        for (d, &gv) in drow.iter_mut().zip(grow) {
                                            *d += wv * gv;
                                        }
                                    }
                                } else {
                                    for (i, &gv) in grow.iter().enumerate() {
                                        let xx = y * w + x0 + i * s;
                                        acc += gv * xp[xx];
                                        if want_dx {
                                            dxg[b * h * w + xx] += wv * gv;
                                        }
                                    }
                                }
                            }
                            if want_dw {
                                dwg[j * taps + t] += acc;
                            }
                        }
                    }
                }
            }
            (dxg, dwg)
        })
        .collect();
    if let Some(dw) = dw {
        for (gi, (_, dwg)) in per_channel.iter().enumerate() {
            for (d, v) in dw[gi * ocg * taps..][..ocg * taps].iter_mut().zip(dwg) {
                *d += v;
            }
        }
    }
    want_dx.then(|| {
        let mut dx = Tensor::zeros(x.shape());
        for (gi, (dxg, _)) in per_channel.iter().enumerate() {
            for b in 0..n {
                dx.data_mut()[(b * cin + gi) * h * w..][..h * w]
                    .copy_from_slice(&dxg[b * h * w..][..h * w]);
            }
        }
        dx
    })
}

/// Window of a transposed conv, seen as the adjoint conv that maps its `oh×ow` output back to
/// its `ih×iw` input.
fn convt_window(ct: &ConvTranspose2d, ih: usize, iw: usize, oh: usize, ow: usize) -> Window {
    let [_, oc, kh, kw] = ct.weight.shape();
    Window {
        c: oc,
        h: oh,
        w: ow,
        kh,
        kw,
        stride: ct.stride,
        pad: ct.padding,
        oh: ih,
        ow: iw,
        dilation: 1,
    }
}

/// Gradients of a transposed conv (see [`conv2d_backward`] for the arguments). `dx` is the
/// adjoint, the CPU backend's convolution of `dy` with the same weight (`[ic, oc, kh, kw]` is
/// a conv's `[out, in, kh, kw]`), stride and padding; `dW` a product of `x` with the im2col
/// patches of `dy`.
pub(crate) fn conv_transpose2d_backward(
    ct: &ConvTranspose2d,
    x: &Tensor,
    dy: &Tensor,
    want_dx: bool,
    dw: Option<&mut [f32]>,
    db: Option<&mut [f32]>,
) -> Option<Tensor> {
    let [n, ic, ih, iw] = x.shape();
    let [_, oc, oh, ow] = dy.shape();
    if let Some(db) = db {
        add_bias_grad(dy, db);
    }
    let g = convt_window(ct, ih, iw, oh, ow);
    let (k, p) = (g.rows(), g.cols());
    if let Some(dw) = dw {
        let mut cols = vec![0.0; k * p];
        for b in 0..n {
            let dyb = &dy.data()[b * oc * oh * ow..][..oc * oh * ow];
            im2col(dyb, &g, &mut cols);
            let xb = &x.data()[b * ic * p..][..ic * p];
            matmul(
                ic,
                k,
                p,
                xb,
                Layout::Normal,
                &cols,
                Layout::Transposed,
                dw,
                true,
            );
        }
    }
    want_dx.then(|| {
        let adjoint = Conv2d {
            weight: ct.weight.clone(),
            bias: None,
            stride: ct.stride,
            padding: ct.padding,
            groups: 1,
            activation: Activation::None,
            dilation: 1,
        };
        let dx = ops::conv2d(dy, &adjoint).expect("the adjoint of a valid transposed conv fits");
        debug_assert_eq!(dx.shape(), x.shape());
        dx
    })
}
