//! Convolution kernels of the CPU backend.
//!
//! * Dense, grouped and pointwise convolutions are GEMMs (the `gemm` crate, through
//!   [`super::gemm`]): per image and group,
//!   `out[ocg × OH·OW] = W[ocg × icg·kh·kw] · col[icg·kh·kw × OH·OW]`, where `col` is the
//!   im2col matrix (a 1×1 stride-1 unpadded conv reads the input directly, no im2col). The
//!   output columns are cut into tiles that the worker threads take one at a time, each with
//!   its own im2col buffer, so the patches of a tile are still in cache when the GEMM reads them.
//!   A strided conv first splits its input into stride phases ([`super::phases`]), so every
//!   im2col row is a contiguous copy. A tile's product is an [`EpilogueGemm`] on AVX-512 and
//!   a [`PanelGemm`] on AVX2 + FMA (inner dimension ≤ [`PANEL_MAX_K`]), both writing the output
//!   planes with bias and activation; otherwise the `gemm` crate's into a staging tile.
//! * A depthwise conv followed by a pointwise one is fused ([`separable_into`]): per band of
//!   rows, the depthwise output stays in cache for the product (on AVX2 a 3×3 stride-1
//!   depthwise conv writes it straight into the product's panels, [`depthwise_panels`]).
//! * Dense stride-1 convs with at most [`narrow_conv::MAX_OUTPUTS`] outputs and a kernel larger
//!   than 1×1 are direct too ([`narrow_conv`]): their im2col would dwarf the product.
//! * Depthwise convolutions (one input channel per group, several groups) are a direct loop over
//!   output planes; dilated ones (no model has them) take the im2col path, which handles any
//!   dilation. A one-channel input with one group (a thermal stem) is a dense conv: its output
//!   channels share every input load in the GEMM.
//! * When a conv has fewer column tiles than four per worker, their width is chosen so they end
//!   evenly over the workers ([`balanced_tile`]).
//! * Transposed convolutions are a GEMM (`col = Wᵀ · x`: on AVX-512 the [`EpilogueGemm`]
//!   reading `W` transposed, else the `gemm` crate) followed by a gathering col2im (per stride
//!   phase of the output, so the adds are contiguous, then interleaved).
//!
//! Bias and the fused activation are applied as an epilogue while the tile is hot. Shapes are
//! validated by the callers (`ops.rs`); these kernels assume consistent arguments.

use super::depthwise_panels::{self, PanelRow};
use super::epilogue_gemm::{self, EpilogueGemm, STREAM_FLOATS};
use super::gemm::{sgemm, Strided, Threads};
use super::isa::{self, Isa};
use super::narrow_conv;
use super::panel_gemm::{self, PackedWeights, PanelGemm};
use super::phases::{self, shifted_range, tap_phase, Phases};
use super::pool2x2;
use super::resize_rows::ResizeRows;
use crate::nn::graph::{Activation, Conv2d, ConvTranspose2d};
use crate::tensor::Shape;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Target number of `f32`s in one tile's im2col block (fits a core's L2 with room for the
/// packed GEMM operands).
const TILE_FLOATS: usize = 96 * 1024;
/// Smallest and largest column-tile widths.
const MIN_TILE_COLS: usize = 64;
const MAX_TILE_COLS: usize = 2048;
/// What one more tile costs, in columns of work ([`balanced_tile`]).
const TILE_OVERHEAD_COLS: usize = 16;
/// Deepest product (im2col rows) a tiled conv computes with a [`PanelGemm`]; deeper ones keep
/// the `gemm` crate, whose blocking of the inner dimension wins there (one thread, Zen 3, paired
/// runs: 5×5/2 64→128 at 120×160, k 1600, 2 % faster in panels; 128→256, k 3200, even;
/// 256→512, k 6400, 10 % slower).
const PANEL_MAX_K: usize = 2048;
/// Largest im2col matrix (in `f32`s) of the one-GEMM-per-plane path.
const WHOLE_MAX: usize = 4 << 20;

/// Per-worker im2col / col2im buffers, allocated once (by a plan at compile time) and reused.
#[derive(Debug, Default)]
pub struct ConvScratch {
    bufs: Vec<Vec<f32>>,
    /// The buffer one conv's workers share: a strided conv's input split into stride phases
    /// (see `phases`), a direct conv's padded input ([`Self::shared_and_workers`]).
    shared: Vec<f32>,
}

impl ConvScratch {
    /// One (empty) buffer per rayon worker thread.
    pub fn new() -> Self {
        Self {
            bufs: (0..rayon::current_num_threads().max(1))
                .map(|_| Vec::new())
                .collect(),
            shared: Vec::new(),
        }
    }

    /// Grows the buffers so [`conv2d_into`] on an input of shape `xs` allocates nothing.
    pub fn reserve_conv2d(&mut self, xs: Shape, conv: &Conv2d) {
        self.reserve_strategy(xs, conv, Strategy::of(xs, conv, self.bufs.len()));
    }

    /// Grows the buffers for `conv` on `xs` executed with `strategy`.
    fn reserve_strategy(&mut self, xs: Shape, conv: &Conv2d, strategy: Strategy) {
        let need = strategy.scratch_floats();
        let workers = match strategy {
            Strategy::Gemm { tiled: true, .. } | Strategy::Narrow { .. } => self.bufs.len(),
            _ => 1,
        };
        for b in &mut self.bufs[..workers] {
            grow(b, need);
        }
        if let Strategy::Gemm { direct: false, .. } = strategy {
            if conv.stride > 1 {
                let g = conv.groups;
                let split = phases::split_len(xs[1] / g, xs[2], xs[3], conv.stride);
                grow(&mut self.shared, xs[0] * g * split);
            }
        }
    }

    /// Grows every buffer so [`separable_into`] on an input of shape `xs` (the resized shape
    /// when the unit reads through `resize`), its bands going to `output`, allocates nothing.
    pub(crate) fn reserve_separable(
        &mut self,
        xs: Shape,
        resize: Option<&ResizeRows>,
        (dw, pw): (&Conv2d, &Conv2d),
        output: UnitOutput,
    ) {
        let bands = SeparableBands::of(xs, (dw, pw), BandProduct::best(), resize, output);
        let need = bands.buffer_floats();
        for b in &mut self.bufs {
            grow(b, need);
        }
    }

    /// Grows the buffers so [`conv_transpose2d_into`] on `xs` allocates nothing.
    pub fn reserve_conv_transpose2d(&mut self, xs: Shape, conv: &ConvTranspose2d) {
        let Ok(ohw) = conv.output_hw(xs[2], xs[3]) else {
            return;
        };
        let need = TransposeImage {
            conv,
            hw: (xs[2], xs[3]),
            ohw,
            band: transpose_band_rows(xs, conv),
        }
        .buffer_floats();
        let workers = if images_in_parallel(xs[0], self.bufs.len()) {
            self.bufs.len()
        } else {
            1
        };
        for b in &mut self.bufs[..workers] {
            grow(b, need);
        }
    }

    /// Every worker's buffer, each grown to at least `need` floats (for kernels outside this
    /// module that share the workers' scratch).
    pub(crate) fn worker_buffers(&mut self, need: usize) -> &mut [Vec<f32>] {
        for b in &mut self.bufs {
            grow(b, need);
        }
        &mut self.bufs
    }

    /// The buffer one conv's workers share (a direct conv's padded input), grown to at least
    /// `shared` floats, and every worker's buffer, each grown to at least `worker` floats.
    pub(crate) fn shared_and_workers(
        &mut self,
        shared: usize,
        worker: usize,
    ) -> (&mut [f32], &mut [Vec<f32>]) {
        grow(&mut self.shared, shared);
        for b in &mut self.bufs {
            grow(b, worker);
        }
        (&mut self.shared[..shared], &mut self.bufs)
    }

    /// Floats held across all buffers.
    pub fn capacity(&self) -> usize {
        self.bufs.iter().map(Vec::len).sum::<usize>() + self.shared.len()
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
    /// Few outputs, dense, stride 1 ([`narrow_conv`]): bands of `rows` output rows.
    Narrow { rows: usize, oc: usize, ow: usize },
    /// im2col + GEMM.
    Gemm {
        /// 1×1, stride 1, unpadded: the input planes are the im2col matrix.
        direct: bool,
        /// Column-tile width.
        tile: usize,
        /// Rows of the im2col matrix (`icg·kh·kw`).
        k: usize,
        /// Output channels per group (rows of the GEMM result).
        m: usize,
        /// Tiles run in parallel, each with a single-threaded GEMM that reads a contiguous
        /// im2col tile and writes a contiguous staging tile (copied out by the epilogue: far
        /// fewer cache/TLB conflicts than strided plane rows); otherwise one multi-threaded
        /// GEMM per image and group writes the output directly.
        tiled: bool,
        /// Tiled, and the tile's product is an [`EpilogueGemm`] writing the output planes
        /// (AVX-512): no staging tile.
        direct_product: bool,
        /// Tiled, and the tile's product is a [`PanelGemm`] writing the output planes (AVX2 +
        /// FMA): the tile is laid out in panels instead of a staging tile.
        panel_product: bool,
    },
}

impl Strategy {
    fn of(xs: Shape, conv: &Conv2d, workers: usize) -> Self {
        let [n, _, _, _] = xs;
        let [oc, icg, kh, kw] = conv.weight.shape();
        if icg == 1 && conv.groups > 1 && conv.dilation == 1 {
            return Strategy::Depthwise;
        }
        let (oh, ow) = conv.output_hw(xs[2], xs[3]).unwrap_or((1, 1));
        if narrow_conv::applies(conv) {
            let rows = narrow_conv::band_rows(oc, ow, oh);
            return Strategy::Narrow { rows, oc, ow };
        }
        let ohw = oh * ow;
        let k = icg * kh * kw;
        let m = oc / conv.groups.max(1);
        let direct = kh == 1 && kw == 1 && conv.stride == 1 && conv.padding == 0;
        // (A 1×1 kernel has one tap, so its dilation changes nothing.)
        let tile = (TILE_FLOATS / (k + m))
            .next_multiple_of(16)
            .clamp(MIN_TILE_COLS, MAX_TILE_COLS);
        let tiles = n * conv.groups * ohw.div_ceil(tile);
        // Whole-plane GEMMs only pay off with too few tiles to feed every worker, and only
        // while their im2col matrix stays modest.
        let tiled = tiles >= 2 * workers || workers == 1 || (!direct && k * ohw > WHOLE_MAX);
        let tile = if tiled {
            balanced_tile(ohw, n * conv.groups, tile, workers).min(ohw)
        } else {
            ohw
        };
        Strategy::Gemm {
            direct,
            tile,
            k,
            m,
            tiled,
            direct_product: tiled && epilogue_gemm::available(),
            panel_product: tiled
                && k <= PANEL_MAX_K
                && !epilogue_gemm::available()
                && panel_gemm::available(),
        }
    }

