//! Dense k×k convolutions without an im2col matrix, for AVX-512 and AVX2 + FMA CPUs.
//!
//! The im2col path copies every input value k² times (25× for ToolNet-C's 5×5 stride-2
//! extractor) before its product; here a register block of up to [`Lanes::positions`] output
//! positions of one row × [`Lanes::channels`] output channels accumulates straight from the
//! input: per input channel and tap, two vectors of packed weights and one broadcast input
//! value per position (AVX-512: 12 positions × 32 channels; AVX2: 6 × 16, twelve of the sixteen
//! ymm registers). The input is first copied once into a zero-padded buffer, so no tap needs a
//! bounds test. The weights are packed once, at plan compile ([`pack_weights`]):
//! `[channel block][input channel][ky][kx][channels]`, zero-filled past the last output
//! channel. A conv with more than [`PASS_TERMS`] terms per output sums its input channels in
//! passes of that many terms over a band of rows, keeping the partial sums in a worker
//! buffer, so a pass's weights stay in L1.
//!
//! Each output is summed in the im2col matrix's row order (input channel, ky, kx) with one
//! fused multiply-add per term from zero, then bias and activation, as
//! [`EpilogueGemm`](super::epilogue_gemm::EpilogueGemm) sums a tile of the im2col matrix.

use super::conv::{for_each_task, ConvScratch, SharedMut};
use super::{epilogue_gemm, panel_gemm};
use crate::nn::graph::{Activation, Conv2d};
use crate::tensor::Shape;
use rayon::prelude::*;

/// The vector unit a direct conv runs on, which sets its register block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Lanes {
    /// 16-lane zmm vectors.
    Avx512,
    /// 8-lane ymm vectors with FMA.
    Avx2,
}

impl Lanes {
    /// The widest unit this CPU has and [`isa::level`](super::isa::level) allows, if any.
    pub(crate) fn detect() -> Option<Self> {
        if epilogue_gemm::available() {
            Some(Lanes::Avx512)
        } else if panel_gemm::available() {
            Some(Lanes::Avx2)
        } else {
            None
        }
    }

    /// Output channels per register block (two vectors).
    pub(crate) fn channels(self) -> usize {
        match self {
            Lanes::Avx512 => 32,
            Lanes::Avx2 => 16,
        }
    }

    /// Most output positions of one row per register block: 2 accumulators each, plus two
    /// weight vectors and a broadcast, fit the register file (32 zmm, 16 ymm).
    fn positions(self) -> usize {
        match self {
            Lanes::Avx512 => 12,
            Lanes::Avx2 => 6,
        }
    }

    /// Fewest terms per output (`ic·kh·kw`) for which the direct loop pays: a block's
    /// transposing store costs about as much as a few dozen of its multiply-adds.
    ///
    /// AVX-512 (2 threads, `bench models --profile`): the 1→32 and 3→32 3×3 stems of the
    /// UNet/WNet/LNSeg models at 640×512 were 0–50 % slower than im2col, ToolNet-C's 3→64
    /// 5×5/2 stem (75 terms) 40 % faster. AVX2 (Zen 3, one thread, paired runs against the
    /// im2col [`PanelGemm`](super::panel_gemm::PanelGemm) or Winograd path the conv had): 3→64
    /// 5×5/2 (75 terms) +13 %, 64→128 3×3/2 (576) +13 to +18 %, 64→32 3×3/1 (576, Winograd)
    /// +26 %, 128→32 3×3/1 (1152) +7 %; 64→128 5×5/2 (1600) −8 to −10 %, 128→256 5×5/2 (3200)
    /// −6 to −10 %, 256→32 3×3/1 (2304) −8 to −14 %, 512→32 3×3/1 (4608) −37 %.
    fn min_terms(self) -> usize {
        match self {
            Lanes::Avx512 => 48,
            Lanes::Avx2 => 1536,
        }
    }
}

