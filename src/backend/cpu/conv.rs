//! Convolution kernels of the CPU backend.
//!
//! * Dense, grouped and pointwise convolutions are GEMMs (the `gemm` crate): per image and group,
//!   `out[ocg × OH·OW] = W[ocg × icg·kh·kw] · col[icg·kh·kw × OH·OW]`, where `col` is the
//!   im2col matrix (a 1×1 stride-1 unpadded conv reads the input directly, no im2col). The
//!   output columns are cut into tiles that the worker threads take one at a time, each with
//!   its own im2col buffer, so the patches of a tile are still in cache when the GEMM reads them.
//! * Depthwise convolutions (one input channel per group) are a direct loop over output planes.
//! * Transposed convolutions are a GEMM (`col = Wᵀ · x`) followed by a gathering col2im.
//!
//! Bias and the fused activation are applied as an epilogue while the tile is hot. Shapes are
//! validated by the callers (`ops.rs`); these kernels assume consistent arguments.

use crate::nn::graph::{Activation, Conv2d, ConvTranspose2d};
use crate::tensor::Shape;
use gemm::Parallelism;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Target number of `f32`s in one tile's im2col block (fits a core's L2 with room for the
/// packed GEMM operands).
const TILE_FLOATS: usize = 96 * 1024;
/// Smallest and largest column-tile widths.
const MIN_TILE_COLS: usize = 64;
const MAX_TILE_COLS: usize = 2048;

/// Per-worker im2col / col2im buffers, allocated once (by a plan at compile time) and reused.
#[derive(Debug, Default)]
pub struct ConvScratch {
    bufs: Vec<Vec<f32>>,
}

impl ConvScratch {
    /// One (empty) buffer per rayon worker thread.
    pub fn new() -> Self {
        Self {
            bufs: (0..rayon::current_num_threads().max(1))
                .map(|_| Vec::new())
                .collect(),
        }
    }

    /// Grows the buffers so [`conv2d_into`] on an input of shape `xs` allocates nothing.
    pub fn reserve_conv2d(&mut self, xs: Shape, conv: &Conv2d) {
        let s = Strategy::of(xs, conv, self.bufs.len());
        match s {
            Strategy::Depthwise => {}
            Strategy::Gemm { im2col, tile, .. } => {
                if im2col {
                    let need = s.k() * tile;
                    for b in &mut self.bufs {
                        grow(b, need);
                    }
                }
            }
        }
    }

    /// Grows the first buffer so [`conv_transpose2d_into`] on `xs` allocates nothing.
    pub fn reserve_conv_transpose2d(&mut self, xs: Shape, conv: &ConvTranspose2d) {
        let [_, oc, kh, kw] = conv.weight.shape();
        grow(&mut self.bufs[0], oc * kh * kw * xs[2] * xs[3]);
    }

    /// Floats held across all buffers.
    pub fn capacity(&self) -> usize {
        self.bufs.iter().map(Vec::len).sum()
    }
}

fn grow(b: &mut Vec<f32>, need: usize) {
    if b.len() < need {
        b.resize(need, 0.0);
    }
}

/// How a conv is executed.
#[derive(Clone, Copy, Debug)]
enum Strategy {
    /// One input channel per group: direct loop.
    Depthwise,
    /// im2col (unless 1×1 stride-1 unpadded) + GEMM.
    Gemm {
        /// Whether an im2col buffer is needed.
        im2col: bool,
        /// Column-tile width.
        tile: usize,
        /// Rows of the im2col matrix (`icg·kh·kw`).
        k: usize,
        /// Tiles run in parallel (GEMM single-threaded) rather than one GEMM using all threads.
        tiled: bool,
    },
}

impl Strategy {
    fn of(xs: Shape, conv: &Conv2d, workers: usize) -> Self {
        let [n, _, _, _] = xs;
        let [_, icg, kh, kw] = conv.weight.shape();
        if icg == 1 {
            return Strategy::Depthwise;
        }
        let (oh, ow) = conv.output_hw(xs[2], xs[3]).unwrap_or((1, 1));
        let ohw = oh * ow;
        let k = icg * kh * kw;
        let im2col = !(kh == 1 && kw == 1 && conv.stride == 1 && conv.padding == 0);
        let tile = (TILE_FLOATS / k)
            .next_multiple_of(16)
            .clamp(MIN_TILE_COLS, MAX_TILE_COLS);
        let tiles = n * conv.groups * ohw.div_ceil(tile);
        if tiles >= 2 * workers || workers == 1 {
            Strategy::Gemm {
                im2col,
                tile: tile.min(ohw),
                k,
                tiled: true,
            }
        } else {
            Strategy::Gemm {
                im2col,
                tile: ohw,
                k,
                tiled: false,
            }
        }
    }

