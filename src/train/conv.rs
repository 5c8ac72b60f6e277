//! Reverse-mode gradients of convolution and transposed convolution, lowered to matrix
//! products with `im2col` / `col2im` (PyTorch semantics, zero padding). The forward passes are
//! the CPU backend's kernels ([`conv2d`], [`conv_transpose2d`]), run with a scratch kept across
//! calls.

use super::zeroed::{zeroed, zeroed_vec};
use crate::backend::cpu::conv::{
    conv2d_into, conv_transpose2d_into, im2col_tile, ConvScratch, Patches,
};
use crate::backend::cpu::dot_gemm::{self, add_dot_products, Rows};
use crate::backend::cpu::gemm::{matmul, sgemm, Layout, Strided, Threads};
use crate::backend::cpu::ops;
use crate::backend::cpu::phases::{self, Phases};
use crate::error::Result;
use crate::nn::graph::{Activation, Conv2d, ConvTranspose2d};
use crate::tensor::Tensor;
use rayon::prelude::*;
use std::cell::RefCell;

thread_local! {
    /// The backend's conv scratch of this thread with the thread count it was sized for, kept
    /// across calls: a fresh one per conv (what `ops::conv2d` does) is grown and zeroed on the
    /// calling thread every time.
    static SCRATCH: RefCell<(usize, ConvScratch)> = RefCell::new((0, ConvScratch::default()));
}

/// Runs `f` with this thread's kept scratch (a fresh one if it is in use further up the stack,
/// as when rayon runs another job on this thread while a conv waits).
fn with_scratch<T>(f: impl FnOnce(&mut ConvScratch) -> T) -> T {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut kept) => {
            let threads = rayon::current_num_threads();
            if kept.0 != threads {
                *kept = (threads, ConvScratch::new());
            }
            f(&mut kept.1)
        }
        Err(_) => f(&mut ConvScratch::new()),
    })
}

/// The CPU backend's convolution (`ops::conv2d`: same checks, same kernel) with the kept
/// scratch and an output zeroed in parallel.
pub(crate) fn conv2d(x: &Tensor, conv: &Conv2d) -> Result<Tensor> {
    let mut out = zeroed(ops::conv2d_output_shape(x.shape(), conv)?);
    with_scratch(|s| conv2d_into(x.data(), x.shape(), conv, out.data_mut(), s));
    Ok(out)
}

/// The CPU backend's transposed convolution (`ops::conv_transpose2d`), as [`conv2d`].
pub(crate) fn conv_transpose2d(x: &Tensor, conv: &ConvTranspose2d) -> Result<Tensor> {
    let mut out = zeroed(ops::conv_transpose2d_output_shape(x.shape(), conv)?);
    with_scratch(|s| conv_transpose2d_into(x.data(), x.shape(), conv, out.data_mut(), s));
    Ok(out)
}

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
    /// The im2col window (the stride is the images').
    fn patches(&self) -> Patches {
        Patches {
            kernel: (self.kh, self.kw),
            pad: self.pad,
            dilation: self.dilation,
            ow: self.ow,
        }
    }
    /// Source pixel of window offset `(ky, kx)` at output `(oy, ox)`, if inside the image.
    #[inline]
    fn src(&self, oy: usize, ox: usize, ky: usize, kx: usize) -> Option<(usize, usize)> {
        let y = (oy * self.stride + ky * self.dilation).checked_sub(self.pad)?;
        let x = (ox * self.stride + kx * self.dilation).checked_sub(self.pad)?;
        (y < self.h && x < self.w).then_some((y, x))
    }
}

/// Adjoint of the im2col lowering: scatters-and-adds the `(c·kh·kw) × (oh·ow)` column matrix
/// `cols` into `img` (`c×h×w`, channels in parallel).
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
    let pointwise = conv.kernel() == (1, 1) && conv.stride == 1 && conv.padding == 0;
    let dx = want_dx
        .then(|| {
            if pointwise {
                Some(pointwise_input_grad(conv, x.shape(), dy))
            } else {
                dense_input_grad(conv, x.shape(), dy)
            }
        })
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

