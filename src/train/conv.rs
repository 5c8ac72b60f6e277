//! Reverse-mode gradients of convolution and transposed convolution, lowered to matrix
//! products with `im2col` / `col2im` (PyTorch semantics, zero padding). The forward passes are
//! the CPU backend's.

use super::gemm::{matmul, Layout};
use crate::nn::graph::{Conv2d, ConvTranspose2d};
use crate::tensor::Tensor;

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
        let y = (oy * self.stride + ky).checked_sub(self.pad)?;
        let x = (ox * self.stride + kx).checked_sub(self.pad)?;
        (y < self.h && x < self.w).then_some((y, x))
    }
}

/// Lowers `img` (`c×h×w`) to the `(c·kh·kw) × (oh·ow)` column matrix `out`.
pub(crate) fn im2col(img: &[f32], g: &Window, out: &mut [f32]) {
    let p = g.cols();
    for c in 0..g.c {
        let plane = &img[c * g.h * g.w..(c + 1) * g.h * g.w];
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let row = &mut out[((c * g.kh + ky) * g.kw + kx) * p..][..p];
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
    }
}

/// Adjoint of [`im2col`]: scatters-and-adds the column matrix `cols` into `img` (`c×h×w`).
pub(crate) fn col2im(cols: &[f32], g: &Window, img: &mut [f32]) {
    let p = g.cols();
    for c in 0..g.c {
        let plane = &mut img[c * g.h * g.w..(c + 1) * g.h * g.w];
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
    }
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
    }
}

/// Gradients of a conv (without its epilogue): returns `dx` when `want_dx`, and adds `dW`, `db` into
/// `dw` / `db` when given.
pub(crate) fn conv2d_backward(
    conv: &Conv2d,
    x: &Tensor,
    dy: &Tensor,
    want_dx: bool,
    mut dw: Option<&mut [f32]>,
    mut db: Option<&mut [f32]>,
) -> Option<Tensor> {
    let [n, cin, h, w] = x.shape();
    let [_, oc, oh, ow] = dy.shape();
    let g = conv_window(conv, h, w, oh, ow);
    let groups = conv.groups;
    let ocg = oc / groups;
    let (k, p) = (g.rows(), g.cols());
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
        if let Some(db) = db.as_deref_mut() {
            for (o, d) in db.iter_mut().enumerate() {
                *d += dy.data()[(b * oc + o) * p..][..p].iter().sum::<f32>();
            }
        }
    }
    dx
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
    }
}

/// Gradients of a transposed conv (see [`conv2d_backward`] for the arguments).
pub(crate) fn conv_transpose2d_backward(
    ct: &ConvTranspose2d,
    x: &Tensor,
    dy: &Tensor,
    want_dx: bool,
    mut dw: Option<&mut [f32]>,
    mut db: Option<&mut [f32]>,
) -> Option<Tensor> {
    let [n, ic, ih, iw] = x.shape();
    let [_, oc, oh, ow] = dy.shape();
    let g = convt_window(ct, ih, iw, oh, ow);
    let (k, p) = (g.rows(), g.cols());
    let mut dx = want_dx.then(|| Tensor::zeros(x.shape()));
    let mut cols = vec![0.0; k * p];
    for b in 0..n {
        let dyb = &dy.data()[b * oc * oh * ow..][..oc * oh * ow];
        im2col(dyb, &g, &mut cols);
        if let Some(dx) = dx.as_mut() {
            let dxb = &mut dx.data_mut()[b * ic * p..][..ic * p];
            matmul(
                ic,
                p,
                k,
                ct.weight.data(),
                Layout::Normal,
                &cols,
                Layout::Normal,
                dxb,
                false,
            );
        }
        if let Some(dw) = dw.as_deref_mut() {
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
        if let Some(db) = db.as_deref_mut() {
            for (o, d) in db.iter_mut().enumerate() {
                *d += dyb[o * oh * ow..][..oh * ow].iter().sum::<f32>();
            }
        }
    }
    dx
}