/// Widest register block's output channels ([`Lanes::Avx512`]).
const MAX_CHANNELS: usize = 32;
/// Fewest output positions one task computes (a few rows of a narrow plane).
const TASK_POSITIONS: usize = 256;
/// Most terms per output (`ic·kh·kw`) summed in one pass over a block's weights: a deeper
/// conv sums its input channels in passes, so a pass's weights (16 KB on AVX2, 32 KB on
/// AVX-512) stay in L1 and its band of input rows in L2, instead of every register block
/// streaming all the block's weights from L2 or beyond. AVX2 (Zen 3, paired runs against one
/// pass; one thread / two): 256→512 5×5/2 at 30×40 −18 to −22 % (one thread), 128→256 5×5/2
/// at 60×80 −6 to −9 % (one thread), 64→128 5×5/2 at 120×160 −1 to −3 % / −4 to −6 %.
/// AVX-512, where one pass summed every term before, was not re-measured.
const PASS_TERMS: usize = 256;

/// Whether `conv` runs here: dense (one group), undilated, a kernel larger than 1×1, at least
/// one register block of output channels ([`Lanes::channels`]) and [`Lanes::min_terms`] terms
/// per output, on a CPU with AVX-512F or AVX2 + FMA. (AVX-512, single-thread CPU time against
/// the im2col GEMM: 3→64 7×7/2 at 640×512 −23 %, 64→128 3×3/2 −22 %, 16→32 3×3/1 −20 %;
/// 16→16 3×3/1, half of each register block idle, +10 %.)
pub(crate) fn applies(conv: &Conv2d) -> bool {
    let [oc, icg, kh, kw] = conv.weight.shape();
    conv.groups == 1
        && conv.dilation == 1
        && kh * kw > 1
        && Lanes::detect()
            .is_some_and(|lanes| oc >= lanes.channels() && icg * kh * kw >= lanes.min_terms())
}

/// `conv`'s weights packed for this CPU's register blocks ([`Lanes::detect`]; `conv` is one
/// [`applies`] accepts): block `b` holds output channels `b·c ..` as `[ic][ky][kx][c]`, `c` =
/// [`Lanes::channels`].
pub(crate) fn pack_weights(conv: &Conv2d) -> Vec<f32> {
    pack_weights_for(conv, Lanes::detect().map_or(MAX_CHANNELS, Lanes::channels))
}

/// [`pack_weights`] for register blocks of `width` output channels.
fn pack_weights_for(conv: &Conv2d, width: usize) -> Vec<f32> {
    let [oc, ic, kh, kw] = conv.weight.shape();
    let terms = ic * kh * kw;
    let w = conv.weight.data();
    let blocks = oc.div_ceil(width);
    let mut packed = vec![0.0f32; blocks * terms * width];
    for o in 0..oc {
        let (b, lane) = (o / width, o % width);
        for t in 0..terms {
            packed[(b * terms + t) * width + lane] = w[o * terms + t];
        }
    }
    packed
}

/// Floats of the zero-padded input copy for `conv` on `xs`.
fn padded_floats(xs: Shape, conv: &Conv2d) -> usize {
    let [n, c, h, w] = xs;
    n * c * (h + 2 * conv.padding) * (w + 2 * conv.padding)
}

/// Output rows one task computes: [`TASK_POSITIONS`] positions or more.
fn task_rows(oh: usize, ow: usize) -> usize {
    TASK_POSITIONS.div_ceil(ow).clamp(1, oh)
}

/// Input channels per pass over a block's weights: all of them up to [`PASS_TERMS`] terms,
/// else [`PASS_TERMS`] terms' worth (at least one). With several passes, a task keeps
/// its partial sums between them.
fn pass_channels(conv: &Conv2d) -> usize {
    let [_, ic, kh, kw] = conv.weight.shape();
    if ic * kh * kw <= PASS_TERMS {
        ic
    } else {
        (PASS_TERMS / (kh * kw)).max(1)
    }
}

