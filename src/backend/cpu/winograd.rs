//! Winograd F(2×2, 3×3) for dense 3×3 stride-1 convolutions on the CPU (Lavin & Gray, "Fast
//! Algorithms for Convolutional Neural Networks", CVPR 2016).
//!
//! Every 2×2 block of outputs ("tile") reads a 4×4 input patch d. With the weights transformed
//! once, U = G g Gᵀ (`[16][oc][ic]`, at plan compile), a tile is Y = Aᵀ [Σ_c U_c ⊙ (Bᵀ d_c B)] A:
//! 16 products of `oc × ic` weights with the transformed patches, i.e. 16·ic·oc multiply-adds
//! per 4 outputs instead of 36·ic·oc (2.25× fewer). The work is cut into blocks of whole tile
//! rows that the workers take one at a time ([`conv::for_each_task`]); per block a worker
//! transforms the patches of every input channel into its scratch, runs the 16 products (the
//! [`EpilogueGemm`] on AVX-512, else the `gemm` crate) and transforms the results back into the
//! output rows with bias and activation. The transforms run along a tile row as vectors over
//! the tiles: the input rows are split into even and odd columns first, so a patch column is a
//! contiguous run.

use super::conv::{self, SharedMut};
use super::epilogue_gemm::{self, EpilogueGemm};
use super::gemm::{sgemm, Strided, Threads};
use crate::nn::graph::{Activation, Conv2d};
use crate::tensor::Shape;

/// Fewest input and output channels for which the transforms pay (single-thread CPU time
/// against the im2col GEMM: 32→32 at 320×256 −10 %, 64→64 at 160×128 −23 %, 128→128 and
/// deeper −35 %; 16→16 +30 %).
const MIN_CHANNELS: usize = 32;
/// Target `f32`s of one block's transformed patches and products (a core's L2).
const BLOCK_FLOATS: usize = 192 * 1024;
/// Fewest tiles per block (the products' width).
const MIN_BLOCK_TILES: usize = 64;

/// Fewest input and output channels for which the transforms beat the direct conv
/// ([`direct_conv`](super::direct_conv), single-thread CPU time: 256→256 at 40×32 −20 %,
/// 64→64 at 160×128 −6 %; 32→32 at 320×256 +20 %, 64→32 at 160×120 +10 %, 512→32 at 20×15
/// twice as slow).
const MIN_CHANNELS_OVER_DIRECT: usize = 64;

/// Whether `conv` (one [`applies`] accepts) runs faster as Winograd than as a direct conv.
pub(crate) fn beats_direct(conv: &Conv2d) -> bool {
    let [oc, icg, _, _] = conv.weight.shape();
    icg >= MIN_CHANNELS_OVER_DIRECT && oc >= MIN_CHANNELS_OVER_DIRECT
}

/// Whether `conv` runs as Winograd F(2×2, 3×3): dense (one group), 3×3, stride 1, undilated,
/// with at least [`MIN_CHANNELS`] input and output channels.
pub(crate) fn applies(conv: &Conv2d) -> bool {
    let [oc, icg, kh, kw] = conv.weight.shape();
    (kh, kw) == (3, 3)
        && conv.stride == 1
        && conv.dilation == 1
        && conv.groups == 1
        && icg >= MIN_CHANNELS
        && oc >= MIN_CHANNELS
}