    fn k(&self) -> usize {
        match *self {
            Strategy::Depthwise => 0,
            Strategy::Gemm { k, .. } => k,
        }
    }
}

/// Raw pointer shared by workers that write disjoint parts of one buffer.
#[derive(Clone, Copy)]
struct SharedMut(*mut f32);
// SAFETY: every user writes a region no other worker touches (documented at each use).
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

impl SharedMut {
    /// The pointer (a method, so closures capture the whole `Sync` wrapper).
    fn get(self) -> *mut f32 {
        self.0
    }
}

/// `dst[m×n] (row stride dst_rs) = lhs[m×k] (strides lhs_rs, lhs_cs) · rhs[k×n] (row stride
/// rhs_rs)`; columns of dst and rhs are contiguous.
///
/// # Safety
/// The pointers must address the full strided extents described by the arguments, and `dst`
/// must not overlap `lhs` or `rhs` nor be written concurrently by anyone else.
#[allow(clippy::too_many_arguments)]
unsafe fn sgemm(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: usize,
    lhs: *const f32,
    lhs_rs: usize,
    lhs_cs: usize,
    rhs: *const f32,
    rhs_rs: usize,
    par: Parallelism,
) {
    gemm::gemm(
        m,
        n,
        k,
        dst,
        1,
        dst_rs as isize,
        false,
        lhs,
        lhs_cs as isize,
        lhs_rs as isize,
        rhs,
        1,
        rhs_rs as isize,
        0.0,
        1.0,
        false,
        false,
        false,
        par,
    );
}

/// The `[lo, hi)` range of output positions `o` (of `n_out`) for which
/// `o·stride + k − pad` falls inside `[0, n_in)`.
#[inline]
fn valid_range(n_out: usize, n_in: usize, stride: usize, k: usize, pad: usize) -> (usize, usize) {
    // o·s + k ≥ pad  ⇔  o ≥ ceil((pad − k)/s)
    let lo = if pad > k {
        (pad - k).div_ceil(stride)
    } else {
        0
    };
    // o·s + k − pad ≤ n_in − 1  ⇔  o ≤ (n_in − 1 + pad − k)/s
    let hi = if n_in + pad > k {
        ((n_in - 1 + pad - k) / stride + 1).min(n_out)
    } else {
        0
    };
    (lo.min(hi), hi)
}

/// Applies bias and activation to `row` (one output channel's slice).
#[inline]
fn epilogue(row: &mut [f32], bias: f32, act: Activation) {
    match act {
        Activation::None => row.iter_mut().for_each(|v| *v += bias),
        Activation::Relu => row.iter_mut().for_each(|v| *v = (*v + bias).max(0.0)),
        Activation::LeakyRelu(a) => row.iter_mut().for_each(|v| {
            let t = *v + bias;
            *v = if t >= 0.0 { t } else { a * t };
        }),
        Activation::Sigmoid => row
            .iter_mut()
            .for_each(|v| *v = 1.0 / (1.0 + (-(*v + bias)).exp())),
    }
}

/// Fills `col[k × cols]` (row-major) with the im2col patches of output columns
/// `col0 .. col0 + cols` of one image/group; `x` holds the group's `icg` input planes.
#[allow(clippy::too_many_arguments)]
fn im2col_tile(
    x: &[f32],
    (h, w): (usize, usize),
    (kh, kw): (usize, usize),
    (stride, pad): (usize, usize),
    ow: usize,
    col0: usize,
    cols: usize,
    col: &mut [f32],
) {
    let icg = x.len() / (h * w);
    for ci in 0..icg {
        let plane = &x[ci * h * w..(ci + 1) * h * w];
        for ky in 0..kh {
            for kx in 0..kw {
                let r = (ci * kh + ky) * kw + kx;
                let dst = &mut col[r * cols..(r + 1) * cols];
                let (xlo, xhi) = valid_range(ow, w, stride, kx, pad);
                let mut j = 0;
                while j < cols {
                    let pos = col0 + j;
                    let (oy, ox0) = (pos / ow, pos % ow);
                    let seg = (ow - ox0).min(cols - j);
                    let out = &mut dst[j..j + seg];
                    let iy = (oy * stride + ky) as isize - pad as isize;
                    if iy < 0 || iy >= h as isize {
                        out.fill(0.0);
                    } else {
                        let src = &plane[iy as usize * w..(iy as usize + 1) * w];
                        let a = xlo.clamp(ox0, ox0 + seg);
                        let b = xhi.clamp(a, ox0 + seg);
                        out[..a - ox0].fill(0.0);
                        out[b - ox0..].fill(0.0);
                        let base = kx as isize - pad as isize;
                        if stride == 1 {
                            let s0 = (a as isize + base) as usize;
                            out[a - ox0..b - ox0].copy_from_slice(&src[s0..s0 + (b - a)]);
                        } else {
                            for (o, v) in out[a - ox0..b - ox0].iter_mut().enumerate() {
                                *v = src[(((a + o) * stride) as isize + base) as usize];
                            }
                        }
                    }
                    j += seg;
                }
            }
        }
    }
}