    /// Floats of scratch one worker needs.
    fn scratch_floats(&self) -> usize {
        match *self {
            Strategy::Depthwise => 0,
            Strategy::Narrow { rows, oc, ow } => rows * oc * ow,
            Strategy::Gemm {
                tiled: true,
                direct_product: true,
                tile,
                k,
                ..
            } => k * tile,
            Strategy::Gemm {
                tiled: true,
                panel_product: true,
                tile,
                k,
                ..
            } => k * tile + panel_gemm::panel_floats(k, tile),
            Strategy::Gemm {
                tiled: true,
                tile,
                k,
                m,
                ..
            } => (k + m) * tile,
            Strategy::Gemm {
                direct, tile, k, ..
            } => {
                if direct {
                    0
                } else {
                    k * tile
                }
            }
        }
    }
}

/// The column-tile width for `planes` output planes of `ohw` columns, near `tile`: with fewer
/// tiles than four per worker, the one (a multiple of 16 wide) whose tiles end most evenly over
/// the workers (five tiles on two workers leave one idle for a fifth of the time; two or four
/// do not), counting each tile as [`TILE_OVERHEAD_COLS`] columns more than it has (its pass
/// over the weights).
fn balanced_tile(ohw: usize, planes: usize, tile: usize, workers: usize) -> usize {
    let tiles = planes * ohw.div_ceil(tile);
    if workers <= 1 || tiles >= 4 * workers || tiles.is_multiple_of(workers) {
        return tile;
    }
    // Work of the busiest worker when tiles of width `t` are claimed in turn.
    let makespan = |t: usize| {
        let per_plane = ohw.div_ceil(t);
        let widths = (0..planes * per_plane).map(|i| t.min(ohw - (i % per_plane) * t));
        let mut load = vec![0; workers];
        for w in widths {
            *load.iter_mut().min().expect("workers > 1") += w + TILE_OVERHEAD_COLS;
        }
        load.into_iter().max().unwrap_or(0)
    };
    (1..=2 * tiles.div_ceil(planes))
        .map(|p| ohw.div_ceil(p).next_multiple_of(16).max(16))
        .min_by_key(|&t| (makespan(t), std::cmp::Reverse(t)))
        .unwrap_or(tile)
}

/// Raw pointer shared by workers that write disjoint parts of one buffer.
#[derive(Clone, Copy)]
pub(super) struct SharedMut(pub(super) *mut f32);
// SAFETY: every user writes a region no other worker touches (documented at each use).
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

impl SharedMut {
    /// The pointer (a method, so closures capture the whole `Sync` wrapper).
    pub(super) fn get(self) -> *mut f32 {
        self.0
    }
}

/// The `[lo, hi)` range of output positions `o` (of `n_out`) for which
/// `o·stride + k − pad` falls inside `[0, n_in)`.
#[inline]
pub(super) fn valid_range(
    n_out: usize,
    n_in: usize,
    stride: usize,
    k: usize,
    pad: usize,
) -> (usize, usize) {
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
pub(super) fn epilogue(row: &mut [f32], bias: f32, act: Activation) {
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
        Activation::Tanh => row.iter_mut().for_each(|v| *v = (*v + bias).tanh()),
    }
}

/// Writes `act(src + bias)` into `dst`.
#[inline]
fn epilogue_copy(dst: &mut [f32], src: &[f32], bias: f32, act: Activation) {
    let it = dst.iter_mut().zip(src);
    match act {
        Activation::None => it.for_each(|(d, &v)| *d = v + bias),
        Activation::Relu => it.for_each(|(d, &v)| *d = (v + bias).max(0.0)),
        Activation::LeakyRelu(a) => it.for_each(|(d, &v)| {
            let t = v + bias;
            *d = if t >= 0.0 { t } else { a * t };
        }),
        Activation::Sigmoid => it.for_each(|(d, &v)| *d = 1.0 / (1.0 + (-(v + bias)).exp())),
        Activation::Tanh => it.for_each(|(d, &v)| *d = (v + bias).tanh()),
    }
}

/// The window of an im2col: kernel size, padding, dilation (tap spacing) and output width; the
/// stride is that of the [`Phases`] it reads.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Patches {
    /// Kernel rows and columns.
    pub kernel: (usize, usize),
    /// Zero padding on every side.
    pub pad: usize,
    /// Spacing of the taps (1 when not dilated).
    pub dilation: usize,
    /// Output columns.
    pub ow: usize,
}

