//! Dense k×k convolutions without an im2col matrix, for AVX-512 CPUs.
//!
//! The im2col path copies every input value k² times (25× for ToolNet-C's 5×5 stride-2
//! extractor) before its product; here a register block of up to [`MAX_POSITIONS`] output
//! positions of one row × [`OC_BLOCK`] output channels accumulates straight from the input:
//! per input channel and tap, two vectors of packed weights (16 output channels each) and one
//! broadcast input value per position. The input is first copied once into a zero-padded
//! buffer, so no tap needs a bounds test. The weights are packed once, at plan compile
//! ([`pack_weights`]): `[channel block][input channel][ky][kx][OC_BLOCK]`, zero-filled past the
//! last output channel.
//!
//! Each output is summed in the im2col matrix's row order (input channel, ky, kx) with one
//! fused multiply-add per term from zero, then bias and activation, as
//! [`EpilogueGemm`](super::epilogue_gemm::EpilogueGemm) sums a tile of the im2col matrix.

use super::conv::SharedMut;
use super::epilogue_gemm;
use crate::nn::graph::{Activation, Conv2d};
use crate::tensor::Shape;
use rayon::prelude::*;

/// Output channels per register block (two 16-lane vectors).
pub(crate) const OC_BLOCK: usize = 32;
/// Most output positions of one row per register block (2 × 12 accumulators, two weight
/// vectors and a broadcast fit the 32 vector registers).
const MAX_POSITIONS: usize = 12;
/// Fewest output positions one task computes (a few rows of a narrow plane).
const TASK_POSITIONS: usize = 256;
/// Fewest output channels for which the direct loop pays (single-thread CPU time against
/// the im2col GEMM: 3→64 7×7/2 at 640×512 −23 %, 64→128 3×3/2 −22 %, 16→32 3×3/1 −20 %;
/// 16→16 3×3/1, half of each register block idle, +10 %).
const MIN_OUTPUTS: usize = OC_BLOCK;
/// Fewest terms per output (`ic·kh·kw`) for which the direct loop pays: a block's transposing
/// store costs about as much as a few dozen of its multiply-adds (2 threads, `bench models
/// --profile`: the 1→32 and 3→32 3×3 stems of the UNet/WNet/LNSeg models at 640×512 were
/// 0–50 % slower than im2col, ToolNet-C's 3→64 5×5/2 stem (75 terms) 40 % faster).
const MIN_TERMS: usize = 48;

/// Whether `conv` runs here: dense (one group), undilated, a kernel larger than 1×1, at least
/// [`MIN_OUTPUTS`] output channels and [`MIN_TERMS`] terms per output, on a CPU with AVX-512F.
pub(crate) fn applies(conv: &Conv2d) -> bool {
    let [oc, icg, kh, kw] = conv.weight.shape();
    conv.groups == 1
        && conv.dilation == 1
        && kh * kw > 1
        && oc >= MIN_OUTPUTS
        && icg * kh * kw >= MIN_TERMS
        && epilogue_gemm::available()
}

/// `conv`'s weights packed for the register blocks: block `b` holds output channels
/// `b·OC_BLOCK ..` as `[ic][ky][kx][OC_BLOCK]`.
pub(crate) fn pack_weights(conv: &Conv2d) -> Vec<f32> {
    let [oc, ic, kh, kw] = conv.weight.shape();
    let terms = ic * kh * kw;
    let w = conv.weight.data();
    let blocks = oc.div_ceil(OC_BLOCK);
    let mut packed = vec![0.0f32; blocks * terms * OC_BLOCK];
    for o in 0..oc {
        let (b, lane) = (o / OC_BLOCK, o % OC_BLOCK);
        for t in 0..terms {
            packed[(b * terms + t) * OC_BLOCK + lane] = w[o * terms + t];
        }
    }
    packed
}

/// Floats of the zero-padded input copy for `conv` on `xs`.
pub(crate) fn padded_floats(xs: Shape, conv: &Conv2d) -> usize {
    let [n, c, h, w] = xs;
    n * c * (h + 2 * conv.padding) * (w + 2 * conv.padding)
}