/// 2-D convolution of `x` (shape `xs`, already validated against `conv`) into `out`
/// (the `[n, oc, oh, ow]` output), with bias and fused activation.
pub fn conv2d_into(
    x: &[f32],
    xs: Shape,
    conv: &Conv2d,
    out: &mut [f32],
    scratch: &mut ConvScratch,
) {
    let [n, ic, h, w] = xs;
    let (oh, ow) = conv
        .output_hw(h, w)
        .expect("conv2d_into: shapes validated by the caller");
    let ohw = oh * ow;
    let oc = conv.out_channels();
    let g = conv.groups;
    let (ocg, icg) = (oc / g, ic / g);
    let (kh, kw) = conv.kernel();
    let wt = conv.weight.data();
    let bias = |o: usize| conv.bias.as_ref().map_or(0.0, |b| b[o]);
    let act = conv.activation;
    debug_assert_eq!(out.len(), n * oc * ohw);

    let strategy = Strategy::of(xs, conv, scratch.bufs.len());
    let (im2col, tile, k, tiled) = match strategy {
        Strategy::Depthwise => {
            depthwise_into(x, xs, conv, (oh, ow), out);
            return;
        }
        Strategy::Gemm {
            im2col,
            tile,
            k,
            tiled,
        } => (im2col, tile, k, tiled),
    };
    scratch.reserve_conv2d(xs, conv);
    let tiles_per_plane = ohw.div_ceil(tile);
    let total = n * g * tiles_per_plane;
    let out_ptr = SharedMut(out.as_mut_ptr());

    // Runs tile `t` with `buf` as its im2col buffer, GEMM parallelism `par`.
    let run_tile = |t: usize, buf: &mut [f32], par: Parallelism| {
        let (ng, ti) = (t / tiles_per_plane, t % tiles_per_plane);
        let (b, gi) = (ng / g, ng % g);
        let col0 = ti * tile;
        let cols = tile.min(ohw - col0);
        let xg = &x[(b * ic + gi * icg) * h * w..(b * ic + (gi + 1) * icg) * h * w];
        let (rhs, rhs_rs) = if im2col {
            im2col_tile(
                xg,
                (h, w),
                (kh, kw),
                (conv.stride, conv.padding),
                ow,
                col0,
                cols,
                &mut buf[..k * cols],
            );
            (buf.as_ptr(), cols)
        } else {
            (xg[col0..].as_ptr(), h * w)
        };
        let dst_off = (b * oc + gi * ocg) * ohw + col0;
        // SAFETY: tile t writes rows gi·ocg..(gi+1)·ocg of image b, columns col0..col0+cols —
        // a region no other tile touches; lhs/rhs extents follow from the validated shapes.
        unsafe {
            let dst = out_ptr.get().add(dst_off);
            sgemm(
                ocg,
                cols,
                k,
                dst,
                ohw,
                wt[gi * ocg * k..].as_ptr(),
                k,
                1,
                rhs,
                rhs_rs,
                par,
            );
            for o in 0..ocg {
                let row = std::slice::from_raw_parts_mut(dst.add(o * ohw), cols);
                epilogue(row, bias(gi * ocg + o), act);
            }
        }
    };

    if tiled {
        let next = AtomicUsize::new(0);
        scratch.bufs.par_iter_mut().for_each(|buf| loop {
            let t = next.fetch_add(1, Ordering::Relaxed);
            if t >= total {
                break;
            }
            run_tile(t, buf, Parallelism::None);
        });
    } else {
        let threads = rayon::current_num_threads();
        let buf = &mut scratch.bufs[0];
        for t in 0..total {
            run_tile(t, buf, Parallelism::Rayon(threads));
        }
    }
}