/// `dx` of an ungrouped 1×1 conv with stride 1 and no padding: `dx_b = Wᵀ·dy_b` per sample,
/// one product on the parallel gemm straight into `dx` (the transposed conv's scatter pass
/// would only copy).
fn pointwise_input_grad(conv: &Conv2d, xs: [usize; 4], dy: &Tensor) -> Tensor {
    let [n, cin, h, w] = xs;
    let oc = dy.c();
    let p = h * w;
    let mut dx = zeroed(xs);
    for b in 0..n {
        matmul(
            cin,
            p,
            oc,
            conv.weight.data(),
            Layout::Transposed,
            &dy.data()[b * oc * p..][..oc * p],
            Layout::Normal,
            &mut dx.data_mut()[b * cin * p..][..cin * p],
            false,
            Threads::Auto,
        );
    }
    dx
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
    let full = conv_transpose2d(dy, &adjoint).ok()?;
    let [_, _, fh, fw] = full.shape();
    if (fh, fw) == (h, w) {
        return Some(full);
    }
    let mut dx = zeroed(xs);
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
    dw: Option<&mut [f32]>,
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
    if let Some(dw) = dw {
        let images = Images {
            c: g.c,
            h,
            w,
            stride: g.stride,
            patches: g.patches(),
        };
        for gi in 0..groups {
            let blocks: Vec<(&[f32], &[f32])> = (0..n)
                .map(|b| {
                    (
                        &dy.data()[(b * oc + gi * ocg) * p..][..ocg * p],
                        &x.data()[(b * cin + gi * g.c) * h * w..][..g.c * h * w],
                    )
                })
                .collect();
            add_patch_products(
                ocg,
                k,
                p,
                images,
                &blocks,
                &mut dw[gi * ocg * k..][..ocg * k],
            );
        }
    }
    let mut dx = want_dx.then(|| zeroed(x.shape()));
    let mut cols = vec![0.0; if want_dx { k * p } else { 0 }];
    let wdata = conv.weight.data();
    for b in 0..n {
        for gi in 0..groups {
            let dyg = &dy.data()[(b * oc + gi * ocg) * p..][..ocg * p];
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
                    Threads::Auto,
                );
                let dxg = &mut dx.data_mut()[(b * cin + gi * g.c) * h * w..][..g.c * h * w];
                col2im(&cols, &g, dxg);
            }
        }
    }
    dx
}

/// Partial sums a weight gradient is split into: a fixed count (not the thread count), so the
/// order of the additions, and hence the trained weights, is the same on every machine and run.
const WEIGHT_GRAD_PARTS: usize = 8;

/// Output columns per im2col tile of a weight gradient: about 256 KiB of patches, and at least
/// 256 so that each product is deep enough to pay for packing its operands.
fn tile_cols(k: usize, p: usize) -> usize {
    (65_536 / k.max(1)).clamp(256, 2048).min(p).max(1)
}

/// The images a weight gradient reads its patches from: `c` planes of `h×w` under windows
/// `patches` with stride `stride`.
#[derive(Clone, Copy, Debug)]
struct Images {
    c: usize,
    h: usize,
    w: usize,
    stride: usize,
    patches: Patches,
}