/// Floats of one worker's partial sums for `conv` on `xs` (none with a single pass), for
/// register blocks of `width` channels.
fn partial_floats(xs: Shape, conv: &Conv2d, width: usize) -> usize {
    let Ok((oh, ow)) = conv.output_hw(xs[2], xs[3]) else {
        return 0;
    };
    if pass_channels(conv) >= xs[1] {
        return 0;
    }
    task_rows(oh, ow) * ow * width
}

/// Grows `scratch` so [`conv2d_into`] of `conv` on `xs` allocates nothing.
pub(crate) fn reserve(xs: Shape, conv: &Conv2d, scratch: &mut ConvScratch) {
    let width = Lanes::detect().map_or(MAX_CHANNELS, Lanes::channels);
    scratch.shared_and_workers(padded_floats(xs, conv), partial_floats(xs, conv, width));
}

/// The geometry one task works in.
#[derive(Clone, Copy)]
struct Geometry {
    lanes: Lanes,
    ic: usize,
    oc: usize,
    kernel: (usize, usize),
    stride: usize,
    /// Padded input rows and columns.
    hp: usize,
    wp: usize,
    oh: usize,
    ow: usize,
    act: Activation,
}

/// One pass of a register block over input channels `c0 .. c1`: it starts from zero on the
/// first pass (else from its partial sums) and finishes the outputs on the last (else keeps
/// its partial sums).
#[derive(Clone, Copy)]
struct Pass {
    c0: usize,
    c1: usize,
    first: bool,
    last: bool,
}

/// `conv` (one [`applies`] accepts; `packed` = [`pack_weights`]) of `x` (shape `xs`) into
/// `out` (`[n, oc, oh, ow]`), with the conv's bias and activation, in `scratch`'s buffers
/// ([`reserve`]).
pub(crate) fn conv2d_into(
    x: &[f32],
    xs: Shape,
    conv: &Conv2d,
    packed: &[f32],
    scratch: &mut ConvScratch,
    out: &mut [f32],
) {
    let lanes = Lanes::detect().expect("direct conv: applies() checked the CPU");
    conv2d_on(lanes, x, xs, conv, packed, scratch, out);
}

/// [`conv2d_into`] on `lanes` (which this CPU has; `packed` for its width).
fn conv2d_on(
    lanes: Lanes,
    x: &[f32],
    xs: Shape,
    conv: &Conv2d,
    packed: &[f32],
    scratch: &mut ConvScratch,
    out: &mut [f32],
) {
    let [n, ic, h, w] = xs;
    let (oh, ow) = conv
        .output_hw(h, w)
        .expect("direct conv: shapes validated by the caller");
    let width = lanes.channels();
    let p = conv.padding;
    let (hp, wp) = (h + 2 * p, w + 2 * p);
    let (padded, bufs) =
        scratch.shared_and_workers(padded_floats(xs, conv), partial_floats(xs, conv, width));
    padded
        .par_chunks_mut(hp * wp)
        .zip(x.par_chunks(h * w))
        .for_each(|(dst, src)| pad_plane(src, (h, w), p, dst));
    let padded = &*padded;
    let g = Geometry {
        lanes,
        ic,
        oc: conv.out_channels(),
        kernel: conv.kernel(),
        stride: conv.stride,
        hp,
        wp,
        oh,
        ow,
        act: conv.activation,
    };
    let blocks = g.oc.div_ceil(width);
    let rows = task_rows(oh, ow);
    let bands = oh.div_ceil(rows);
    let terms = ic * g.kernel.0 * g.kernel.1;
    let chunk = pass_channels(conv);
    let out_ptr = SharedMut(out.as_mut_ptr());
    for_each_task(bufs, n * blocks * bands, |partial, t| {
        let (b, rest) = (t / (blocks * bands), t % (blocks * bands));
        let (block, band) = (rest / bands, rest % bands);
        let image = &padded[b * ic * hp * wp..(b + 1) * ic * hp * wp];
        let o0 = block * width;
        let block = Block {
            weights: &packed[block * terms * width..(block + 1) * terms * width],
            bias: conv.bias.as_deref().map(|bv| &bv[o0..]),
            channels: width.min(g.oc - o0),
        };
        let band_rows = band * rows..((band + 1) * rows).min(oh);
        for c0 in (0..ic).step_by(chunk) {
            let c1 = (c0 + chunk).min(ic);
            let pass = Pass {
                c0,
                c1,
                first: c0 == 0,
                last: c1 == ic,
            };
            for oy in band_rows.clone() {
                let row_partial = partial
                    .as_mut_ptr()
                    .wrapping_add((oy - band_rows.start) * ow * width);
                // SAFETY: task t alone writes rows `band` of output channels o0.. of image
                // b; `run_row` writes only output channels o0..min(o0 + width, oc) of row
                // oy; with several passes `partial` holds the band's rows × ow × width
                // floats (`partial_floats`), written by the first pass before any read.
                unsafe {
                    run_row(
                        &g,
                        image,
                        &block,
                        (oy, pass),
                        row_partial,
                        out_ptr.get().add((b * g.oc + o0) * oh * ow),
                    )
                };
            }
        }
    });
}