/// The transformed weights U = G g Gᵀ of `conv` (3×3, one group), laid out `[16][oc][ic]`:
/// product ξ = 4·i + j multiplies the `oc × ic` matrix `u[ξ·oc·ic..]`.
pub(crate) fn transform_weights(conv: &Conv2d) -> Vec<f32> {
    let [oc, ic, _, _] = conv.weight.shape();
    let g = conv.weight.data();
    let mut u = vec![0.0f32; 16 * oc * ic];
    // G = [[1, 0, 0], [½, ½, ½], [½, −½, ½], [0, 0, 1]], in f64.
    let apply_g = |a: f64, b: f64, c: f64| [a, 0.5 * (a + b + c), 0.5 * (a - b + c), c];
    for o in 0..oc {
        for c in 0..ic {
            let k = &g[(o * ic + c) * 9..][..9];
            let k = |r: usize, s: usize| f64::from(k[r * 3 + s]);
            // Columns of G g (4 × 3), then each row of that times Gᵀ.
            let cols: [[f64; 4]; 3] = std::array::from_fn(|s| apply_g(k(0, s), k(1, s), k(2, s)));
            for i in 0..4 {
                let row = apply_g(cols[0][i], cols[1][i], cols[2][i]);
                for (j, &v) in row.iter().enumerate() {
                    u[((i * 4 + j) * oc + o) * ic + c] = v as f32;
                }
            }
        }
    }
    u
}

/// How a conv's tiles are cut into blocks.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Blocks {
    ic: usize,
    oc: usize,
    /// Input and output planes.
    hw: (usize, usize),
    ohw: (usize, usize),
    pad: usize,
    /// Tiles per tile row and tile rows.
    tw: usize,
    th: usize,
    /// Tile rows per block.
    rows: usize,
}

impl Blocks {
    /// The blocks of `conv` on input shape `xs` (validated by the caller).
    pub(crate) fn of(xs: Shape, conv: &Conv2d) -> Self {
        let [_, ic, h, w] = xs;
        let oc = conv.out_channels();
        let (oh, ow) = conv.output_hw(h, w).unwrap_or((1, 1));
        let (tw, th) = (ow.div_ceil(2), oh.div_ceil(2));
        let tiles = (BLOCK_FLOATS / (16 * (ic + oc))).max(MIN_BLOCK_TILES);
        Self {
            ic,
            oc,
            hw: (h, w),
            ohw: (oh, ow),
            pad: conv.padding,
            tw,
            th,
            rows: (tiles / tw.max(1)).clamp(1, th.max(1)),
        }
    }

    /// Tiles in one block (the products' width).
    fn width(&self) -> usize {
        self.rows * self.tw
    }

    /// Floats of scratch one worker needs: the transformed patches and products of a block,
    /// then room for the even/odd input rows and the row transforms (or the output
    /// transform's intermediates, which fit the same room).
    pub(crate) fn scratch_floats(&self) -> usize {
        16 * (self.ic + self.oc) * self.width() + 8 * (self.tw + 1) + 16 * self.tw
    }
}

/// `conv` (a conv [`applies`] accepts, with `u` = [`transform_weights`]) of `x` (shape `xs`)
/// into `out` (`[n, oc, oh, ow]`), with the conv's bias and activation.
pub(crate) fn conv2d_into(
    x: &[f32],
    xs: Shape,
    conv: &Conv2d,
    u: &[f32],
    out: &mut [f32],
    scratch: &mut conv::ConvScratch,
) {
    let layout = Blocks::of(xs, conv);
    let blocks = layout.th.div_ceil(layout.rows);
    let total = xs[0] * blocks;
    let bufs = scratch.worker_buffers(layout.scratch_floats());
    let out_ptr = SharedMut(out.as_mut_ptr());
    let direct = epilogue_gemm::available();
    conv::for_each_task(bufs, total, |buf, t| {
        let (b, block) = (t / blocks, t % blocks);
        let rows = block * layout.rows..((block + 1) * layout.rows).min(layout.th);
        let plane = layout.hw.0 * layout.hw.1;
        let image = &x[b * layout.ic * plane..(b + 1) * layout.ic * plane];
        let nb = layout.width();
        let (v, rest) = buf.split_at_mut(16 * layout.ic * nb);
        let (m, rest) = rest.split_at_mut(16 * layout.oc * nb);
        transform_patches(image, &layout, rows.clone(), v, rest);
        let used = rows.len() * layout.tw;
        for xi in 0..16 {
            let ui = &u[xi * layout.oc * layout.ic..(xi + 1) * layout.oc * layout.ic];
            let vi = &v[xi * layout.ic * nb..(xi + 1) * layout.ic * nb];
            let mi = &mut m[xi * layout.oc * nb..(xi + 1) * layout.oc * nb];
            product(ui, vi, mi, (layout.oc, layout.ic, nb, used), direct);
        }
        // SAFETY: block t alone writes the output rows of its tile rows of image b.
        unsafe { transform_outputs(m, &layout, conv, rows, out_ptr, b, rest) };
    });
}