/// Fills `col[k × cols]` (row-major) with the im2col patches of output columns
/// `col0 .. col0 + cols` of one image/group, read from its input planes split by the stride
/// (`src`), so every row is made of contiguous copies.
pub(crate) fn im2col_tile(src: &Phases, g: Patches, col0: usize, cols: usize, col: &mut [f32]) {
    let (kh, kw) = g.kernel;
    let ow = g.ow;
    let tap = |k: usize| tap_phase((k * g.dilation) as isize - g.pad as isize, src.s);
    for ci in 0..src.c {
        for ky in 0..kh {
            let (ry, qy) = tap(ky);
            for kx in 0..kw {
                let (rx, qx) = tap(kx);
                let plane = src.plane(ry, rx, ci);
                let r = (ci * kh + ky) * kw + kx;
                let dst = &mut col[r * cols..(r + 1) * cols];
                let (xlo, xhi) = shifted_range(ow, src.ww, qx);
                let mut j = 0;
                while j < cols {
                    let pos = col0 + j;
                    let (oy, ox0) = (pos / ow, pos % ow);
                    let seg = (ow - ox0).min(cols - j);
                    let out = &mut dst[j..j + seg];
                    let iy = oy as isize + qy;
                    if iy < 0 || iy >= src.hh as isize {
                        out.fill(0.0);
                    } else {
                        let row = &plane[iy as usize * src.ww..][..src.ww];
                        let a = xlo.clamp(ox0, ox0 + seg);
                        let b = xhi.clamp(a, ox0 + seg);
                        out[..a - ox0].fill(0.0);
                        out[b - ox0..].fill(0.0);
                        if b > a {
                            let s0 = (a as isize + qx) as usize;
                            out[a - ox0..b - ox0].copy_from_slice(&row[s0..s0 + (b - a)]);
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
    conv2d_packed_into(x, xs, conv, None, out, scratch);
}

/// `conv`'s weights packed for its [`PanelGemm`] products (one block per group), where its
/// product on `xs` runs on panels (AVX2 + FMA), for a plan to pack once at compile.
pub(crate) fn panel_weights(
    xs: Shape,
    conv: &Conv2d,
    scratch: &ConvScratch,
) -> Option<Vec<PackedWeights>> {
    match Strategy::of(xs, conv, scratch.bufs.len()) {
        Strategy::Gemm {
            panel_product: true,
            k,
            m,
            ..
        } => Some(pack_groups(conv, m, k)),
        _ => None,
    }
}

/// Each group's `[m × k]` block of `conv`'s weights, packed for a [`PanelGemm`].
fn pack_groups(conv: &Conv2d, m: usize, k: usize) -> Vec<PackedWeights> {
    let wt = conv.weight.data();
    (0..conv.groups)
        .map(|gi| PackedWeights::new(&wt[gi * m * k..(gi + 1) * m * k], m, k))
        .collect()
}

/// [`conv2d_into`] with the [`panel_weights`] packed beforehand, if any (else they are packed
/// here when needed).
pub(crate) fn conv2d_packed_into(
    x: &[f32],
    xs: Shape,
    conv: &Conv2d,
    packed: Option<&[PackedWeights]>,
    out: &mut [f32],
    scratch: &mut ConvScratch,
) {
    let strategy = Strategy::of(xs, conv, scratch.bufs.len());
    conv2d_with(x, xs, conv, packed, out, scratch, strategy);
}

/// [`conv2d_packed_into`] executed with `strategy`.
fn conv2d_with(
    x: &[f32],
    xs: Shape,
    conv: &Conv2d,
    prepacked: Option<&[PackedWeights]>,
    out: &mut [f32],
    scratch: &mut ConvScratch,
    strategy: Strategy,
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

    let (direct, tile, k, tiled, direct_product, panel_product) = match strategy {
        Strategy::Depthwise => {
            depthwise_into(x, xs, conv, (oh, ow), out);
            return;
        }
        Strategy::Narrow { rows, .. } => {
            scratch.reserve_strategy(xs, conv, strategy);
            narrow_into(x, xs, conv, (oh, ow), rows, out, scratch);
            return;
        }
        Strategy::Gemm {
            direct,
            tile,
            k,
            tiled,
            direct_product,
            panel_product,
            ..
        } => (direct, tile, k, tiled, direct_product, panel_product),
    };
    scratch.reserve_strategy(xs, conv, strategy);
    let tiles_per_plane = ohw.div_ceil(tile);
    let total = n * g * tiles_per_plane;
    let patches = Patches {
        kernel: (kh, kw),
        pad: conv.padding,
        dilation: conv.dilation,
        ow,
    };
    let group_input =
        |b: usize, gi: usize| &x[(b * ic + gi * icg) * h * w..(b * ic + (gi + 1) * icg) * h * w];
    // A strided conv reads its input split into stride phases (see `phases`), one group's at a
    // time in the scratch.
    let s = conv.stride;
    let split = !direct && s > 1;
    let group_len = if split {
        phases::split_len(icg, h, w, s)
    } else {
        0
    };
    if split {
        scratch.shared[..n * g * group_len]
            .par_chunks_mut(group_len)
            .enumerate()
            .for_each(|(ng, dst)| {
                phases::split(group_input(ng / g, ng % g), icg, (h, w), s, dst);
            });
    }
    let split_buf = &scratch.shared;
    let group_phases = |b: usize, gi: usize| {
        if split {
            Phases::from_split(
                &split_buf[(b * g + gi) * group_len..][..group_len],
                icg,
                (h, w),
                s,
            )
        } else {
            Phases::whole(group_input(b, gi), icg, h, w)
        }
    };

    let packed_here: Vec<PackedWeights>;
    let packed: &[PackedWeights] = match prepacked {
        Some(p) if panel_product => p,
        _ if panel_product => {
            packed_here = pack_groups(conv, ocg, k);
            &packed_here
        }
        _ => &[],
    };
    if tiled {
        let out_ptr = SharedMut(out.as_mut_ptr());
        for_each_task(&mut scratch.bufs, total, |buf, t| {
            let (ng, ti) = (t / tiles_per_plane, t % tiles_per_plane);
            let (b, gi) = (ng / g, ng % g);
            let col0 = ti * tile;
            let cols = tile.min(ohw - col0);
            let xg = group_input(b, gi);
            let (col, stage) = buf.split_at_mut(k * tile);
            let col = &mut col[..k * cols];
            if panel_product {
                let panels = &mut stage[..panel_gemm::panel_floats(k, cols)];
                if direct {
                    for ci in 0..k {
                        let row = &xg[ci * h * w + col0..ci * h * w + col0 + cols];
                        panel_gemm::pack_row(row, ci, k, panels);
                    }
                } else {
                    im2col_tile(&group_phases(b, gi), patches, col0, cols, col);
                    for (kk, row) in col.chunks_exact(cols).enumerate() {
                        panel_gemm::pack_row(row, kk, k, panels);
                    }
                }
                let product = PanelGemm {
                    w: &packed[gi],
                    bias: conv.bias.as_deref().map(|bv| &bv[gi * ocg..(gi + 1) * ocg]),
                    act,
                };
                let first = (b * oc + gi * ocg) * ohw + col0;
                // SAFETY: `panel_product` is only set where AVX2 and FMA are available; tile
                // t alone writes columns col0..col0+cols of the ocg output planes of image b,
                // group gi (at stride ohw from `first`), inside `out`; panels holds the
                // tile's [k × cols] panels.
                unsafe { product.run(panels, cols, out_ptr.get().add(first), ohw) };
                return;
            }
            if direct {
                for (ci, row) in col.chunks_exact_mut(cols).enumerate() {
                    row.copy_from_slice(&xg[ci * h * w + col0..ci * h * w + col0 + cols]);
                }
            } else {
                im2col_tile(&group_phases(b, gi), patches, col0, cols, col);
            }
            if direct_product {
                let product = EpilogueGemm {
                    w: &wt[gi * ocg * k..(gi + 1) * ocg * k],
                    w_strides: (k, 1),
                    m: ocg,
                    k,
                    bias: conv.bias.as_deref().map(|bv| &bv[gi * ocg..(gi + 1) * ocg]),
                    act,
                    stream: oc * ohw >= STREAM_FLOATS,
                };
                let first = (b * oc + gi * ocg) * ohw + col0;
                // SAFETY: `direct_product` is only set where AVX-512F is available; tile t
                // alone writes columns col0..col0+cols of the ocg output planes of image b,
                // group gi (at stride ohw from `first`), inside `out`; col is [k × cols].
                unsafe { product.run(col, cols, cols, out_ptr.get().add(first), ohw) };
                return;
            }
            let stage = &mut stage[..ocg * cols];
            // SAFETY: lhs is the group's [ocg × k] weight block, rhs the [k × cols] tile,
            // dst the [ocg × cols] staging tile; all in bounds and disjoint.
            unsafe {
                sgemm(
                    ocg,
                    cols,
                    k,
                    Strided::rows(stage.as_mut_ptr(), cols),
                    false,
                    Strided::rows(wt[gi * ocg * k..].as_ptr(), k),
                    Strided::rows(col.as_ptr(), cols),
                    Threads::One,
                );
            }
            for (o, src) in stage.chunks_exact(cols).enumerate() {
                let oc_idx = gi * ocg + o;
                let off = (b * oc + oc_idx) * ohw + col0;
                // SAFETY: tile t alone writes columns col0..col0+cols of the output planes of
                // image b, group gi; the range lies inside `out`.
                let dst = unsafe { std::slice::from_raw_parts_mut(out_ptr.get().add(off), cols) };
                epilogue_copy(dst, src, bias(oc_idx), act);
            }
        });
    } else {
        let buf = &mut scratch.bufs[0];
        for ng in 0..n * g {
            let (b, gi) = (ng / g, ng % g);
            let xg = group_input(b, gi);
            let rhs = if direct {
                xg
            } else {
                im2col_tile(&group_phases(b, gi), patches, 0, ohw, &mut buf[..k * ohw]);
                &buf[..k * ohw]
            };
            let dst = &mut out[(b * oc + gi * ocg) * ohw..(b * oc + (gi + 1) * ocg) * ohw];
            // SAFETY: lhs [ocg × k], rhs [k × ohw], dst [ocg × ohw]: in bounds, disjoint.
            unsafe {
                sgemm(
                    ocg,
                    ohw,
                    k,
                    Strided::rows(dst.as_mut_ptr(), ohw),
                    false,
                    Strided::rows(wt[gi * ocg * k..].as_ptr(), k),
                    Strided::rows(rhs.as_ptr(), ohw),
                    Threads::Auto,
                );
            }
            for (o, row) in dst.chunks_exact_mut(ohw).enumerate() {
                epilogue(row, bias(gi * ocg + o), act);
            }
        }
    }
}

/// Runs `task(buf, t)` for every task index `t` in `0..total` on the rayon workers, each
/// holding one of `bufs` as its scratch and pulling the next index from a shared counter (the
/// tiles are claimed dynamically, so uneven tiles balance). Which buffer a task gets depends on
/// scheduling: a task must not read what an earlier task left in it.
pub(super) fn for_each_task(
    bufs: &mut [Vec<f32>],
    total: usize,
    task: impl Fn(&mut Vec<f32>, usize) + Sync,
) {
    let next = AtomicUsize::new(0);
    bufs.par_iter_mut().for_each(|buf| loop {
        let t = next.fetch_add(1, Ordering::Relaxed);
        if t >= total {
            break;
        }
        task(buf, t);
    });
}

/// [`narrow_conv`] over bands of `band` output rows, shared out to the workers, each with its
/// scratch band copied out to the output planes.
#[allow(clippy::too_many_arguments)]
fn narrow_into(
    x: &[f32],
    xs: Shape,
    conv: &Conv2d,
    (oh, ow): (usize, usize),
    band: usize,
    out: &mut [f32],
    scratch: &mut ConvScratch,
) {
    let [n, ic, h, w] = xs;
    let oc = conv.out_channels();
    let ohw = oh * ow;
    let bands = oh.div_ceil(band);
    let total = n * bands;
    let simd = isa::level();
    let out_ptr = SharedMut(out.as_mut_ptr());
    for_each_task(&mut scratch.bufs, total, |buf, t| {
        let (b, bi) = (t / bands, t % bands);
        let rows = bi * band..((bi + 1) * band).min(oh);
        let cols = rows.len() * ow;
        let xb = &x[b * ic * h * w..(b + 1) * ic * h * w];
        narrow_conv::band(simd, xb, xs, conv, ow, rows.clone(), buf);
        for (o, src) in buf[..oc * cols].chunks_exact(cols).enumerate() {
            let off = (b * oc + o) * ohw + rows.start * ow;
            // SAFETY: band t alone writes rows `rows` of image b's output planes; the range
            // lies inside `out`.
            let dst = unsafe { std::slice::from_raw_parts_mut(out_ptr.get().add(off), cols) };
            dst.copy_from_slice(src);
        }
    });
}

/// Multiply-add flavour a SIMD-dispatched kernel is instantiated with: fused (one rounding,
/// an FMA instruction where the kernel is compiled with FMA) or separate multiply and add.
pub(crate) trait MulAdd {
    /// `a·b + c`.
    fn madd(a: f32, b: f32, c: f32) -> f32;
}

/// `a.mul_add(b, c)`: only used in kernels compiled with FMA (else it is a libm call).
pub(crate) struct Fused;
impl MulAdd for Fused {
    #[inline(always)]
    fn madd(a: f32, b: f32, c: f32) -> f32 {
        a.mul_add(b, c)
    }
}

/// `a·b + c` with two roundings, for CPUs without FMA.
pub(crate) struct Separate;
impl MulAdd for Separate {
    #[inline(always)]
    fn madd(a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
}

/// Geometry shared by every output plane of one depthwise convolution.
struct DepthwiseGeometry<'a> {
    h: usize,
    w: usize,
    ow: usize,
    kh: usize,
    kw: usize,
    stride: usize,
    pad: usize,
    act: Activation,
    /// Valid output-column range of each kx.
    ranges: &'a [(usize, usize)],
    /// Columns where every tap is inside the row.
    inner: (usize, usize),
    /// 3×3 stride 1 with a non-empty interior: the fused 9-tap row path.
    fast3: bool,
}

/// Depthwise (one input channel per group, `ocg` outputs per group) direct convolution, one
/// output row at a time (the row stays in L1 through accumulation and epilogue). Rows of a
/// 3×3 stride-1 conv whose three source rows all exist take a fused 9-tap path over their
/// interior columns; everything else accumulates tap by tap over each tap's valid range. The
/// plane loop is compiled for AVX-512 and AVX2+FMA and picked at run time ([`isa::level`]).
fn depthwise_into(x: &[f32], xs: Shape, conv: &Conv2d, (oh, ow): (usize, usize), out: &mut [f32]) {
    let [_, ic, h, w] = xs;
    let oc = conv.out_channels();
    let ocg = oc / conv.groups;
    let (kh, kw) = conv.kernel();
    let wt = conv.weight.data();
    let ranges = tap_ranges(conv, w, ow);
    let geom = DepthwiseGeometry::new(xs, conv, ow, &ranges);
    let simd = isa::level();
    out.par_chunks_mut(oh * ow)
        .enumerate()
        .for_each(|(plane_idx, dst)| {
            let (b, o) = (plane_idx / oc, plane_idx % oc);
            let ci = o / ocg;
            let src = &x[(b * ic + ci) * h * w..(b * ic + ci + 1) * h * w];
            let wo = &wt[o * kh * kw..(o + 1) * kh * kw];
            let bias = conv.bias.as_ref().map_or(0.0, |bv| bv[o]);
            depthwise_rows(simd, dst, PlaneRows::whole(src), wo, bias, &geom, 0..oh);
        });
}

/// Whether `dw` then `pw` can run as one [`separable_into`]: a depthwise conv with one output
/// per channel feeding a 1×1, stride-1, unpadded, ungrouped conv over all its channels.
pub fn separable_pair(dw: &Conv2d, pw: &Conv2d) -> bool {
    let c = dw.out_channels();
    dw.weight.shape()[1] == 1
        && dw.dilation == 1
        && dw.groups == c
        && pw.kernel() == (1, 1)
        && pw.stride == 1
        && pw.padding == 0
        && pw.groups == 1
        && pw.in_channels() == c
}

/// How a separable band's pointwise product is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum BandProduct {
    /// An [`EpilogueGemm`] writing the output planes (AVX-512).
    Epilogue,
    /// A [`PanelGemm`] writing the output planes from the band's depthwise rows laid out in
    /// panels (AVX2 + FMA).
    Panels,
    /// A `gemm` crate product into a staging band copied out by [`epilogue_copy`].
    Staged,
}

impl BandProduct {
    /// The fastest this CPU runs.
    fn best() -> Self {
        if epilogue_gemm::available() {
            BandProduct::Epilogue
        } else if panel_gemm::available() {
            BandProduct::Panels
        } else {
            BandProduct::Staged
        }
    }
}

/// How [`separable_into`] cuts its output into bands of rows.
#[derive(Clone, Copy, Debug)]
struct SeparableBands {
    /// Output rows per band.
    rows: usize,
    /// Depthwise output channels (rows of the band's product).
    c: usize,
    /// Output channels of the staging band (0 when the product writes the output directly).
    staged: usize,
    /// The band's product.
    product: BandProduct,
    /// Output columns.
    ow: usize,
    /// The depthwise conv's stride.
    stride: usize,
    /// Floats of one channel's resized input rows and of the resize's own buffer (0 when the
    /// unit reads its input as it is).
    window: usize,
    /// Floats of the band's own output before it is pooled or goes through a head (0 when it
    /// is written as it is).
    held: usize,
}

impl SeparableBands {
    /// The bands for input shape `xs` and the band `product`: one that writes the output
    /// planes itself needs scratch for the band's depthwise output only. Either way the
    /// band's scratch stays within one tile of L2. `resize`: the unit reads its input through
    /// it, one channel's input rows of a band at a time. `output`: pooled 2×2 before it is
    /// written, a band holds an even number of rows (but for an odd last row); pooled or
    /// through a head, the band's output is held in the scratch.
    fn of(
        xs: Shape,
        (dw, pw): (&Conv2d, &Conv2d),
        product: BandProduct,
        resize: Option<&ResizeRows>,
        output: UnitOutput,
    ) -> Self {
        let (oh, ow) = dw.output_hw(xs[2], xs[3]).unwrap_or((1, 1));
        let c = dw.out_channels();
        let staged = match product {
            BandProduct::Staged => pw.out_channels(),
            BandProduct::Epilogue | BandProduct::Panels => 0,
        };
        let rows = (TILE_FLOATS / (ow * (c + staged)).max(1)).clamp(1, oh.max(1));
        let rows = match output {
            UnitOutput::Pooled => (rows / 2 * 2).max(2),
            UnitOutput::Written | UnitOutput::Head(_) => rows,
        };
        let window = resize.map_or(0, |r| {
            let in_rows = band_input_rows(rows, dw);
            in_rows * xs[3] + r.buffer_floats(in_rows)
        });
        Self {
            rows,
            c,
            staged,
            product,
            ow,
            stride: dw.stride,
            window,
            held: match output {
                UnitOutput::Written => 0,
                UnitOutput::Pooled | UnitOutput::Head(_) => pw.out_channels() * rows * ow,
            },
        }
    }

    /// Floats of the band's depthwise output: `[c × cols]`, or in panels, followed by one
    /// channel's rows before they are laid out (or its bordered source rows,
    /// [`depthwise_panels`]).
    fn mid_floats(&self) -> usize {
        let cols = self.rows * self.ow;
        match self.product {
            BandProduct::Panels => {
                let rows = cols.max(depthwise_panels::border_floats(
                    self.rows,
                    self.ow,
                    self.stride,
                ));
                panel_gemm::panel_floats(self.c, cols) + rows
            }
            BandProduct::Epilogue | BandProduct::Staged => self.c * cols,
        }
    }

    /// Floats of scratch one worker needs.
    fn buffer_floats(&self) -> usize {
        self.mid_floats() + self.staged * self.rows * self.ow + self.window + self.held
    }
}

/// Most input rows a band of `rows` output rows of the depthwise conv `dw` reads.
fn band_input_rows(rows: usize, dw: &Conv2d) -> usize {
    (rows - 1) * dw.stride + dw.kernel().0
}

/// What [`separable_into`] reads: a tensor, or a resize of it that each band computes for
/// itself (the resized tensor is never written).
#[derive(Clone, Copy, Debug)]
pub(crate) struct SeparableInput<'a> {
    /// The tensor.
    pub x: &'a [f32],
    /// Its shape.
    pub xs: Shape,
    /// The resize the depthwise conv reads the tensor through, with the resized shape.
    pub resize: Option<(&'a ResizeRows, Shape)>,
    /// A tensor of the output's shape added to the unit's output after `pw`'s activation (a
    /// skip connection), band by band while the band is in cache. Only when the output is
    /// [`UnitOutput::Written`].
    pub skip: Option<&'a [f32]>,
    /// What each band of the unit's output goes through before it is written.
    pub output: UnitOutput<'a>,
}

/// What [`separable_into`] writes of each band of its output.
#[derive(Clone, Copy, Debug)]
pub(crate) enum UnitOutput<'a> {
    /// The band itself.
    Written,
    /// The band 2×2 max-pooled (`Op::MaxPool2x2`, [`pool2x2::plane`]): only the pooled tensor
    /// is written.
    Pooled,
    /// The band through a 1×1 conv ([`head_applies`], a segmentation head): only the conv's
    /// output is written.
    Head(&'a Conv2d),
}

/// Whether the 1×1 conv `head` can run on a separable unit's bands ([`UnitOutput::Head`]): one
/// unpadded, ungrouped 1×1 conv with at most [`HEAD_CHANNELS`] outputs, which on its own would
/// read the unit's whole output back from memory for a few multiply-adds per value.
pub(crate) fn head_applies(head: &Conv2d) -> bool {
    head.kernel() == (1, 1)
        && head.stride == 1
        && head.padding == 0
        && head.groups == 1
        && head.dilation == 1
        && head.out_channels() <= HEAD_CHANNELS
}

/// Most outputs of a head run on a separable unit's bands.
const HEAD_CHANNELS: usize = 4;

/// Rows of a band's head output (`cols` values per output channel, into `out`, whose channel
/// planes are `out_stride` apart) from the band's `c` channel rows `band` (`cols` each).
///
/// # Safety
/// `cols` values from `out` in each of the head's output planes must be valid for writes and
/// written by nobody else meanwhile.
unsafe fn head_rows(band: &[f32], cols: usize, head: &Conv2d, out: *mut f32, out_stride: usize) {
    let c = head.in_channels();
    for (o, w) in head.weight.data().chunks_exact(c).enumerate() {
        // SAFETY: the caller's contract, for plane o.
        let dst = unsafe { std::slice::from_raw_parts_mut(out.add(o * out_stride), cols) };
        dst.fill(0.0);
        for (&wk, row) in w.iter().zip(band.chunks_exact(cols)) {
            for (d, &v) in dst.iter_mut().zip(row) {
                *d += wk * v;
            }
        }
        let b = head.bias.as_ref().map_or(0.0, |bv| bv[o]);
        for d in dst.iter_mut() {
            *d = head.activation.apply(*d + b);
        }
    }
}

impl SeparableInput<'_> {
    /// The shape the depthwise conv reads (the resized one, if any).
    fn conv_shape(&self) -> Shape {
        self.resize.map_or(self.xs, |(_, s)| s)
    }
}

/// A depthwise conv `dw` followed by the pointwise conv `pw` (a [`separable_pair`]) of `input`
/// (shapes validated) into `out` (`[n, pw.oc, oh, ow]`), without materialising the depthwise
/// output: per band of output rows, a worker computes the band's depthwise rows of every
/// channel into its scratch (bias and activation of `dw` applied), multiplies them by the
/// pointwise weights with one single-threaded GEMM while they are still in cache, and writes
/// the band with `pw`'s bias and activation. Through a resize, each channel's input rows of the
/// band are resized into the scratch first ([`ResizeRows`]), from the unresized tensor. With
/// `input.skip`, each band then adds its rows of that tensor; with [`UnitOutput::Pooled`], the
/// band's rows are pooled from the worker's scratch into `out` (`[n, pw.oc, ⌊oh/2⌋, ⌊ow/2⌋]`);
/// with [`UnitOutput::Head`], they go through the head from the worker's scratch into `out`
/// (`[n, head.oc, oh, ow]`).
///
/// `packed`: [`separable_weights`] packed beforehand, if any (else they are packed here when
/// needed).
pub(crate) fn separable_into(
    input: SeparableInput,
    (dw, pw): (&Conv2d, &Conv2d),
    packed: Option<&PackedWeights>,
    out: &mut [f32],
    scratch: &mut ConvScratch,
) {
    separable_with(input, (dw, pw), packed, out, scratch, BandProduct::best());
}

/// The pointwise weights of a separable unit packed for its [`PanelGemm`] product, where its
/// bands' products run on panels (AVX2 + FMA), for a plan to pack once at compile.
pub(crate) fn separable_weights(pw: &Conv2d) -> Option<PackedWeights> {
    let [oc, c, _, _] = pw.weight.shape();
    (BandProduct::best() == BandProduct::Panels)
        .then(|| PackedWeights::new(pw.weight.data(), oc, c))
}

/// [`separable_into`] with the band's `product`.
fn separable_with(
    input: SeparableInput,
    (dw, pw): (&Conv2d, &Conv2d),
    prepacked: Option<&PackedWeights>,
    out: &mut [f32],
    scratch: &mut ConvScratch,
    product: BandProduct,
) {
    let xs = input.conv_shape();
    let [n, c, h, w] = xs;
    let (oh, ow) = dw
        .output_hw(h, w)
        .expect("separable_into: shapes validated by the caller");
    let oc = pw.out_channels();
    let ohw = oh * ow;
    let pooled_hw = (oh / 2) * (ow / 2);
    debug_assert_eq!(
        out.len(),
        n * match input.output {
            UnitOutput::Written => oc * ohw,
            UnitOutput::Pooled => oc * pooled_hw,
            UnitOutput::Head(head) => head.out_channels() * ohw,
        }
    );
    debug_assert!(input
        .skip
        .is_none_or(|k| k.len() == out.len() && matches!(input.output, UnitOutput::Written)));
    let ranges = tap_ranges(dw, w, ow);
    let geom = DepthwiseGeometry::new(xs, dw, ow, &ranges);
    let simd = isa::level();
    let resize = input.resize.map(|(r, _)| r);
    let layout = SeparableBands::of(xs, (dw, pw), product, resize, input.output);
    let band = layout.rows;
    let bands = oh.div_ceil(band);
    let total = n * bands;
    for b in &mut scratch.bufs {
        grow(b, layout.buffer_floats());
    }
    let [_, _, xh, xw] = input.xs;
    let (dk, pwt) = (dw.kernel().0 * dw.kernel().1, pw.weight.data());
    let (s, p, kh) = (dw.stride, dw.padding, dw.kernel().0);
    let packed_here: PackedWeights;
    let packed: Option<&PackedWeights> = match prepacked {
        Some(p) if product == BandProduct::Panels => Some(p),
        _ if product == BandProduct::Panels => {
            packed_here = PackedWeights::new(pwt, oc, c);
            Some(&packed_here)
        }
        _ => None,
    };
    let panels_direct =
        product == BandProduct::Panels && depthwise_panels::applies(dw.kernel(), s, p, (w, ow));
    let out_ptr = SharedMut(out.as_mut_ptr());
    for_each_task(&mut scratch.bufs, total, |buf, t| {
        let (b, bi) = (t / bands, t % bands);
        let rows = bi * band..((bi + 1) * band).min(oh);
        if matches!(input.output, UnitOutput::Pooled) && rows.len() < 2 {
            return; // An odd last row, which the pool drops.
        }
        let cols = rows.len() * ow;
        let (mid, rest) = buf.split_at_mut(layout.mid_floats());
        let (stage, rest) = rest.split_at_mut(layout.staged * band * ow);
        let (window, held) = rest.split_at_mut(layout.window);
        // In panels, each channel's rows are computed apart first (`row_buf`).
        let (mid, row_buf) = match product {
            BandProduct::Panels => {
                let (panels, rows) = mid.split_at_mut(panel_gemm::panel_floats(c, cols));
                (panels, rows)
            }
            BandProduct::Epilogue | BandProduct::Staged => (&mut mid[..c * cols], &mut [][..]),
        };
        // The input rows the band reads (through a resize: the ones it computes).
        let first = (rows.start * s).saturating_sub(p);
        let last = ((rows.end - 1) * s + kh).saturating_sub(p).min(h);
        let win_len = resize.map_or(0, |_| band_input_rows(band, dw) * w);
        let (win, resize_buf) = window.split_at_mut(win_len);
        // The rows of each channel's input plane the band reads (through a resize: its sources).
        let src_rows = resize.map_or(first..last, |r| r.source_rows(first..last));
        for ch in 0..c {
            let plane = &input.x[(b * c + ch) * xh * xw..(b * c + ch + 1) * xh * xw];
            let src = match resize {
                Some(r) => {
                    let win = &mut win[..(last - first) * w];
                    r.rows_into(plane, first..last, win, resize_buf);
                    PlaneRows { data: &*win, first }
                }
                None => PlaneRows::whole(plane),
            };
            // The next channel's band rows (through a resize: their source rows) load while
            // this channel's are computed (single thread, 640×512: UNet-S −6 %, LNSeg-S −9 %,
            // WNet-S −8 %; through the resizes another −1 to −3 %). Into panels, the prefetches
            // are spread over the channel's outputs (`channel_rows`): issued all at once they
            // stall on the line-fill buffers (the full-resolution units another −5 to −11 %).
            let next: &[f32] = if ch + 1 < c {
                let next = (b * c + ch + 1) * xh * xw;
                &input.x[next + src_rows.start * xw..next + src_rows.end * xw]
            } else {
                &[]
            };
            if !panels_direct {
                prefetch(next);
            }
            let wk = &dw.weight.data()[ch * dk..(ch + 1) * dk];
            let bias = dw.bias.as_ref().map_or(0.0, |bv| bv[ch]);
            if panels_direct {
                let at = PanelRow { ch, c };
                // SAFETY: `panels_direct` checked `depthwise_panels::applies`; mid holds the
                // band's panels of c rows.
                unsafe {
                    depthwise_panels::channel_rows(
                        |iy| src.rows(iy, 1, w),
                        (h, w),
                        (ow, s),
                        rows.clone(),
                        wk,
                        bias,
                        dw.activation,
                        row_buf,
                        mid,
                        at,
                        next,
                    )
                };
            } else if product == BandProduct::Panels {
                let row_buf = &mut row_buf[..cols];
                depthwise_rows(simd, row_buf, src, wk, bias, &geom, rows.clone());
                panel_gemm::pack_row(row_buf, ch, c, mid);
            } else {
                let dst = &mut mid[ch * cols..(ch + 1) * cols];
                depthwise_rows(simd, dst, src, wk, bias, &geom, rows.clone());
            }
        }
        let out_at = b * oc * ohw + rows.start * ow;
        // Where the product goes, and its planes' stride: the output, or the band's own
        // planes in the worker's scratch when they are pooled or go through a head afterwards.
        let (dst, dst_stride) = match input.output {
            UnitOutput::Pooled | UnitOutput::Head(_) => (held.as_mut_ptr(), cols),
            // SAFETY: band t alone writes rows `rows` of image b's `oc` output planes (`cols`
            // values from `out_at`, at stride ohw), inside `out`.
            UnitOutput::Written => (unsafe { out_ptr.get().add(out_at) }, ohw),
        };
        if let Some(w) = packed {
            let product = PanelGemm {
                w,
                bias: pw.bias.as_deref(),
                act: pw.activation,
            };
            // SAFETY: `packed` is only built where AVX2 and FMA are available; `dst` holds `oc`
            // planes of `cols` values at stride `dst_stride` this band alone writes; mid holds
            // the band's [c × cols] panels.
            unsafe { product.run(mid, cols, dst, dst_stride) };
        } else if product == BandProduct::Epilogue {
            let product = EpilogueGemm {
                w: pwt,
                w_strides: (c, 1),
                m: oc,
                k: c,
                bias: pw.bias.as_deref(),
                act: pw.activation,
                stream: matches!(input.output, UnitOutput::Written) && oc * ohw >= STREAM_FLOATS,
            };
            // SAFETY: `Epilogue` is only chosen where AVX-512F is available; `dst` holds `oc`
            // planes of `cols` values at stride `dst_stride` this band alone writes; mid is the
            // [c × cols] band, pwt the [oc × c] weight.
            unsafe { product.run(mid, cols, cols, dst, dst_stride) };
        } else {
            let stage = &mut stage[..oc * cols];
            // SAFETY: lhs is the [oc × c] pointwise weight, rhs the [c × cols] band, dst the
            // [oc × cols] staging band; all in bounds and disjoint.
            unsafe {
                sgemm(
                    oc,
                    cols,
                    c,
                    Strided::rows(stage.as_mut_ptr(), cols),
                    false,
                    Strided::rows(pwt.as_ptr(), c),
                    Strided::rows(mid.as_ptr(), cols),
                    Threads::One,
                );
            }
            for (o, src) in stage.chunks_exact(cols).enumerate() {
                // SAFETY: as above, `cols` values of plane o of `dst`, which this band alone
                // writes.
                let dst = unsafe { std::slice::from_raw_parts_mut(dst.add(o * dst_stride), cols) };
                epilogue_copy(
                    dst,
                    src,
                    pw.bias.as_ref().map_or(0.0, |bv| bv[o]),
                    pw.activation,
                );
            }
        }
        if let Some(skip) = input.skip {
            for o in 0..oc {
                let at = out_at + o * ohw;
                // SAFETY: as above, band t alone writes these `cols` values of output plane o.
                let dst = unsafe { std::slice::from_raw_parts_mut(out_ptr.get().add(at), cols) };
                for (d, &v) in dst.iter_mut().zip(&skip[at..at + cols]) {
                    *d += v;
                }
            }
        }
        if let UnitOutput::Head(head) = input.output {
            let at = b * head.out_channels() * ohw + rows.start * ow;
            // SAFETY: band t alone writes rows `rows` of image b's head planes, inside `out`.
            unsafe { head_rows(&held[..oc * cols], cols, head, out_ptr.get().add(at), ohw) };
        }
        if matches!(input.output, UnitOutput::Pooled) {
            let (prows, pw_cols) = (rows.len() / 2, ow / 2);
            for (o, plane) in held.chunks_exact(cols).take(oc).enumerate() {
                let at = (b * oc + o) * pooled_hw + rows.start / 2 * pw_cols;
                // SAFETY: bands start on even rows, so band t alone writes pooled rows
                // rows.start/2 .. + prows of image b's pooled plane o, inside `out`.
                let dst = unsafe {
                    std::slice::from_raw_parts_mut(out_ptr.get().add(at), prows * pw_cols)
                };
                pool2x2::plane(plane, (rows.len(), ow), dst);
            }
        }
    });
}

/// Asks the CPU to bring `data` into its caches (a hint; no effect where there is no
/// prefetch instruction). The separable units read each channel's few band rows in turn, runs
/// too short for the hardware prefetcher to follow from one plane to the next.
#[inline]
fn prefetch(data: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    for line in data.chunks(16) {
        // SAFETY: a prefetch of an address inside `data` (it never faults or writes).
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                line.as_ptr().cast(),
            )
        };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = data;
}

/// Consecutive rows of one depthwise input plane, from row `first` on (the whole plane, or a
/// band's rows computed into scratch).
#[derive(Clone, Copy)]
struct PlaneRows<'a> {
    data: &'a [f32],
    first: usize,
}

impl<'a> PlaneRows<'a> {
    /// A whole plane.
    fn whole(data: &'a [f32]) -> Self {
        Self { data, first: 0 }
    }

    /// Input rows `y .. y + count` (`w` values each), which must be among the rows held.
    #[inline(always)]
    fn rows(&self, y: usize, count: usize, w: usize) -> &'a [f32] {
        &self.data[(y - self.first) * w..(y - self.first + count) * w]
    }
}

/// The valid output-column range of each kernel column of `conv` (input width `w`).
fn tap_ranges(conv: &Conv2d, w: usize, ow: usize) -> Vec<(usize, usize)> {
    let kw = conv.kernel().1;
    (0..kw)
        .map(|kx| valid_range(ow, w, conv.stride, kx, conv.padding))
        .collect()
}

impl<'a> DepthwiseGeometry<'a> {
    fn new(xs: Shape, conv: &Conv2d, ow: usize, ranges: &'a [(usize, usize)]) -> Self {
        let (kh, kw) = conv.kernel();
        let inner = (
            ranges.iter().map(|r| r.0).max().unwrap_or(0),
            ranges.iter().map(|r| r.1).min().unwrap_or(0),
        );
        Self {
            h: xs[2],
            w: xs[3],
            ow,
            kh,
            kw,
            stride: conv.stride,
            pad: conv.padding,
            act: conv.activation,
            ranges,
            inner,
            fast3: kh == 3 && kw == 3 && conv.stride == 1 && inner.0 < inner.1,
        }
    }
}

/// Output rows `rows` of one depthwise plane into `dst` (`rows.len() · ow` values), with the
/// variant of [`depthwise_rows_generic`] compiled for `simd`.
fn depthwise_rows(
    simd: Isa,
    dst: &mut [f32],
    src: PlaneRows,
    wk: &[f32],
    bias: f32,
    g: &DepthwiseGeometry,
    rows: std::ops::Range<usize>,
) {
    match simd {
        // SAFETY: `isa::level` found the features these variants are compiled for.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { depthwise_rows_avx512(dst, src, wk, bias, g, rows) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { depthwise_rows_avx2(dst, src, wk, bias, g, rows) },
        _ => depthwise_rows_generic::<Separate>(dst, src, wk, bias, g, rows),
    }
}

/// [`depthwise_rows_generic`] compiled for AVX-512F.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn depthwise_rows_avx512(
    dst: &mut [f32],
    src: PlaneRows,
    wk: &[f32],
    bias: f32,
    g: &DepthwiseGeometry,
    rows: std::ops::Range<usize>,
) {
    depthwise_rows_generic::<Fused>(dst, src, wk, bias, g, rows)
}