/// Copies one `hw` plane into the middle of its zero-bordered `(h + 2p) × (w + 2p)` copy.
fn pad_plane(src: &[f32], (h, w): (usize, usize), p: usize, dst: &mut [f32]) {
    let wp = w + 2 * p;
    dst[..p * wp].fill(0.0);
    dst[(p + h) * wp..].fill(0.0);
    for (y, row) in src.chunks_exact(w).enumerate() {
        let line = &mut dst[(p + y) * wp..(p + y + 1) * wp];
        line[..p].fill(0.0);
        line[p..p + w].copy_from_slice(row);
        line[p + w..].fill(0.0);
    }
}

/// One block of output channels: its packed weights, its bias (from its first channel on)
/// and how many channels it has (the last block may have fewer than [`Lanes::channels`]).
struct Block<'a> {
    weights: &'a [f32],
    bias: Option<&'a [f32]>,
    channels: usize,
}

/// Output row `oy` of one channel block, in register blocks of positions spread evenly over
/// the row.
///
/// # Safety
/// `out` is the block's first output plane; the block's planes (`ow·oh` floats apart) must be
/// valid for writes of row `oy` and written by nobody else meanwhile; unless the pass is both
/// first and last, `partial` (the row's partial sums, `ow × width` floats) too.
unsafe fn run_row(
    g: &Geometry,
    image: &[f32],
    block: &Block<'_>,
    (oy, pass): (usize, Pass),
    partial: *mut f32,
    out: *mut f32,
) {
    // As few blocks as the unit's positions allow, their sizes at most one apart (80 = 10·6 +
    // 4·5, not 13·6 + 2: a block of two positions has four accumulators, too few to hide the
    // multiply-add latency).
    let blocks = g.ow.div_ceil(g.lanes.positions());
    if blocks == 0 {
        return;
    }
    let (base, longer) = (g.ow / blocks, g.ow % blocks);
    let mut x0 = 0;
    for i in 0..blocks {
        let count = base + usize::from(i < longer);
        let at = Tile {
            oy,
            x0,
            pass,
            partial: partial.wrapping_add(x0 * g.lanes.channels()),
        };
        // SAFETY: forwarded from the caller; the tile's positions lie in the row, and
        // `count` ≤ the unit's positions.
        unsafe {
            match (g.lanes, count) {
                (Lanes::Avx2, 1) => tile_avx2::<1>(g, image, block, at, out),
                (Lanes::Avx2, 2) => tile_avx2::<2>(g, image, block, at, out),
                (Lanes::Avx2, 3) => tile_avx2::<3>(g, image, block, at, out),
                (Lanes::Avx2, 4) => tile_avx2::<4>(g, image, block, at, out),
                (Lanes::Avx2, 5) => tile_avx2::<5>(g, image, block, at, out),
                (Lanes::Avx2, _) => tile_avx2::<6>(g, image, block, at, out),
                (Lanes::Avx512, 1) => tile_avx512::<1>(g, image, block, at, out),
                (Lanes::Avx512, 2) => tile_avx512::<2>(g, image, block, at, out),
                (Lanes::Avx512, 3) => tile_avx512::<3>(g, image, block, at, out),
                (Lanes::Avx512, 4) => tile_avx512::<4>(g, image, block, at, out),
                (Lanes::Avx512, 5) => tile_avx512::<5>(g, image, block, at, out),
                (Lanes::Avx512, 6) => tile_avx512::<6>(g, image, block, at, out),
                (Lanes::Avx512, 7) => tile_avx512::<7>(g, image, block, at, out),
                (Lanes::Avx512, 8) => tile_avx512::<8>(g, image, block, at, out),
                (Lanes::Avx512, 9) => tile_avx512::<9>(g, image, block, at, out),
                (Lanes::Avx512, 10) => tile_avx512::<10>(g, image, block, at, out),
                (Lanes::Avx512, 11) => tile_avx512::<11>(g, image, block, at, out),
                (Lanes::Avx512, _) => tile_avx512::<12>(g, image, block, at, out),
            }
        }
        x0 += count;
    }
}