/// `m[oc × nb] ← u[oc × ic] · v[ic × nb]` over the first `used` columns.
fn product(
    u: &[f32],
    v: &[f32],
    m: &mut [f32],
    (oc, ic, nb, used): (usize, usize, usize, usize),
    direct: bool,
) {
    if direct {
        let g = EpilogueGemm {
            w: u,
            w_strides: (ic, 1),
            m: oc,
            k: ic,
            bias: None,
            act: Activation::None,
            stream: false,
        };
        // SAFETY: AVX-512F checked by the caller (`direct`); v holds ic rows of nb ≥ used
        // columns, m oc rows of nb.
        unsafe { g.run(v, nb, used, m.as_mut_ptr(), nb) };
    } else {
        // SAFETY: lhs [oc × ic], rhs [ic × used] at stride nb, dst [oc × used] at stride nb;
        // in bounds and disjoint.
        unsafe {
            sgemm(
                oc,
                used,
                ic,
                Strided::rows(m.as_mut_ptr(), nb),
                false,
                Strided::rows(u.as_ptr(), ic),
                Strided::rows(v.as_ptr(), nb),
                Threads::One,
            );
        }
    }
}

/// `dst = a + sb·b` element-wise (`sb` = ±1: exact), in a form the compiler vectorises.
fn lin2(dst: &mut [f32], a: &[f32], b: &[f32], sb: f32) {
    for ((d, &a), &b) in dst.iter_mut().zip(a).zip(b) {
        *d = a + sb * b;
    }
}

/// `dst = a + sb·b + sc·c` element-wise (`sb`, `sc` = ±1: exact).
fn lin3(dst: &mut [f32], a: &[f32], b: &[f32], c: &[f32], sb: f32, sc: f32) {
    for (((d, &a), &b), &c) in dst.iter_mut().zip(a).zip(b).zip(c) {
        *d = a + sb * b + sc * c;
    }
}

/// Splits input row `line` (or a zero row: `None`) into `even[x] = line[2x − pad]` and
/// `odd[x] = line[2x + 1 − pad]`, zero outside the row.
fn split_row(line: Option<&[f32]>, pad: usize, even: &mut [f32], odd: &mut [f32]) {
    let Some(line) = line else {
        even.fill(0.0);
        odd.fill(0.0);
        return;
    };
    let w = line.len() as isize;
    let at = |col: isize| {
        if (0..w).contains(&col) {
            line[col as usize]
        } else {
            0.0
        }
    };
    // Interior: both columns inside the row.
    let lo = pad.div_ceil(2).min(even.len());
    let hi = ((line.len() + pad).saturating_sub(1) / 2).clamp(lo, even.len());
    for x in (0..lo).chain(hi..even.len()) {
        let col = 2 * x as isize - pad as isize;
        even[x] = at(col);
        odd[x] = at(col + 1);
    }
    if hi > lo {
        let pairs = line[2 * lo - pad..2 * hi - pad].chunks_exact(2);
        for ((e, o), pair) in even[lo..hi].iter_mut().zip(&mut odd[lo..hi]).zip(pairs) {
            *e = pair[0];
            *o = pair[1];
        }
    }
}