/// [`depthwise_rows_generic`] compiled for AVX2 + FMA.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn depthwise_rows_avx2(
    dst: &mut [f32],
    src: PlaneRows,
    wk: &[f32],
    bias: f32,
    g: &DepthwiseGeometry,
    rows: std::ops::Range<usize>,
) {
    depthwise_rows_generic::<Fused>(dst, src, wk, bias, g, rows)
}

/// Output rows `rows` of one depthwise plane (`dst` holds just those rows) from the rows of
/// its input plane that they read (`src`) and `kh·kw` taps, bias and activation applied.
#[inline(always)]
fn depthwise_rows_generic<M: MulAdd>(
    dst: &mut [f32],
    src: PlaneRows,
    wk: &[f32],
    bias: f32,
    g: &DepthwiseGeometry,
    rows: std::ops::Range<usize>,
) {
    let (h, w, ow, kw, s, p) = (g.h, g.w, g.ow, g.kw, g.stride, g.pad);
    let first = rows.start;
    // With a stride, each source row is split into its stride phases first (phase r holds
    // columns r, r + s, …), so every tap reads a contiguous run of one phase.
    let phase_len = w.div_ceil(s);
    let mut phases = if s > 1 {
        vec![0.0f32; s * phase_len]
    } else {
        Vec::new()
    };
    for oy in rows {
        let drow = &mut dst[(oy - first) * ow..(oy - first + 1) * ow];
        let iy0 = (oy * s) as isize - p as isize;
        if g.fast3 && iy0 >= 0 && iy0 + 2 < h as isize {
            let iy0 = iy0 as usize;
            depthwise3_row::<M>(drow, src.rows(iy0, 3, w), w, wk, p, g.inner);
        } else {
            drow.fill(0.0);
            for ky in 0..g.kh {
                let iy = iy0 + ky as isize;
                if iy < 0 || iy >= h as isize {
                    continue;
                }
                let mut srow = src.rows(iy as usize, 1, w);
                if s > 1 {
                    split_row(srow, s, &mut phases);
                    srow = &phases;
                }
                for (kx, &(lo, hi)) in g.ranges.iter().enumerate() {
                    let wv = wk[ky * kw + kx];
                    // Output column o reads source column s·o + kx − p: column o + q of
                    // phase r.
                    let (r, q) = tap_phase(kx as isize - p as isize, s);
                    let s0 = r * phase_len + (lo as isize + q) as usize;
                    for (d, &v) in drow[lo..hi].iter_mut().zip(&srow[s0..s0 + hi - lo]) {
                        *d = M::madd(wv, v, *d);
                    }
                }
            }
        }
        epilogue(drow, bias, g.act);
    }
}