/// Where a register block starts (output row and first column), its pass over the input
/// channels and its partial sums (`P × width` floats, position after position).
#[derive(Clone, Copy)]
struct Tile {
    oy: usize,
    x0: usize,
    pass: Pass,
    partial: *mut f32,
}

/// `P` output positions from `at` × the block's output channels, on AVX-512.
///
/// # Safety
/// As [`run_row`]; `at.x0 + P ≤ ow` and AVX-512F available ([`Lanes::Avx512`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn tile_avx512<const P: usize>(
    g: &Geometry,
    image: &[f32],
    block: &Block<'_>,
    at: Tile,
    out: *mut f32,
) {
    use std::arch::x86_64::*;
    const C: usize = 32;
    let (kh, kw) = g.kernel;
    let s = g.stride;
    debug_assert!(at.x0 + P <= g.ow && block.weights.len() >= g.ic * kh * kw * C);
    let mut acc = [[_mm512_setzero_ps(); 2]; P];
    if !at.pass.first {
        for (p, a) in acc.iter_mut().enumerate() {
            // SAFETY: the tile's partial sums hold P × 32 floats.
            unsafe {
                a[0] = _mm512_loadu_ps(at.partial.add(p * C));
                a[1] = _mm512_loadu_ps(at.partial.add(p * C + 16));
            }
        }
    }
    let mut wv = block
        .weights
        .as_ptr()
        .wrapping_add(at.pass.c0 * kh * kw * C);
    let img = image.as_ptr();
    for c in at.pass.c0..at.pass.c1 {
        for ky in 0..kh {
            // The padded input row this tap row reads, at the block's first position.
            let row = img.wrapping_add((c * g.hp + at.oy * s + ky) * g.wp + at.x0 * s);
            for kx in 0..kw {
                // SAFETY: the packed block holds ic·kh·kw groups of 32 weights, read in
                // order; the padded row holds (ow − 1)·s + kw ≥ (x0 + P − 1)·s + kx + 1 values.
                unsafe {
                    let w0 = _mm512_loadu_ps(wv);
                    let w1 = _mm512_loadu_ps(wv.add(16));
                    for (p, a) in acc.iter_mut().enumerate() {
                        let v = _mm512_set1_ps(*row.add(p * s + kx));
                        a[0] = _mm512_fmadd_ps(v, w0, a[0]);
                        a[1] = _mm512_fmadd_ps(v, w1, a[1]);
                    }
                }
                wv = wv.wrapping_add(C);
            }
        }
    }
    if !at.pass.last {
        for (p, a) in acc.iter().enumerate() {
            // SAFETY: the tile's partial sums hold P × 32 floats.
            unsafe {
                _mm512_storeu_ps(at.partial.add(p * C), a[0]);
                _mm512_storeu_ps(at.partial.add(p * C + 16), a[1]);
            }
        }
        return;
    }
    let mut sums = [[0.0f32; MAX_CHANNELS]; P];
    for (dst, a) in sums.iter_mut().zip(&acc) {
        // SAFETY: each row of `sums` holds 32 floats.
        unsafe {
            _mm512_storeu_ps(dst.as_mut_ptr(), a[0]);
            _mm512_storeu_ps(dst.as_mut_ptr().add(16), a[1]);
        }
    }
    // SAFETY: forwarded from the caller.
    unsafe { store_transposed(g, block, at, &sums, out) };
}