/// The geometry one task works in.
#[derive(Clone, Copy)]
struct Geometry {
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

/// `conv` (one [`applies`] accepts; `packed` = [`pack_weights`]) of `x` (shape `xs`) into
/// `out` (`[n, oc, oh, ow]`), with the conv's bias and activation; `padded` holds at least
/// [`padded_floats`].
pub(crate) fn conv2d_into(
    x: &[f32],
    xs: Shape,
    conv: &Conv2d,
    packed: &[f32],
    padded: &mut [f32],
    out: &mut [f32],
) {
    let [n, ic, h, w] = xs;
    let (oh, ow) = conv
        .output_hw(h, w)
        .expect("direct conv: shapes validated by the caller");
    let p = conv.padding;
    let (hp, wp) = (h + 2 * p, w + 2 * p);
    let padded = &mut padded[..n * ic * hp * wp];
    padded
        .par_chunks_mut(hp * wp)
        .zip(x.par_chunks(h * w))
        .for_each(|(dst, src)| pad_plane(src, (h, w), p, dst));
    let padded = &*padded;
    let g = Geometry {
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
    let blocks = g.oc.div_ceil(OC_BLOCK);
    let rows = TASK_POSITIONS.div_ceil(ow).clamp(1, oh);
    let bands = oh.div_ceil(rows);
    let terms = ic * g.kernel.0 * g.kernel.1;
    let out_ptr = SharedMut(out.as_mut_ptr());
    (0..n * blocks * bands).into_par_iter().for_each(|t| {
        let (b, rest) = (t / (blocks * bands), t % (blocks * bands));
        let (block, band) = (rest / bands, rest % bands);
        let image = &padded[b * ic * hp * wp..(b + 1) * ic * hp * wp];
        let o0 = block * OC_BLOCK;
        let block = Block {
            weights: &packed[block * terms * OC_BLOCK..(block + 1) * terms * OC_BLOCK],
            bias: conv.bias.as_deref().map(|bv| &bv[o0..]),
            channels: OC_BLOCK.min(g.oc - o0),
        };
        for oy in band * rows..((band + 1) * rows).min(oh) {
            // SAFETY: task t alone writes rows `band` of output channels o0.. of image b;
            // `run_row` writes only output channels o0..min(o0 + OC_BLOCK, oc) of row oy.
            unsafe {
                run_row(
                    &g,
                    image,
                    &block,
                    oy,
                    out_ptr.get().add((b * g.oc + o0) * oh * ow),
                )
            };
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
/// and how many channels it has (the last block may have fewer than [`OC_BLOCK`]).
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
/// valid for writes of row `oy` and written by nobody else meanwhile.
unsafe fn run_row(g: &Geometry, image: &[f32], block: &Block<'_>, oy: usize, out: *mut f32) {
    let per_block = g.ow.div_ceil(g.ow.div_ceil(MAX_POSITIONS));
    let mut x0 = 0;
    while x0 < g.ow {
        let at = Tile { oy, x0 };
        // SAFETY: forwarded from the caller; the tile's positions lie in the row.
        unsafe {
            match per_block.min(g.ow - x0) {
                1 => tile::<1>(g, image, block, at, out),
                2 => tile::<2>(g, image, block, at, out),
                3 => tile::<3>(g, image, block, at, out),
                4 => tile::<4>(g, image, block, at, out),
                5 => tile::<5>(g, image, block, at, out),
                6 => tile::<6>(g, image, block, at, out),
                7 => tile::<7>(g, image, block, at, out),
                8 => tile::<8>(g, image, block, at, out),
                9 => tile::<9>(g, image, block, at, out),
                10 => tile::<10>(g, image, block, at, out),
                11 => tile::<11>(g, image, block, at, out),
                _ => tile::<12>(g, image, block, at, out),
            }
        }
        x0 += per_block;
    }
}

/// Where a register block starts: output row and first column.
#[derive(Clone, Copy)]
struct Tile {
    oy: usize,
    x0: usize,
}

/// `P` output positions from `at` × the block's output channels.
///
/// # Safety
/// As [`run_row`]; `at.x0 + P ≤ ow` and AVX-512F available ([`applies`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn tile<const P: usize>(
    g: &Geometry,
    image: &[f32],
    block: &Block<'_>,
    at: Tile,
    out: *mut f32,
) {
    use std::arch::x86_64::*;
    let (kh, kw) = g.kernel;
    let s = g.stride;
    debug_assert!(at.x0 + P <= g.ow && block.weights.len() >= g.ic * kh * kw * OC_BLOCK);
    let mut acc = [[_mm512_setzero_ps(); 2]; P];
    let mut wv = block.weights.as_ptr();
    let img = image.as_ptr();
    for c in 0..g.ic {
        for ky in 0..kh {
            // The padded input row this tap row reads, at the block's first position.
            let row = img.wrapping_add((c * g.hp + at.oy * s + ky) * g.wp + at.x0 * s);
            for kx in 0..kw {
                // SAFETY: the packed block holds ic·kh·kw groups of OC_BLOCK weights, read in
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
                wv = wv.wrapping_add(OC_BLOCK);
            }
        }
    }
    // Transpose the block through a stack tile: position-major sums to channel-major rows.
    let mut sums = [[0.0f32; OC_BLOCK]; P];
    for (dst, a) in sums.iter_mut().zip(&acc) {
        // SAFETY: each row of `sums` holds OC_BLOCK = 32 floats.
        unsafe {
            _mm512_storeu_ps(dst.as_mut_ptr(), a[0]);
            _mm512_storeu_ps(dst.as_mut_ptr().add(16), a[1]);
        }
    }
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
unsafe fn tile<const P: usize>(
    _g: &Geometry,
    _image: &[f32],
    _block: &Block<'_>,
    _at: Tile,
    _out: *mut f32,
) {
    unreachable!("direct conv without AVX-512")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::compare::compare;
    use crate::backend::cpu::conv::{conv2d_into as im2col_conv2d_into, ConvScratch};
    use crate::tensor::Tensor;

    /// Odd sizes, strides 1–3, square and oblong kernels, paddings 0–3, a last channel block
    /// of 1 to 31 channels, batches 1–2, biases and activations, against the im2col path, with
    /// both outputs and the padded input poisoned with NaN beforehand.
    #[test]
    fn matches_the_im2col_conv() {
        if !epilogue_gemm::available() {
            eprintln!("skipped: no AVX-512F");
            return;
        }
        // (input, oc, kernel, stride, padding, activation)
        type Case = (Shape, usize, (usize, usize), usize, usize, Activation);
        let cases: [Case; 8] = [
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
            assert!(applies(&conv), "case {i} should run here");
            let x = Tensor::random(xs, 40 + i as u64, -1.0, 1.0);
            let (oh, ow) = conv.output_hw(xs[2], xs[3]).unwrap();
            let len = xs[0] * oc * oh * ow;
            let mut want = vec![f32::NAN; len];
            im2col_conv2d_into(x.data(), xs, &conv, &mut want, &mut ConvScratch::new());
            let mut got = vec![f32::NAN; len];
            let mut padded = vec![f32::NAN; padded_floats(xs, &conv)];
            conv2d_into(
                x.data(),
                xs,
                &conv,
                &pack_weights(&conv),
                &mut padded,
                &mut got,
            );
            let os = [xs[0], oc, oh, ow];
            compare(
                &format!("direct conv case {i}"),
                &os,
                &got,
                &want,
                1e-4,
                1e-4,
            )
            .unwrap();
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
        if epilogue_gemm::available() {
            assert!(applies(&conv(64, 64, 5, 1)));
            assert!(applies(&conv(64, 3, 5, 1)));
        }
        assert!(!applies(&conv(32, 3, 3, 1)), "too few terms per output");
        assert!(
            !applies(&conv(64, 64, 1, 1)),
            "a 1×1 conv is a plain product"
        );
        assert!(!applies(&conv(16, 64, 3, 1)), "too few output channels");
        assert!(!applies(&conv(64, 64, 3, 64)), "depthwise");
        assert!(!applies(&conv(64, 64, 3, 2)), "grouped");
    }
}