/// Splits `row` into its `s` stride phases: `phases[r·⌈w/s⌉ + j] = row[s·j + r]`.
#[inline(always)]
pub(super) fn split_row(row: &[f32], s: usize, phases: &mut [f32]) {
    let len = row.len().div_ceil(s);
    if s == 2 {
        let (even, odd) = phases.split_at_mut(len);
        for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(row.chunks_exact(2)) {
            *e = pair[0];
            *o = pair[1];
        }
        if row.len() % 2 == 1 {
            even[len - 1] = row[row.len() - 1];
        }
    } else {
        for r in 0..s.min(row.len()) {
            let dst = &mut phases[r * len..(r + 1) * len];
            for (d, &v) in dst.iter_mut().zip(row[r..].iter().step_by(s)) {
                *d = v;
            }
        }
    }
}

/// One output row of a 3×3 stride-1 depthwise conv from its three source rows `rows`
/// (`3·w` values); columns `inner.0..inner.1` have all nine taps inside the row.
#[inline(always)]
fn depthwise3_row<M: MulAdd>(
    drow: &mut [f32],
    rows: &[f32],
    w: usize,
    wk: &[f32],
    p: usize,
    inner: (usize, usize),
) {
    let (lo, hi) = inner;
    let n = hi - lo;
    let base = lo - p;
    let tap = |r: usize, k: usize| &rows[r * w + base + k..r * w + base + k + n];
    let (a0, a1, a2) = (tap(0, 0), tap(0, 1), tap(0, 2));
    let (b0, b1, b2) = (tap(1, 0), tap(1, 1), tap(1, 2));
    let (c0, c1, c2) = (tap(2, 0), tap(2, 1), tap(2, 2));
    let k: [f32; 9] = wk[..9].try_into().expect("3×3 taps");
    let d = &mut drow[lo..hi];
    for i in 0..n {
        let mut acc = k[0] * a0[i];
        acc = M::madd(k[1], a1[i], acc);
        acc = M::madd(k[2], a2[i], acc);
        acc = M::madd(k[3], b0[i], acc);
        acc = M::madd(k[4], b1[i], acc);
        acc = M::madd(k[5], b2[i], acc);
        acc = M::madd(k[6], c0[i], acc);
        acc = M::madd(k[7], c1[i], acc);
        d[i] = M::madd(k[8], c2[i], acc);
    }
    // Edge columns: taps outside the row are zero padding.
    for ox in (0..lo).chain(hi..drow.len()) {
        let mut acc = 0.0;
        for kx in 0..3 {
            let ix = (ox + kx) as isize - p as isize;
            if ix < 0 || ix >= w as isize {
                continue;
            }
            for r in 0..3 {
                acc = M::madd(k[r * 3 + kx], rows[r * w + ix as usize], acc);
            }
        }
        drow[ox] = acc;
    }
}