/// `P` output positions from `at` × the block's output channels, on AVX2 + FMA.
///
/// # Safety
/// As [`run_row`]; `at.x0 + P ≤ ow` and AVX2 + FMA available ([`Lanes::Avx2`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile_avx2<const P: usize>(
    g: &Geometry,
    image: &[f32],
    block: &Block<'_>,
    at: Tile,
    out: *mut f32,
) {
    use std::arch::x86_64::*;
    const C: usize = 16;
    let (kh, kw) = g.kernel;
    let s = g.stride;
    debug_assert!(at.x0 + P <= g.ow && block.weights.len() >= g.ic * kh * kw * C);
    let mut acc = [[_mm256_setzero_ps(); 2]; P];
    if !at.pass.first {
        for (p, a) in acc.iter_mut().enumerate() {
            // SAFETY: the tile's partial sums hold P × 16 floats.
            unsafe {
                a[0] = _mm256_loadu_ps(at.partial.add(p * C));
                a[1] = _mm256_loadu_ps(at.partial.add(p * C + 8));
            }
        }
    }
    let mut wv = block
        .weights
        .as_ptr()
        .wrapping_add(at.pass.c0 * kh * kw * C);
    let img = image.as_ptr();
    for c in at.pass.c0..at.pass.c1 {
        for ky in 0..kh {
            // The padded input row this tap row reads, at the block's first position.
            let row = img.wrapping_add((c * g.hp + at.oy * s + ky) * g.wp + at.x0 * s);
            for kx in 0..kw {
                // SAFETY: the packed block holds ic·kh·kw groups of 16 weights, read in
                // order; the padded row holds (ow − 1)·s + kw ≥ (x0 + P − 1)·s + kx + 1 values.
                unsafe {
                    let w0 = _mm256_loadu_ps(wv);
                    let w1 = _mm256_loadu_ps(wv.add(8));
                    for (p, a) in acc.iter_mut().enumerate() {
                        let v = _mm256_broadcast_ss(&*row.add(p * s + kx));
                        a[0] = _mm256_fmadd_ps(v, w0, a[0]);
                        a[1] = _mm256_fmadd_ps(v, w1, a[1]);
                    }
                }
                wv = wv.wrapping_add(C);
            }
        }
    }
    if !at.pass.last {
        for (p, a) in acc.iter().enumerate() {
            // SAFETY: the tile's partial sums hold P × 16 floats.
            unsafe {
                _mm256_storeu_ps(at.partial.add(p * C), a[0]);
                _mm256_storeu_ps(at.partial.add(p * C + 8), a[1]);
            }
        }
        return;
    }
    let mut sums = [[0.0f32; MAX_CHANNELS]; P];
    for (dst, a) in sums.iter_mut().zip(&acc) {
        // SAFETY: each row of `sums` holds 32 ≥ 16 floats.
        unsafe {
            _mm256_storeu_ps(dst.as_mut_ptr(), a[0]);
            _mm256_storeu_ps(dst.as_mut_ptr().add(8), a[1]);
        }
    }
    // SAFETY: forwarded from the caller.
    unsafe { store_transposed(g, block, at, &sums, out) };
}