/// V = Bᵀ d B for every input channel and tile of tile rows `rows` of one image, into
/// `v[(ξ·ic + c)·nb + n]` (n: the tile's index in the block). `tmp` holds the even/odd rows
/// and the row transforms.
fn transform_patches(
    image: &[f32],
    layout: &Blocks,
    rows: std::ops::Range<usize>,
    v: &mut [f32],
    tmp: &mut [f32],
) {
    let (h, w) = layout.hw;
    let (tw, nb, pad) = (layout.tw, layout.width(), layout.pad);
    let (halves, rest) = tmp.split_at_mut(8 * (tw + 1));
    let hrow = &mut rest[..16 * tw];
    for c in 0..layout.ic {
        let src = &image[c * h * w..(c + 1) * h * w];
        for (local, ty) in rows.clone().enumerate() {
            for r in 0..4 {
                // Input row 2ty + r − pad, then the row times B: with d0 = e[x], d1 = o[x],
                // d2 = e[x + 1], d3 = o[x + 1]: h_r0 = d0 − d2, h_r1 = d1 + d2,
                // h_r2 = d2 − d1, h_r3 = d1 − d3.
                let iy = (2 * ty + r).checked_sub(pad).filter(|&y| y < h);
                let line = iy.map(|y| &src[y * w..(y + 1) * w]);
                let (even, odd) = halves[..2 * (tw + 1)].split_at_mut(tw + 1);
                split_row(line, pad, even, odd);
                let (even, odd) = (&even[..], &odd[..]);
                let out = &mut hrow[4 * r * tw..4 * (r + 1) * tw];
                let (h0, rest) = out.split_at_mut(tw);
                let (h1, rest) = rest.split_at_mut(tw);
                let (h2, h3) = rest.split_at_mut(tw);
                lin2(h0, &even[..tw], &even[1..], -1.0);
                lin2(h1, &odd[..tw], &even[1..], 1.0);
                lin2(h2, &even[1..], &odd[..tw], -1.0);
                lin2(h3, &odd[..tw], &odd[1..], -1.0);
            }
            // Bᵀ down the rows: V_0j = h_0j − h_2j, V_1j = h_1j + h_2j, V_2j = h_2j − h_1j,
            // V_3j = h_1j − h_3j.
            for j in 0..4 {
                let hr = |r: usize| &hrow[(4 * r + j) * tw..(4 * r + j + 1) * tw];
                let (a0, a1, a2, a3) = (hr(0), hr(1), hr(2), hr(3));
                let at = |i: usize| ((4 * i + j) * layout.ic + c) * nb + local * tw;
                lin2(&mut v[at(0)..at(0) + tw], a0, a2, -1.0);
                lin2(&mut v[at(1)..at(1) + tw], a1, a2, 1.0);
                lin2(&mut v[at(2)..at(2) + tw], a2, a1, -1.0);
                lin2(&mut v[at(3)..at(3) + tw], a1, a3, -1.0);
            }
        }
    }
}