/// `dw (m×k) += Σ_b lhs_b · colsᵀ(img_b)` over the `(lhs_b, img_b)` pairs of `blocks`, where
/// `lhs_b` is `m×p` and `cols(img_b)` the `k×p` im2col matrix of `img_b` (`images`; the CPU
/// backend's im2col tiles, on the images split by the stride first), each tile's product on
/// the AVX-512 dot-product kernel (`backend::cpu::dot_gemm`; the `gemm` crate elsewhere).
/// Column tiles of every block are shared out over [`WEIGHT_GRAD_PARTS`] partial sums that run
/// in parallel and are added in a fixed order.
fn add_patch_products(
    m: usize,
    k: usize,
    p: usize,
    images: Images,
    blocks: &[(&[f32], &[f32])],
    dw: &mut [f32],
) {
    let t = tile_cols(k, p);
    let tiles: Vec<(usize, usize, usize)> = (0..blocks.len())
        .flat_map(|b| (0..p).step_by(t).map(move |c0| (b, c0, t.min(p - c0))))
        .collect();
    if tiles.is_empty() || m == 0 || k == 0 {
        return;
    }
    let Images {
        c, h, w, stride, ..
    } = images;
    let split = stride > 1;
    let split_len = if split {
        phases::split_len(c, h, w, stride)
    } else {
        0
    };
    let mut split_buf = zeroed_vec(blocks.len() * split_len);
    if split {
        split_buf
            .par_chunks_mut(split_len)
            .zip(blocks)
            .for_each(|(dst, &(_, img))| {
                phases::split(img, c, (h, w), stride, dst);
            });
    }
    let source = |b: usize| {
        if split {
            Phases::from_split(&split_buf[b * split_len..][..split_len], c, (h, w), stride)
        } else {
            Phases::whole(blocks[b].1, c, h, w)
        }
    };
    let per_part = tiles.len().div_ceil(WEIGHT_GRAD_PARTS);
    let partials: Vec<Vec<f32>> = tiles
        .par_chunks(per_part)
        .map(|part| {
            let mut acc = vec![0.0f32; m * k];
            let mut cols = vec![0.0f32; k * t];
            for &(b, c0, len) in part {
                let src = blocks[b].0;
                im2col_tile(&source(b), images.patches, c0, len, &mut cols[..k * len]);
                if dot_gemm::available() {
                    // SAFETY: AVX-512F checked; `a` is columns `c0 .. c0 + len` of the `m×p`
                    // block `src` (rows p apart), `b` the `k×len` tile, `c` this part's own
                    // `m×k` sum.
                    unsafe {
                        add_dot_products(
                            m,
                            k,
                            len,
                            Rows {
                                ptr: src[c0..].as_ptr(),
                                stride: p,
                            },
                            Rows {
                                ptr: cols.as_ptr(),
                                stride: len,
                            },
                            Rows {
                                ptr: acc.as_mut_ptr(),
                                stride: k,
                            },
                        );
                    }
                    continue;
                }
                // SAFETY: lhs is columns `c0 .. c0 + len` of the `m×p` block `src` (rows p
                // apart), rhs the `k×len` tile read transposed, dst this part's own `m×k` sum.
                unsafe {
                    sgemm(
                        m,
                        k,
                        len,
                        Strided::rows(acc.as_mut_ptr(), k),
                        true,
                        Strided::rows(src[c0..].as_ptr(), p),
                        Strided {
                            ptr: cols.as_ptr(),
                            rs: 1,
                            cs: len,
                        },
                        Threads::One,
                    );
                }
            }
            acc
        })
        .collect();
    // Element chunks in parallel; each element adds the parts in their fixed order.
    const CHUNK: usize = 16 * 1024;
    dw[..m * k]
        .par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(ci, d)| {
            for part in &partials {
                for (d, v) in d.iter_mut().zip(&part[ci * CHUNK..]) {
                    *d += v;
                }
            }
        });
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
                                        acc += dot(grow, xrow);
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
        let mut dx = zeroed(x.shape());
        dx.data_mut()
            .par_chunks_mut(h * w)
            .enumerate()
            .for_each(|(plane, dst)| {
                let (b, gi) = (plane / cin, plane % cin);
                dst.copy_from_slice(&per_channel[gi].0[b * h * w..][..h * w]);
            });
        dx
    })
}