/// Writes a register block's sums (position-major, one row of channels per position) into the
/// block's channel-major output rows, with bias and activation.
///
/// # Safety
/// As [`run_row`]; `at.x0 + P ≤ ow`.
unsafe fn store_transposed<const P: usize>(
    g: &Geometry,
    block: &Block<'_>,
    at: Tile,
    sums: &[[f32; MAX_CHANNELS]; P],
    out: *mut f32,
) {
    let plane = g.oh * g.ow;
    for o in 0..block.channels {
        let b = block.bias.map_or(0.0, |bv| bv[o]);
        let dst = out.wrapping_add(o * plane + at.oy * g.ow + at.x0);
        for (p, sum) in sums.iter().enumerate() {
            // SAFETY: position x0 + p < ow of row oy in output plane o of the block.
            unsafe { *dst.add(p) = g.act.apply(sum[o] + b) };
        }
    }
}

/// Unreachable without AVX-512 ([`applies`] is false).
///
/// # Safety
/// Never callable on this architecture.
#[cfg(not(target_arch = "x86_64"))]
unsafe fn tile_avx512<const P: usize>(
    _g: &Geometry,
    _image: &[f32],
    _block: &Block<'_>,
    _at: Tile,
    _out: *mut f32,
) {
    unreachable!("direct conv without AVX-512")
}