/// Largest transposed-conv `col` band, in `f32`s (the band covers whole input rows).
const BAND_FLOATS: usize = 1 << 20;

/// Input rows per band of [`conv_transpose2d_into`].
fn transpose_band_rows(xs: Shape, conv: &ConvTranspose2d) -> usize {
    let [_, oc, kh, kw] = conv.weight.shape();
    (BAND_FLOATS / (oc * kh * kw * xs[3]).max(1)).clamp(1, xs[2].max(1))
}

/// Transposed convolution (PyTorch `ConvTranspose2d`, groups 1) of `x` (shape `xs`, validated)
/// into `out` (`[n, oc, oh, ow]`), with bias and fused activation.
///
/// `out[o, iy·s − p + ky, ix·s − p + kx] += Σ_i x[i, iy, ix] · w[i, o, ky, kx]`: per band of
/// input rows, one GEMM gives `col[(o, ky, kx) × pixels] = Wᵀ · x`, which is scatter-added into
/// the output planes. With at least two images per worker the images run in parallel, each on
/// one thread with its own buffer; otherwise one image at a time, the GEMM and the scatter (over
/// output channels) in parallel. Every output sums its terms in the same order either way.
pub fn conv_transpose2d_into(
    x: &[f32],
    xs: Shape,
    conv: &ConvTranspose2d,
    out: &mut [f32],
    scratch: &mut ConvScratch,
) {
    let [n, ic, h, w] = xs;
    let oc = conv.weight.shape()[1];
    let (oh, ow) = conv
        .output_hw(h, w)
        .expect("conv_transpose2d_into: shapes validated by the caller");
    scratch.reserve_conv_transpose2d(xs, conv);
    let (in_len, out_len) = (ic * h * w, oc * oh * ow);
    let image = TransposeImage {
        conv,
        hw: (h, w),
        ohw: (oh, ow),
        band: transpose_band_rows(xs, conv),
    };
    if images_in_parallel(n, scratch.bufs.len()) {
        let out_ptr = SharedMut(out.as_mut_ptr());
        for_each_task(&mut scratch.bufs, n, |buf, b| {
            // SAFETY: image b alone writes its `out_len` outputs, inside `out`.
            let ob =
                unsafe { std::slice::from_raw_parts_mut(out_ptr.get().add(b * out_len), out_len) };
            image.run(&x[b * in_len..][..in_len], ob, buf, Threads::One);
        });
    } else {
        for b in 0..n {
            let ob = &mut out[b * out_len..][..out_len];
            image.run(
                &x[b * in_len..][..in_len],
                ob,
                &mut scratch.bufs[0],
                Threads::Auto,
            );
        }
    }
}

/// Whether [`conv_transpose2d_into`] runs its `n` images in parallel on `workers` threads.
fn images_in_parallel(n: usize, workers: usize) -> bool {
    workers > 1 && n >= 2 * workers
}

/// One image of a transposed convolution (see [`conv_transpose2d_into`]).
struct TransposeImage<'a> {
    conv: &'a ConvTranspose2d,
    /// Input rows and columns.
    hw: (usize, usize),
    /// Output rows and columns.
    ohw: (usize, usize),
    /// Input rows per GEMM band.
    band: usize,
}

impl TransposeImage<'_> {
    /// Floats of buffer [`Self::run`] needs: the `col` band, then (with a stride) the outputs
    /// gathered per stride phase.
    fn buffer_floats(&self) -> usize {
        let [_, oc, kh, kw] = self.conv.weight.shape();
        let s = self.conv.stride;
        let phases = if s > 1 {
            oc * phases::split_len(1, self.ohw.0, self.ohw.1, s)
        } else {
            0
        };
        oc * kh * kw * self.band * self.hw.1 + phases
    }

    /// Writes the outputs `ob` (`oc` planes) of the input image `xb`, using `buf`; `threads`
    /// says whether the GEMM and the per-channel passes may split over rayon's threads.
    fn run(&self, xb: &[f32], ob: &mut [f32], buf: &mut Vec<f32>, threads: Threads) {
        let conv = self.conv;
        let [ic, oc, kh, kw] = conv.weight.shape();
        let ((h, w), (oh, ow)) = (self.hw, self.ohw);
        let (s, p) = (conv.stride, conv.padding);
        let rows = oc * kh * kw;
        grow(buf, self.buffer_floats());
        let (col_buf, gather_buf) = buf.split_at_mut(rows * self.band * w);
        // With a stride, the outputs are gathered per stride phase (contiguous adds, see
        // `phases`) and interleaved at the end; with stride 1 the phase plane is the output.
        let (ohh, oww) = (oh.div_ceil(s), ow.div_ceil(s));
        let per_channel = s * s * ohh * oww;
        let tap = |k: usize| tap_phase(k as isize - p as isize, s);
        let gather: &mut [f32] = if s > 1 {
            &mut gather_buf[..oc * per_channel]
        } else {
            &mut *ob
        };
        gather.fill(0.0);
        for y0 in (0..h).step_by(self.band) {
            let y1 = (y0 + self.band).min(h);
            let cols = (y1 - y0) * w;
            let col = &mut col_buf[..rows * cols];
            if epilogue_gemm::available() {
                transposed_product(conv, &xb[y0 * w..], h * w, cols, col, threads);
            } else {
                // col[rows × cols] = Wᵀ · x_b[:, y0..y1], W viewed as [ic × rows] row-major.
                // SAFETY: col holds rows·cols floats, the weight ic·rows, and x_b's band ic rows
                // of `cols` values at stride h·w; no overlap.
                unsafe {
                    sgemm(
                        rows,
                        cols,
                        ic,
                        Strided::rows(col.as_mut_ptr(), cols),
                        false,
                        Strided {
                            ptr: conv.weight.data().as_ptr(),
                            rs: 1,
                            cs: rows,
                        },
                        Strided::rows(xb[y0 * w..].as_ptr(), h * w),
                        threads,
                    );
                }
            }
            let col = &*col;
            for_each_chunk(gather, per_channel, threads, |o, planes| {
                for ky in 0..kh {
                    let (ry, qy) = tap(ky);
                    for kx in 0..kw {
                        let (rx, qx) = tap(kx);
                        let (lo, hi) = shifted_range(w, oww, qx);
                        let plane = &mut planes[(ry * s + rx) * ohh * oww..][..ohh * oww];
                        let r = (o * kh + ky) * kw + kx;
                        let src = &col[r * cols..(r + 1) * cols];
                        for iy in y0..y1 {
                            let yy = iy as isize + qy;
                            if lo >= hi || yy < 0 || yy >= ohh as isize {
                                continue;
                            }
                            let srow = &src[(iy - y0) * w..][..w];
                            let x0 = (lo as isize + qx) as usize;
                            let drow = &mut plane[yy as usize * oww + x0..][..hi - lo];
                            for (d, v) in drow.iter_mut().zip(&srow[lo..hi]) {
                                *d += v;
                            }
                        }
                    }
                }
            });
        }
        let gathered = &*gather_buf;
        let bias = |o: usize| conv.bias.as_ref().map_or(0.0, |bv| bv[o]);
        for_each_chunk(ob, oh * ow, threads, |o, dst| {
            if s > 1 {
                let planes = &gathered[o * per_channel..][..per_channel];
                let phase =
                    |ry: usize, rx: usize| &planes[(ry * s + rx) * ohh * oww..][..ohh * oww];
                phases::merge_plane(phase, s, (oh, ow), dst);
            }
            epilogue(dst, bias(o), conv.activation);
        });
    }
}