/// `Σ a·b` in eight independent lanes (a single running sum would keep the compiler from
/// vectorising the loop).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (ac, bc) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ac.zip(bc) {
        for i in 0..8 {
            lanes[i] += x[i] * y[i];
        }
    }
    lanes.iter().sum::<f32>() + tail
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
        let images = Images {
            c: oc,
            h: oh,
            w: ow,
            stride: g.stride,
            patches: g.patches(),
        };
        let blocks: Vec<(&[f32], &[f32])> = (0..n)
            .map(|b| {
                (
                    &x.data()[b * ic * p..][..ic * p],
                    &dy.data()[b * oc * oh * ow..][..oc * oh * ow],
                )
            })
            .collect();
        add_patch_products(ic, k, p, images, &blocks, dw);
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
        let dx = conv2d(dy, &adjoint).expect("the adjoint of a valid transposed conv fits");
        debug_assert_eq!(dx.shape(), x.shape());
        dx
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tiled weight gradient equals the f64 sum
    /// `dW[o, c, ky, kx] = Σ_b Σ_(oy, ox) dy[b, o, oy, ox] · x[b, c, oy·s + ky·d − p, ox·s + kx·d − p]`
    /// on odd sizes with several tiles per image (in the first case more tiles than partial
    /// sums, so a partial sum adds several), stride, padding and dilation.
    #[test]
    fn tiled_weight_gradient_matches_f64_sum() {
        // (n, c, h, w, oc, k, stride, pad, dilation)
        for (n, c, h, w, oc, k, s, p, d) in [
            (3, 16, 41, 37, 7, 3, 1, 1, 1),
            (2, 8, 39, 45, 3, 5, 2, 2, 1),
            (1, 12, 33, 29, 5, 3, 1, 2, 2),
            (1, 2, 151, 160, 3, 3, 3, 1, 2),
        ] {
            let oh = (h + 2 * p - d * (k - 1) - 1) / s + 1;
            let ow = (w + 2 * p - d * (k - 1) - 1) / s + 1;
            let x = Tensor::random([n, c, h, w], 1, -1.0, 1.0);
            let dy = Tensor::random([n, oc, oh, ow], 2, -1.0, 1.0);
            let rows = c * k * k;
            let q = oh * ow;
            assert!(
                q > tile_cols(rows, q),
                "one tile per image would not test the tiling"
            );
            let blocks: Vec<(&[f32], &[f32])> = (0..n)
                .map(|b| {
                    (
                        &dy.data()[b * oc * q..][..oc * q],
                        &x.data()[b * c * h * w..][..c * h * w],
                    )
                })
                .collect();
            let mut dw = vec![0.5f32; oc * rows];
            let images = Images {
                c,
                h,
                w,
                stride: s,
                patches: Patches {
                    kernel: (k, k),
                    pad: p,
                    dilation: d,
                    ow,
                },
            };
            add_patch_products(oc, rows, q, images, &blocks, &mut dw);
            for o in 0..oc {
                for ci in 0..c {
                    for ky in 0..k {
                        for kx in 0..k {
                            let mut want = 0.5f64;
                            for b in 0..n {
                                for oy in 0..oh {
                                    for ox in 0..ow {
                                        let y = (oy * s + ky * d) as isize - p as isize;
                                        let xx = (ox * s + kx * d) as isize - p as isize;
                                        if y < 0 || xx < 0 || y >= h as isize || xx >= w as isize {
                                            continue;
                                        }
                                        let xv = x.plane(b, ci)[y as usize * w + xx as usize];
                                        want += dy.plane(b, o)[oy * ow + ox] as f64 * xv as f64;
                                    }
                                }
                            }
                            let got = dw[o * rows + (ci * k + ky) * k + kx] as f64;
                            assert!(
                                (got - want).abs() < 1e-3 * (1.0 + want.abs()),
                                "case {:?}: dW[{o},{ci},{ky},{kx}] = {got}, want {want}",
                                (n, c, h, w, oc, k, s, p, d)
                            );
                        }
                    }
                }
            }
        }
    }

    /// The eight-lane dot product equals the f64 sum on lengths around the lane width.
    #[test]
    fn lane_dot_matches_f64_sum() {
        for len in [0, 1, 7, 8, 9, 17, 100] {
            let a = Tensor::random([1, 1, 1, len.max(1)], 3, -1.0, 1.0).into_data();
            let b = Tensor::random([1, 1, 1, len.max(1)], 4, -1.0, 1.0).into_data();
            let want: f64 = (0..len).map(|i| a[i] as f64 * b[i] as f64).sum();
            let got = dot(&a[..len], &b[..len]) as f64;
            assert!((got - want).abs() < 1e-5, "len {len}: {got} vs {want}");
        }
    }
}