/// Unreachable without AVX2 ([`applies`] is false).
///
/// # Safety
/// Never callable on this architecture.
#[cfg(not(target_arch = "x86_64"))]
unsafe fn tile_avx2<const P: usize>(
    _g: &Geometry,
    _image: &[f32],
    _block: &Block<'_>,
    _at: Tile,
    _out: *mut f32,
) {
    unreachable!("direct conv without AVX2")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::compare::compare;
    use crate::backend::cpu::conv::{conv2d_into as im2col_conv2d_into, ConvScratch};
    use crate::tensor::Tensor;

    /// Odd sizes, strides 1–3, square and oblong kernels, paddings 0–3, a last channel block
    /// of 1 to 31 channels, batches 1–2, biases and activations, one pass and several (with a
    /// short last one), against the im2col path, with both outputs and the scratch poisoned
    /// with NaN beforehand. Runs this CPU's register blocks whether or not [`applies`] would
    /// pick them for the shape.
    #[test]
    fn matches_the_im2col_conv() {
        // Every unit this CPU has: an AVX-512 machine runs the AVX2 blocks too.
        let units: Vec<Lanes> = [
            (Lanes::Avx512, epilogue_gemm::available()),
            (Lanes::Avx2, panel_gemm::available()),
        ]
        .into_iter()
        .filter_map(|(lanes, has)| has.then_some(lanes))
        .collect();
        if units.is_empty() {
            eprintln!("skipped: neither AVX-512F nor AVX2 + FMA");
            return;
        }
        // (input, oc, kernel, stride, padding, activation)
        type Case = (Shape, usize, (usize, usize), usize, usize, Activation);
        let cases: [Case; 10] = [
            (
                [1, 64, 23, 31],
                33,
                (5, 5),
                2,
                2,
                Activation::LeakyRelu(0.2),
            ),
            ([2, 24, 17, 13], 32, (3, 3), 1, 1, Activation::Relu),
            ([1, 9, 29, 37], 70, (5, 5), 2, 0, Activation::None),
            ([1, 1, 19, 21], 48, (7, 7), 2, 3, Activation::Relu),
            ([1, 3, 21, 18], 64, (5, 5), 2, 2, Activation::LeakyRelu(0.2)),
            ([1, 30, 11, 9], 45, (3, 3), 3, 1, Activation::Sigmoid),
            ([2, 40, 7, 15], 32, (2, 3), 1, 2, Activation::Tanh),
            ([1, 80, 3, 5], 64, (3, 3), 2, 1, Activation::None),
            // 2525 terms: passes of 10 channels, the last of 1 (case 0: 6 of 10, 1 of 4).
            (
                [1, 101, 13, 11],
                19,
                (5, 5),
                2,
                2,
                Activation::LeakyRelu(0.2),
            ),
            // 2421 terms: passes of 28 channels, the last of 17; several bands of rows.
            ([2, 269, 31, 9], 17, (3, 3), 1, 1, Activation::Relu),
        ];
        for (i, (xs, oc, (kh, kw), stride, padding, activation)) in cases.into_iter().enumerate() {
            let conv = Conv2d {
                weight: Tensor::random([oc, xs[1], kh, kw], 30 + i as u64, -0.5, 0.5),
                bias: (i % 2 == 0).then(|| (0..oc).map(|o| o as f32 * 0.01 - 0.3).collect()),
                stride,
                padding,
                groups: 1,
                activation,
                dilation: 1,
            };
            let x = Tensor::random(xs, 40 + i as u64, -1.0, 1.0);
            let (oh, ow) = conv.output_hw(xs[2], xs[3]).unwrap();
            let len = xs[0] * oc * oh * ow;
            let mut want = vec![f32::NAN; len];
            im2col_conv2d_into(x.data(), xs, &conv, &mut want, &mut ConvScratch::new());
            for &lanes in &units {
                let mut got = vec![f32::NAN; len];
                let mut scratch = ConvScratch::new();
                let width = lanes.channels();
                let (padded, bufs) = scratch
                    .shared_and_workers(padded_floats(xs, &conv), partial_floats(xs, &conv, width));
                padded.fill(f32::NAN);
                bufs.iter_mut().for_each(|b| b.fill(f32::NAN));
                let packed = pack_weights_for(&conv, width);
                conv2d_on(lanes, x.data(), xs, &conv, &packed, &mut scratch, &mut got);
                let os = [xs[0], oc, oh, ow];
                compare(
                    &format!("direct conv case {i} on {lanes:?}"),
                    &os,
                    &got,
                    &want,
                    1e-4,
                    1e-4,
                )
                .unwrap();
            }
        }
    }

    #[test]
    fn applies_to_dense_convs_with_enough_outputs_and_terms_only() {
        let conv = |oc: usize, ic: usize, k: usize, groups: usize| Conv2d {
            weight: Tensor::zeros([oc, ic / groups, k, k]),
            bias: None,
            stride: 2,
            padding: 1,
            groups,
            activation: Activation::None,
            dilation: 1,
        };
        match Lanes::detect() {
            Some(Lanes::Avx512) => {
                assert!(applies(&conv(64, 64, 5, 1)));
                assert!(applies(&conv(64, 3, 5, 1)));
                assert!(!applies(&conv(16, 64, 3, 1)), "too few output channels");
            }
            Some(Lanes::Avx2) => {
                assert!(applies(&conv(64, 64, 5, 1)));
                assert!(applies(&conv(16, 512, 3, 1)));
                assert!(!applies(&conv(64, 3, 5, 1)), "too few terms for AVX2");
                assert!(!applies(&conv(8, 512, 3, 1)), "too few output channels");
            }
            None => assert!(!applies(&conv(64, 64, 5, 1)), "no vector unit"),
        }
        assert!(!applies(&conv(32, 3, 3, 1)), "too few terms per output");
        assert!(
            !applies(&conv(64, 64, 1, 1)),
            "a 1×1 conv is a plain product"
        );
        assert!(!applies(&conv(64, 64, 3, 64)), "depthwise");
        assert!(!applies(&conv(64, 64, 3, 2)), "grouped");
    }
}