/// `col[rows × cols] = Wᵀ · x` for a transposed conv's weight `W` (`[ic × rows]`, read
/// transposed) and the `[ic × cols]` input band `x` (rows `x_stride` apart), on the AVX-512
/// [`EpilogueGemm`]; with `Threads::Auto` the rows are shared out over rayon's threads.
fn transposed_product(
    conv: &ConvTranspose2d,
    x: &[f32],
    x_stride: usize,
    cols: usize,
    col: &mut [f32],
    threads: Threads,
) {
    assert!(
        epilogue_gemm::available(),
        "transposed_product needs AVX-512F"
    );
    let [ic, oc, kh, kw] = conv.weight.shape();
    let rows = oc * kh * kw;
    let parts = match threads {
        Threads::One => 1,
        Threads::Auto => 2 * rayon::current_num_threads(),
    };
    let step = rows.div_ceil(parts).next_multiple_of(8);
    let col_ptr = SharedMut(col.as_mut_ptr());
    let part = |r0: usize| {
        let product = EpilogueGemm {
            w: &conv.weight.data()[r0..],
            w_strides: (1, rows),
            m: step.min(rows - r0),
            k: ic,
            bias: None,
            act: Activation::None,
            stream: false,
        };
        // SAFETY: AVX-512F is available (asserted above); weight (r, i) of the
        // part is `w[r0 + r + i·rows]`, inside the `ic·rows` weights; `x` holds `ic` rows of
        // `cols` values `x_stride` apart; this part alone writes rows `r0 ..` of `col`
        // (`rows × cols`, `cols` apart), which overlaps neither.
        unsafe { product.run(x, x_stride, cols, col_ptr.get().add(r0 * cols), cols) };
    };
    match threads {
        Threads::One => (0..rows).step_by(step).for_each(part),
        Threads::Auto => (0..rows.div_ceil(step))
            .into_par_iter()
            .for_each(|p| part(p * step)),
    }
}