/// Depthwise (one input channel per group, `ocg` outputs per group) direct convolution.
fn depthwise_into(x: &[f32], xs: Shape, conv: &Conv2d, (oh, ow): (usize, usize), out: &mut [f32]) {
    let [_, ic, h, w] = xs;
    let oc = conv.out_channels();
    let ocg = oc / conv.groups;
    let (kh, kw) = conv.kernel();
    let (s, p) = (conv.stride, conv.padding);
    let wt = conv.weight.data();
    let act = conv.activation;
    out.par_chunks_mut(oh * ow)
        .enumerate()
        .for_each(|(plane_idx, dst)| {
            let (b, o) = (plane_idx / oc, plane_idx % oc);
            let ci = o / ocg;
            let src = &x[(b * ic + ci) * h * w..(b * ic + ci + 1) * h * w];
            let wo = &wt[o * kh * kw..(o + 1) * kh * kw];
            dst.fill(0.0);
            let ranges: Vec<(usize, usize)> =
                (0..kw).map(|kx| valid_range(ow, w, s, kx, p)).collect();
            for oy in 0..oh {
                let drow = &mut dst[oy * ow..(oy + 1) * ow];
                for ky in 0..kh {
                    let iy = (oy * s + ky) as isize - p as isize;
                    if iy < 0 || iy >= h as isize {
                        continue;
                    }
                    let srow = &src[iy as usize * w..(iy as usize + 1) * w];
                    for (kx, &(lo, hi)) in ranges.iter().enumerate() {
                        let wv = wo[ky * kw + kx];
                        let base = kx as isize - p as isize;
                        if s == 1 {
                            let s0 = (lo as isize + base) as usize;
                            for (d, &v) in drow[lo..hi].iter_mut().zip(&srow[s0..s0 + hi - lo]) {
                                *d += wv * v;
                            }
                        } else {
                            for (i, d) in drow[lo..hi].iter_mut().enumerate() {
                                *d += wv * srow[(((lo + i) * s) as isize + base) as usize];
                            }
                        }
                    }
                }
            }
            epilogue(dst, conv.bias.as_ref().map_or(0.0, |bv| bv[o]), act);
        });
}

/// Transposed convolution (PyTorch `ConvTranspose2d`, groups 1) of `x` (shape `xs`, validated)
/// into `out` (`[n, oc, oh, ow]`), with bias and fused activation.
pub fn conv_transpose2d_into(
    x: &[f32],
    xs: Shape,
    conv: &ConvTranspose2d,
    out: &mut [f32],
    scratch: &mut ConvScratch,
) {
    let [n, ic, h, w] = xs;
    let [_, oc, kh, kw] = conv.weight.shape();
    let (oh, ow) = conv
        .output_hw(h, w)
        .expect("conv_transpose2d_into: shapes validated by the caller");
    let (s, p) = (conv.stride, conv.padding);
    let hw = h * w;
    let rows = oc * kh * kw;
    scratch.reserve_conv_transpose2d(xs, conv);
    let col = &mut scratch.bufs[0][..rows * hw];
    let threads = rayon::current_num_threads();
    for b in 0..n {
        let xb = &x[b * ic * hw..(b + 1) * ic * hw];
        // col[rows × hw] = Wᵀ · x_b, W viewed as [ic × rows] row-major.
        // SAFETY: col holds rows·hw floats, the weight ic·rows, xb ic·hw; no overlap.
        unsafe {
            sgemm(
                rows,
                hw,
                ic,
                col.as_mut_ptr(),
                hw,
                conv.weight.data().as_ptr(),
                1,
                rows,
                xb.as_ptr(),
                hw,
                Parallelism::Rayon(threads),
            );
        }
        let col = &*col;
        out[b * oc * oh * ow..(b + 1) * oc * oh * ow]
            .par_chunks_mut(oh * ow)
            .enumerate()
            .for_each(|(o, dst)| {
                let bias = conv.bias.as_ref().map_or(0.0, |bv| bv[o]);
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut acc = 0.0f32;
                        for ky in 0..kh {
                            let ty = oy + p;
                            if ty < ky || (ty - ky) % s != 0 || (ty - ky) / s >= h {
                                continue;
                            }
                            let iy = (ty - ky) / s;
                            for kx in 0..kw {
                                let tx = ox + p;
                                if tx < kx || (tx - kx) % s != 0 || (tx - kx) / s >= w {
                                    continue;
                                }
                                let ix = (tx - kx) / s;
                                acc += col[((o * kh + ky) * kw + kx) * hw + iy * w + ix];
                            }
                        }
                        dst[oy * ow + ox] = acc;
                    }
                }
                epilogue(dst, bias, conv.activation);
            });
    }
}