/// Y = Aᵀ M A of every output channel and tile of tile rows `rows`, plus bias and activation,
/// into image `b`'s output planes. `tmp` holds one tile row's intermediate and output vectors.
///
/// # Safety
/// `out` must address the whole `[n, oc, oh, ow]` output, and nobody else may touch the output
/// rows of tile rows `rows` of image `b` meanwhile.
unsafe fn transform_outputs(
    m: &[f32],
    layout: &Blocks,
    conv: &Conv2d,
    rows: std::ops::Range<usize>,
    out: SharedMut,
    b: usize,
    tmp: &mut [f32],
) {
    let (oh, ow) = layout.ohw;
    let (tw, nb, oc) = (layout.tw, layout.width(), layout.oc);
    let (s, y) = tmp[..12 * tw].split_at_mut(8 * tw);
    for o in 0..oc {
        let bias = conv.bias.as_ref().map_or(0.0, |bv| bv[o]);
        for (local, ty) in rows.clone().enumerate() {
            let mv = |xi: usize| &m[(xi * oc + o) * nb + local * tw..][..tw];
            // Aᵀ = [[1, 1, 1, 0], [0, 1, −1, −1]] down the rows (s0, s1), then across.
            for j in 0..4 {
                let (s0, s1) = s[2 * j * tw..(2 * j + 2) * tw].split_at_mut(tw);
                lin3(s0, mv(j), mv(4 + j), mv(8 + j), 1.0, 1.0);
                lin3(s1, mv(4 + j), mv(8 + j), mv(12 + j), -1.0, -1.0);
            }
            let sv = |j: usize, i: usize| &s[(2 * j + i) * tw..(2 * j + i + 1) * tw];
            for i in 0..2 {
                let (left, right) = y[2 * i * tw..(2 * i + 2) * tw].split_at_mut(tw);
                lin3(left, sv(0, i), sv(1, i), sv(2, i), 1.0, 1.0);
                lin3(right, sv(1, i), sv(2, i), sv(3, i), -1.0, -1.0);
            }
            for i in 0..2 {
                let oy = 2 * ty + i;
                if oy >= oh {
                    break;
                }
                let first = ((b * oc + o) * oh + oy) * ow;
                // SAFETY: row oy of plane (b, o) lies inside `out`, and only this block's
                // tile row ty writes it (the caller's contract).
                let dst = unsafe { std::slice::from_raw_parts_mut(out.get().add(first), ow) };
                let (left, right) = y[2 * i * tw..(2 * i + 2) * tw].split_at(tw);
                for ((pair, &l), &r) in dst.chunks_mut(2).zip(left).zip(right) {
                    pair[0] = l;
                    if let Some(second) = pair.get_mut(1) {
                        *second = r;
                    }
                }
                conv::epilogue(dst, bias, conv.activation);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::compare::compare;
    use crate::tensor::Tensor;

    /// Odd sizes (an odd output row and column), paddings 0–2, widths that make one block or
    /// many, biases and activations, against the im2col path; the output poisoned with NaN.
    #[test]
    fn matches_the_im2col_conv() {
        // (input, oc, padding, activation)
        let cases: [(Shape, usize, usize, Activation); 5] = [
            ([1, 32, 9, 13], 32, 1, Activation::None),
            ([2, 33, 12, 7], 35, 0, Activation::Relu),
            ([1, 40, 5, 6], 33, 2, Activation::LeakyRelu(0.1)),
            ([1, 32, 41, 70], 36, 1, Activation::Relu),
            ([3, 64, 3, 3], 32, 1, Activation::None),
        ];
        for (i, (xs, oc, padding, activation)) in cases.into_iter().enumerate() {
            let conv = Conv2d {
                weight: Tensor::random([oc, xs[1], 3, 3], 10 + i as u64, -1.0, 1.0),
                bias: (i % 2 == 0).then(|| (0..oc).map(|o| o as f32 * 0.03 - 0.2).collect()),
                stride: 1,
                padding,
                groups: 1,
                activation,
                dilation: 1,
            };
            assert!(applies(&conv));
            let x = Tensor::random(xs, 20 + i as u64, -1.0, 1.0);
            let (oh, ow) = conv.output_hw(xs[2], xs[3]).unwrap();
            let os = [xs[0], oc, oh, ow];
            let mut scratch = conv::ConvScratch::new();
            let mut want = vec![f32::NAN; os.iter().product()];
            conv::conv2d_into(x.data(), xs, &conv, &mut want, &mut scratch);
            let mut got = vec![f32::NAN; os.iter().product()];
            let u = transform_weights(&conv);
            conv2d_into(x.data(), xs, &conv, &u, &mut got, &mut scratch);
            compare(&format!("winograd case {i}"), &os, &got, &want, 1e-4, 1e-4).unwrap();
        }
    }

    #[test]
    fn applies_to_dense_3x3_stride_1_only() {
        let conv = |oc: usize, ic: usize, k: usize, stride: usize, groups: usize| Conv2d {
            weight: Tensor::zeros([oc, ic / groups, k, k]),
            bias: None,
            stride,
            padding: 1,
            groups,
            activation: Activation::None,
            dilation: 1,
        };
        assert!(applies(&conv(32, 32, 3, 1, 1)));
        assert!(!applies(&conv(32, 32, 3, 2, 1)));
        assert!(!applies(&conv(32, 32, 5, 1, 1)));
        assert!(!applies(&conv(32, 32, 3, 1, 32)));
        assert!(!applies(&conv(16, 32, 3, 1, 1)));
        assert!(!applies(&conv(32, 3, 3, 1, 1)));
    }
}