/// `f(i, chunk)` for the consecutive `len`-float chunks of `data`, in parallel when `threads`
/// allows.
fn for_each_chunk(
    data: &mut [f32],
    len: usize,
    threads: Threads,
    f: impl Fn(usize, &mut [f32]) + Send + Sync,
) {
    match threads {
        Threads::One => data.chunks_mut(len).enumerate().for_each(|(i, c)| f(i, c)),
        Threads::Auto => data
            .par_chunks_mut(len)
            .enumerate()
            .for_each(|(i, c)| f(i, c)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::compare::compare;
    use crate::nn::graph::ResizeMode;
    use crate::tensor::Tensor;

    /// Five 64-column tiles on two workers become a width whose tiles end evenly; a conv run on
    /// those tiles (a deep inner dimension: several slices of the product's) equals the same
    /// conv as one whole-plane GEMM.
    #[test]
    fn balanced_tiles_end_evenly_and_compute_the_same() {
        let t = balanced_tile(300, 1, 64, 2);
        assert!(
            t.is_multiple_of(16) && 300usize.div_ceil(t).is_multiple_of(2),
            "tile {t}"
        );
        assert_eq!(balanced_tile(300, 1, 64, 1), 64);
        assert_eq!(balanced_tile(4800, 1, 64, 2), 64);
        assert_eq!(balanced_tile(300, 2, 64, 2), 64);

        let xs = [1, 64, 15, 21];
        let x = Tensor::random(xs, 5, -1.0, 1.0);
        let conv = Conv2d {
            weight: Tensor::random([24, 64, 5, 5], 6, -0.2, 0.2),
            bias: Some((0..24).map(|o| o as f32 * 0.01).collect()),
            stride: 1,
            padding: 2,
            groups: 1,
            activation: Activation::LeakyRelu(0.2),
            dilation: 1,
        };
        let os = [1, 24, 15, 21];
        let mut scratch = ConvScratch::new();
        let mut whole = vec![f32::NAN; os.iter().product()];
        let mut tiled = vec![f32::NAN; os.iter().product()];
        let balanced = Strategy::of(xs, &conv, 2);
        let Strategy::Gemm { tile, k, m, .. } = balanced else {
            panic!("{balanced:?}: expected the GEMM path");
        };
        assert!(315usize.div_ceil(tile).is_multiple_of(2), "{balanced:?}");
        let one = Strategy::Gemm {
            direct: false,
            tile: 315,
            k,
            m,
            tiled: false,
            direct_product: false,
            panel_product: false,
        };
        conv2d_with(
            x.data(),
            xs,
            &conv,
            None,
            &mut tiled,
            &mut scratch,
            balanced,
        );
        conv2d_with(x.data(), xs, &conv, None, &mut whole, &mut scratch, one);
        compare(
            "balanced tiles vs one GEMM",
            &os,
            &tiled,
            &whole,
            1e-5,
            1e-4,
        )
        .unwrap();
    }

    /// The fused depthwise → pointwise path equals the two convs run one after the other, on odd
    /// sizes, strides 1 and 2, with biases and activations on both (every kind on the depthwise
    /// conv), one band or many; reading
    /// the input as it is, or through a nearest or bilinear resize from about half its size
    /// (equal to resizing first), into NaN-filled outputs; every other case adds a skip tensor,
    /// of the others half are also pooled 2×2 (equal to pooling the two convs' output) and half
    /// go through a 1×1 head of 1–4 outputs (equal to that conv on the two convs' output).
    #[test]
    fn separable_equals_depthwise_then_pointwise() {
        // (input, oc, stride)
        // (Output widths of whole 16-column panels take the AVX2 depthwise-into-panels path,
        // stride 1 or 2.)
        let cases: [(Shape, usize, usize); 8] = [
            ([2, 7, 37, 53], 11, 1),
            ([1, 16, 29, 31], 8, 2),
            ([1, 5, 3, 4], 6, 1),
            ([3, 9, 65, 203], 13, 1),
            ([2, 6, 11, 32], 9, 1),
            ([1, 3, 1, 16], 5, 1),
            ([1, 5, 21, 64], 7, 2),
            ([2, 4, 8, 31], 3, 2),
        ];
        let sources = [None, Some(ResizeMode::Nearest), Some(ResizeMode::Bilinear)];
        // Each activation runs in its own loop of the depthwise-into-panels path.
        let depthwise_activations = [
            Activation::LeakyRelu(0.1),
            Activation::Relu,
            Activation::None,
            Activation::Sigmoid,
            Activation::Tanh,
        ];
        for (i, ((xs, oc, stride), mode)) in cases
            .into_iter()
            .flat_map(|case| sources.map(|m| (case, m)))
            .enumerate()
        {
            let [n, c, h, w] = xs;
            let low_shape = [n, c, h.div_ceil(2), w.div_ceil(2)];
            let low = Tensor::random(low_shape, 30 + i as u64, -1.0, 1.0);
            // What the depthwise conv reads, and what the fused unit is given.
            let (x, input_shape) = match mode {
                None => (Tensor::random(xs, 30 + i as u64, -1.0, 1.0), xs),
                Some(m) => {
                    let mut x = Tensor::zeros(xs);
                    crate::backend::cpu::ops::resize_into(
                        low.data(),
                        low_shape,
                        m,
                        x.data_mut(),
                        xs,
                    );
                    (x, low_shape)
                }
            };
            let rows = mode.map(|m| ResizeRows::new(m, (low_shape[2], low_shape[3]), (h, w)));
            let dw = Conv2d {
                weight: Tensor::random([c, 1, 3, 3], 40 + i as u64, -1.0, 1.0),
                bias: Some((0..c).map(|o| o as f32 * 0.05 - 0.2).collect()),
                stride,
                padding: 1,
                groups: c,
                activation: depthwise_activations[i % depthwise_activations.len()],
                dilation: 1,
            };
            let pw = Conv2d {
                weight: Tensor::random([oc, c, 1, 1], 50 + i as u64, -1.0, 1.0),
                bias: Some((0..oc).map(|o| o as f32 * 0.1).collect()),
                stride: 1,
                padding: 0,
                groups: 1,
                activation: Activation::Relu,
                dilation: 1,
            };
            assert!(separable_pair(&dw, &pw) && !separable_pair(&pw, &dw));
            let (oh, ow) = dw.output_hw(h, w).unwrap();
            let mid_shape = [n, c, oh, ow];
            let os = [n, oc, oh, ow];
            let mut scratch = ConvScratch::new();
            let mut mid = vec![f32::NAN; mid_shape.iter().product()];
            conv2d_into(x.data(), xs, &dw, &mut mid, &mut scratch);
            let mut two = vec![f32::NAN; os.iter().product()];
            conv2d_into(&mid, mid_shape, &pw, &mut two, &mut scratch);
            let products = [
                (BandProduct::Staged, true),
                (BandProduct::Panels, panel_gemm::available()),
                (BandProduct::Epilogue, epilogue_gemm::available()),
            ];
            let packed = PackedWeights::new(pw.weight.data(), oc, c);
            let runs = products
                .into_iter()
                .filter_map(|(p, ok)| ok.then_some(p))
                .flat_map(|p| [(p, None), (p, Some(&packed))])
                .filter(|&(p, w)| w.is_none() || p == BandProduct::Panels);
            let skip = (i % 2 == 1).then(|| Tensor::random(os, 60 + i as u64, -1.0, 1.0));
            if let Some(k) = &skip {
                for (t, &v) in two.iter_mut().zip(k.data()) {
                    *t += v;
                }
            }
            // Without a skip, every other case is pooled and the others go through a head.
            let pool = skip.is_none() && i % 4 == 0 && oh >= 2 && ow >= 2;
            let head = (skip.is_none() && !pool).then(|| Conv2d {
                weight: Tensor::random(
                    [1 + (i / 4) % HEAD_CHANNELS, oc, 1, 1],
                    70 + i as u64,
                    -1.0,
                    1.0,
                ),
                bias: Some(vec![0.3, -0.2, 0.1, 0.0][..1 + (i / 4) % HEAD_CHANNELS].to_vec()),
                stride: 1,
                padding: 0,
                groups: 1,
                activation: Activation::Sigmoid,
                dilation: 1,
            });
            let (os, output) = match &head {
                _ if pool => {
                    let ps = [n, oc, oh / 2, ow / 2];
                    let mut pooled = vec![f32::NAN; ps.iter().product()];
                    crate::backend::cpu::ops::max_pool2x2_into(&two, os, &mut pooled);
                    two = pooled;
                    (ps, UnitOutput::Pooled)
                }
                Some(head) => {
                    assert!(head_applies(head));
                    let hs = [n, head.out_channels(), oh, ow];
                    let mut headed = vec![f32::NAN; hs.iter().product()];
                    conv2d_into(&two, os, head, &mut headed, &mut scratch);
                    two = headed;
                    (hs, UnitOutput::Head(head))
                }
                None => (os, UnitOutput::Written),
            };
            for (product, prepacked) in runs {
                let mut fused = vec![f32::NAN; os.iter().product()];
                let input = SeparableInput {
                    x: if mode.is_some() { low.data() } else { x.data() },
                    xs: input_shape,
                    resize: rows.as_ref().map(|r| (r, xs)),
                    skip: skip.as_ref().map(Tensor::data),
                    output,
                };
                separable_with(
                    input,
                    (&dw, &pw),
                    prepacked,
                    &mut fused,
                    &mut scratch,
                    product,
                );
                let packing = if prepacked.is_some() {
                    ", packed at compile"
                } else {
                    ""
                };
                compare(
                    &format!(
                        "separable fused ({mode:?}, {product:?}{packing}, skip {}, {}) vs two \
                         convs",
                        skip.is_some(),
                        match output {
                            UnitOutput::Written => "written".to_string(),
                            UnitOutput::Pooled => "pooled".to_string(),
                            UnitOutput::Head(h) => format!("head of {}", h.out_channels()),
                        }
                    ),
                    &os,
                    &fused,
                    &two,
                    1e-5,
                    1e-4,
                )
                .unwrap();
            }
        }
    }

    /// Images in parallel (a two-worker scratch, four images) and one image at a time (a
    /// one-worker scratch) give bit-identical transposed convolutions, with stride 2 and 1 and
    /// several GEMM bands per image.
    #[test]
    fn transposed_conv_paths_are_bit_identical() {
        // (input, oc, k, stride, padding, output padding)
        for (i, (xs, oc, k, s, p, op)) in [
            ([4, 6, 13, 17], 5, 5, 2, 2, 1),
            ([5, 3, 9, 11], 4, 3, 1, 1, 0),
            ([4, 3, 70, 41], 64, 4, 2, 1, 0),
        ]
        .into_iter()
        .enumerate()
        {
            let x = Tensor::random(xs, 60 + i as u64, -1.0, 1.0);
            let conv = ConvTranspose2d {
                weight: Tensor::random([xs[1], oc, k, k], 70 + i as u64, -1.0, 1.0),
                bias: Some((0..oc).map(|o| o as f32 * 0.1).collect()),
                stride: s,
                padding: p,
                output_padding: op,
                activation: Activation::LeakyRelu(0.2),
            };
            let (oh, ow) = conv.output_hw(xs[2], xs[3]).unwrap();
            assert!(!images_in_parallel(xs[0], 1) && images_in_parallel(xs[0], 2));
            let outs: Vec<Vec<f32>> = [1, 2]
                .into_iter()
                .map(|workers| {
                    let mut scratch = ConvScratch {
                        bufs: vec![Vec::new(); workers],
                        shared: Vec::new(),
                    };
                    let mut out = vec![f32::NAN; xs[0] * oc * oh * ow];
                    conv_transpose2d_into(x.data(), xs, &conv, &mut out, &mut scratch);
                    out
                })
                .collect();
            assert!(outs[0].iter().all(|v| v.is_finite()));
            assert_eq!(outs[0], outs[1], "case {i}");
        }
        assert!(
            transpose_band_rows(
                [4, 3, 70, 41],
                &ConvTranspose2d {
                    weight: Tensor::zeros([3, 64, 4, 4]),
                    bias: None,
                    stride: 2,
                    padding: 1,
                    output_padding: 0,
                    activation: Activation::None,
                }
            ) < 70,
            "the last case should need several bands"
        );
    }

    /// The tiled path (forced by a one-worker scratch), with its default product (AVX-512:
    /// epilogue, AVX2: panels) and with the staged `gemm` crate one, and the one-GEMM-per-plane
    /// path (forced by a scratch with more workers than tiles) agree, whatever the machine's
    /// thread count.
    #[test]
    fn tiled_and_whole_plane_gemm_paths_agree() {
        // (input, oc, k, stride, padding, groups)
        let cases: [(Shape, usize, usize, usize, usize, usize); 4] = [
            ([2, 8, 40, 50], 6, 3, 1, 1, 1),
            ([1, 9, 41, 37], 5, 1, 1, 0, 1),
            ([1, 6, 33, 45], 8, 3, 2, 1, 2),
            ([2, 3, 45, 61], 16, 5, 2, 2, 1),
        ];
        for (i, (xs, oc, k, s, p, g)) in cases.into_iter().enumerate() {
            let x = Tensor::random(xs, 10 + i as u64, -1.0, 1.0);
            let conv = Conv2d {
                weight: Tensor::random([oc, xs[1] / g, k, k], 20 + i as u64, -1.0, 1.0),
                bias: Some((0..oc).map(|o| o as f32 * 0.1).collect()),
                stride: s,
                padding: p,
                groups: g,
                activation: Activation::LeakyRelu(0.1),
                dilation: 1,
            };
            let tiled = ConvScratch {
                bufs: vec![Vec::new()],
                shared: Vec::new(),
            };
            let whole = ConvScratch {
                bufs: vec![Vec::new(); 1 << 12],
                shared: Vec::new(),
            };
            assert!(matches!(
                Strategy::of(xs, &conv, 1),
                Strategy::Gemm { tiled: true, .. }
            ));
            assert!(matches!(
                Strategy::of(xs, &conv, 1 << 12),
                Strategy::Gemm { tiled: false, .. }
            ));
            let (oh, ow) = conv.output_hw(xs[2], xs[3]).unwrap();
            let os = [xs[0], oc, oh, ow];
            let mut outs = Vec::new();
            // The tiled path with its default product (epilogue on AVX-512, panels on AVX2),
            // the tiled path with a staged `gemm` crate product, and the whole-plane path.
            let staged = match Strategy::of(xs, &conv, 1) {
                Strategy::Gemm {
                    direct,
                    tile,
                    k,
                    m,
                    tiled,
                    ..
                } => Strategy::Gemm {
                    direct,
                    tile,
                    k,
                    m,
                    tiled,
                    direct_product: false,
                    panel_product: false,
                },
                Strategy::Depthwise | Strategy::Narrow { .. } => unreachable!("a grouped conv"),
            };
            let runs = [
                (tiled, Strategy::of(xs, &conv, 1)),
                (
                    ConvScratch {
                        bufs: vec![Vec::new()],
                        shared: Vec::new(),
                    },
                    staged,
                ),
                (whole, Strategy::of(xs, &conv, 1 << 12)),
            ];
            for (mut scratch, strategy) in runs {
                let mut out = vec![f32::NAN; os.iter().product()];
                conv2d_with(x.data(), xs, &conv, None, &mut out, &mut scratch, strategy);
                outs.push(out);
            }
            for (name, other) in [("staged", &outs[1]), ("whole", &outs[2])] {
                let what = format!("conv2d tiled vs {name}");
                compare(&what, &os, &outs[0], other, 1e-5, 1e-4).unwrap();
            }
        }
    }

    /// The direct path of few-output convs equals an f64 sum over every tap (zero padding),
    /// with bias and activation, on odd sizes, kernels 3 and 5, paddings 0–2,
    /// one to four outputs, a band or many, into NaN-filled outputs.
    #[test]
    fn narrow_convs_equal_the_tap_sum() {
        // (input, oc, k, padding)
        let cases: [(Shape, usize, usize, usize); 5] = [
            ([2, 7, 23, 19], 2, 3, 1),
            ([1, 5, 9, 31], 1, 5, 2),
            ([1, 3, 17, 13], 4, 3, 0),
            ([3, 2, 5, 4], 3, 5, 1),
            ([1, 33, 130, 97], 2, 3, 1),
        ];
        for (i, (xs, oc, k, p)) in cases.into_iter().enumerate() {
            let x = Tensor::random(xs, 60 + i as u64, -1.0, 1.0);
            let conv = Conv2d {
                weight: Tensor::random([oc, xs[1], k, k], 70 + i as u64, -1.0, 1.0),
                bias: Some((0..oc).map(|o| o as f32 * 0.1 - 0.1).collect()),
                stride: 1,
                padding: p,
                groups: 1,
                activation: Activation::LeakyRelu(0.1),
                dilation: 1,
            };
            assert!(matches!(
                Strategy::of(xs, &conv, 2),
                Strategy::Narrow { .. }
            ));
            let [n, ic, h, w] = xs;
            let (oh, ow) = conv.output_hw(h, w).unwrap();
            let os = [n, oc, oh, ow];
            let wt = conv.weight.data();
            let mut want = vec![0.0f32; os.iter().product()];
            for (j, v) in want.iter_mut().enumerate() {
                let (b, o, oy, ox) = (j / (oc * oh * ow), j / (oh * ow) % oc, j / ow % oh, j % ow);
                let mut acc = conv.bias.as_ref().unwrap()[o] as f64;
                for ci in 0..ic {
                    for ky in 0..k {
                        for kx in 0..k {
                            let (iy, ix) = (
                                (oy + ky) as isize - p as isize,
                                (ox + kx) as isize - p as isize,
                            );
                            if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                continue;
                            }
                            let xv = x.data()[((b * ic + ci) * h + iy as usize) * w + ix as usize];
                            acc += wt[((o * ic + ci) * k + ky) * k + kx] as f64 * xv as f64;
                        }
                    }
                }
                *v = conv.activation.apply(acc as f32);
            }
            let mut scratch = ConvScratch::new();
            let mut got = vec![f32::NAN; want.len()];
            conv2d_into(x.data(), xs, &conv, &mut got, &mut scratch);
            compare(
                &format!("narrow conv case {i}"),
                &os,
                &got,
                &want,
                1e-5,
                1e-4,
            )
            .unwrap();
        }
    }
}
