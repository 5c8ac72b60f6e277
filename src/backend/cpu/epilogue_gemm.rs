//! A conv's matrix product with its epilogue fused, for AVX-512 CPUs:
//! `out[o][j] = act(Σ_k w[o][k] · rhs[k][j] + bias[o])`, written straight into the output
//! planes.
//!
//! The `gemm` crate (stable Rust) stops at AVX2, and its result goes through a staging tile
//! that a second pass copies out with bias and activation. For the convs' short products
//! (pointwise convs, a separable band, an im2col tile of a few hundred rows) this kernel keeps
//! an 8-output × 32-column block of sums in registers over the whole `k` loop and stores the
//! finished values once. Each group of 8 outputs sweeps a chunk of `rhs` columns held in L2
//! before the next group, so the stores run along 8 output rows, and asks for the output's
//! cache lines a few blocks ahead: on planes too large for the caches the stores otherwise
//! wait on each line's read for ownership (a 32→32 separable unit at 640×512, one thread:
//! 14.5 → 7.9 ms).

use super::isa::{self, Isa};
use crate::nn::graph::Activation;

/// Outputs (rows of `w`) per register block.
const MR: usize = 8;
/// Columns per register block (two 16-lane vectors).
const NR: usize = 32;

/// Inner indices per slice (a longer inner dimension keeps its partial sums in the output
/// between slices): one block's slice of `rhs` (`KC × NR` floats, 32 KiB) fits L1.
const KC: usize = 256;

/// Floats of `rhs` (one slice of the inner dimension × a chunk of columns) that every output
/// block sweeps in turn before the next chunk: within L2, so each output block writes its rows
/// in runs of the chunk's width instead of one register block at a time over every row.
const CHUNK_FLOATS: usize = 64 * 1024;

/// How far ahead of its block (in columns of the same output rows) a block asks for the
/// output's cache lines.
const PREFETCH_COLS: usize = 8 * NR;

/// Where one register block works: the right operand, its column block, the slice of the inner
/// dimension, and the output rows.
#[derive(Clone)]
struct Block<'a> {
    rhs: (&'a [f32], usize),
    cols: usize,
    j: usize,
    inner: std::ops::Range<usize>,
    last: bool,
    out: *mut f32,
    out_stride: usize,
}

/// The left operand and epilogue of a product: `m` outputs of `k` weights each, an optional
/// bias per output and the activation.
#[derive(Clone, Copy, Debug)]
pub(crate) struct EpilogueGemm<'a> {
    /// `[m × k]` weights: weight `(o, kk)` is `w[o·w_strides.0 + kk·w_strides.1]` (`(k, 1)`
    /// row-major; `(1, m)` a `[k × m]` matrix read transposed, as a transposed conv's).
    pub w: &'a [f32],
    /// Distances between the weights of consecutive outputs and of consecutive inner indices.
    pub w_strides: (usize, usize),
    /// Outputs.
    pub m: usize,
    /// Inner dimension.
    pub k: usize,
    /// Per-output bias (`m` values), if any.
    pub bias: Option<&'a [f32]>,
    /// Activation after the bias.
    pub act: Activation,
    /// Store the finished values with non-temporal stores, past the caches (for an output far
    /// larger than them, which nothing reads before it is evicted anyway): no read for
    /// ownership, and the caches keep the operands. Only whole, line-aligned 16-lane runs are
    /// streamed; the rest is stored as usual.
    pub stream: bool,
}

/// Output floats (of one image) from which a conv streams its output ([`EpilogueGemm::stream`]):
/// 16 MiB, half the L3 of the machines the engine is tuned on.
pub(crate) const STREAM_FLOATS: usize = 4 << 20;

/// Whether this CPU runs [`EpilogueGemm::run`] (AVX-512F, not capped off: [`isa::level`]).
pub(crate) fn available() -> bool {
    isa::level() >= Isa::Avx512
}

impl EpilogueGemm<'_> {
    /// Writes `act(w · rhs + bias)` for the `[k × cols]` `rhs` (row `kk` at
    /// `rhs[kk·rhs_stride..]`): output `o`'s `cols` values go to `out + o·out_stride`.
    ///
    /// # Safety
    /// [`available`] must be true; `w` must hold every weight its strides address, `bias`
    /// `m` values, `rhs` `(k − 1)·rhs_stride + cols`; every output row
    /// `out + o·out_stride .. + cols` (`o < m`) must be valid for writes, not overlap `rhs`,
    /// `w` or another row, and be accessed by nobody else meanwhile.
    #[cfg(target_arch = "x86_64")]
    pub unsafe fn run(
        &self,
        rhs: &[f32],
        rhs_stride: usize,
        cols: usize,
        out: *mut f32,
        out_stride: usize,
    ) {
        let (rs, cs) = self.w_strides;
        debug_assert!(
            self.m == 0 || self.k == 0 || self.w.len() > (self.m - 1) * rs + (self.k - 1) * cs
        );
        debug_assert!(self.k == 0 || rhs.len() >= (self.k - 1) * rhs_stride + cols);
        debug_assert!(self.bias.is_none_or(|b| b.len() >= self.m));
        // SAFETY: forwarded from the caller's contract.
        unsafe { self.run_avx512(rhs, rhs_stride, cols, out, out_stride) }
    }

    /// Unreachable without AVX-512 ([`available`] is false).
    ///
    /// # Safety
    /// Never callable: [`available`] is false on this architecture.
    #[cfg(not(target_arch = "x86_64"))]
    pub unsafe fn run(
        &self,
        _rhs: &[f32],
        _rhs_stride: usize,
        _cols: usize,
        _out: *mut f32,
        _out_stride: usize,
    ) {
        unreachable!("EpilogueGemm::run without AVX-512")
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn run_avx512(
        &self,
        rhs: &[f32],
        rhs_stride: usize,
        cols: usize,
        out: *mut f32,
        out_stride: usize,
    ) {
        let rhs = (rhs, rhs_stride);
        let mut k0 = 0;
        loop {
            let inner = k0..(k0 + KC).min(self.k);
            let last = inner.end == self.k;
            let chunk = (CHUNK_FLOATS / inner.len() / NR * NR).max(NR);
            for j0 in (0..cols).step_by(chunk) {
                let j1 = (j0 + chunk).min(cols);
                let mut o = 0;
                while o < self.m {
                    for j in (j0..j1).step_by(NR) {
                        let at = Block {
                            rhs,
                            cols,
                            j,
                            inner: inner.clone(),
                            last,
                            out,
                            out_stride,
                        };
                        // SAFETY: rows o..o+R exist; columns j.. are masked to `cols`.
                        unsafe {
                            match (self.m - o).min(MR) {
                                MR => self.block::<MR>(o, &at),
                                1 => self.block::<1>(o, &at),
                                2 => self.block::<2>(o, &at),
                                3 => self.block::<3>(o, &at),
                                4 => self.block::<4>(o, &at),
                                5 => self.block::<5>(o, &at),
                                6 => self.block::<6>(o, &at),
                                _ => self.block::<7>(o, &at),
                            }
                        }
                    }
                    o += MR;
                }
            }
            if last {
                break;
            }
            k0 = inner.end;
        }
        if self.stream {
            // Non-temporal stores are weakly ordered: done before anyone reads the output.
            std::arch::x86_64::_mm_sfence();
        }
    }

    /// Outputs `o0 .. o0 + R`, columns `at.j .. min(at.j + NR, at.cols)`, inner indices
    /// `at.inner`: the sums start from zero on the first slice of the inner dimension and from
    /// the partial sums stored in the output on the later ones; the last slice applies bias and
    /// activation.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn block<const R: usize>(&self, o0: usize, at: &Block<'_>) {
        use std::arch::x86_64::*;
        let Block {
            rhs: (rhs, rhs_stride),
            cols,
            j,
            ref inner,
            last,
            out,
            out_stride,
        } = *at;
        let left = cols - j;
        let lanes = |n: usize| -> __mmask16 { ((1u32 << n.min(16)) - 1) as __mmask16 };
        let (m0, m1) = (lanes(left), lanes(left.saturating_sub(16)));
        let (w_rs, w_cs) = self.w_strides;
        let w = self.w.as_ptr();
        // The output lines a few blocks ahead start their read-for-ownership now: the stores of
        // the finished block would otherwise wait on memory.
        if !self.stream && j + PREFETCH_COLS < cols {
            for r in 0..R {
                let ahead = out.wrapping_add((o0 + r) * out_stride + j + PREFETCH_COLS);
                _mm_prefetch::<_MM_HINT_ET0>(ahead.cast());
                _mm_prefetch::<_MM_HINT_ET0>(ahead.wrapping_add(16).cast());
            }
        }
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        if inner.start > 0 {
            for (r, a) in acc.iter_mut().enumerate() {
                let row = out.wrapping_add((o0 + r) * out_stride + j);
                // SAFETY: the partial sums an earlier slice stored in row o0 + r, columns
                // j..cols (masked).
                unsafe {
                    a[0] = _mm512_maskz_loadu_ps(m0, row);
                    a[1] = _mm512_maskz_loadu_ps(m1, row.wrapping_add(16));
                }
            }
        }
        let mut src = rhs.as_ptr().wrapping_add(j + inner.start * rhs_stride);
        for kk in inner.clone() {
            // SAFETY: the masks keep the loads inside row kk's columns j..cols (masked-off
            // lanes are not accessed).
            let (b0, b1) = unsafe {
                (
                    _mm512_maskz_loadu_ps(m0, src),
                    _mm512_maskz_loadu_ps(m1, src.wrapping_add(16)),
                )
            };
            for (r, a) in acc.iter_mut().enumerate() {
                // SAFETY: o0 + r < m and kk < k, a weight the strides address.
                let wv = _mm512_set1_ps(unsafe { *w.add((o0 + r) * w_rs + kk * w_cs) });
                a[0] = _mm512_fmadd_ps(wv, b0, a[0]);
                a[1] = _mm512_fmadd_ps(wv, b1, a[1]);
            }
            src = src.wrapping_add(rhs_stride);
        }
        if !last {
            for (r, a) in acc.iter().enumerate() {
                let row = out.wrapping_add((o0 + r) * out_stride + j);
                // SAFETY: the masks keep the stores inside output row o0 + r's columns j..cols.
                unsafe {
                    _mm512_mask_storeu_ps(row, m0, a[0]);
                    _mm512_mask_storeu_ps(row.wrapping_add(16), m1, a[1]);
                }
            }
            return;
        }
        let zero = _mm512_setzero_ps();
        // Sigmoid and tanh read their values back: those stay in the cache.
        let streamed = self.stream && !matches!(self.act, Activation::Sigmoid | Activation::Tanh);
        for (r, a) in acc.iter().enumerate() {
            let o = o0 + r;
            let b = _mm512_set1_ps(self.bias.map_or(0.0, |bv| bv[o]));
            let dst = out.wrapping_add(o * out_stride + j);
            for (h, (&v, mask)) in a.iter().zip([m0, m1]).enumerate() {
                let t = _mm512_add_ps(v, b);
                let y = match self.act {
                    Activation::None => t,
                    Activation::Relu => _mm512_max_ps(t, zero),
                    Activation::LeakyRelu(alpha) => {
                        let neg = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(t, zero);
                        _mm512_mask_mul_ps(t, neg, t, _mm512_set1_ps(alpha))
                    }
                    Activation::Sigmoid | Activation::Tanh => t,
                };
                let d = dst.wrapping_add(16 * h);
                if streamed && mask == u16::MAX && d.align_offset(64) == 0 {
                    // SAFETY: all 16 lanes lie inside output row o's columns j..cols, and `d`
                    // is 64-byte aligned.
                    unsafe { _mm512_stream_ps(d, y) };
                } else {
                    // SAFETY: the mask keeps the store inside output row o's columns j..cols.
                    unsafe { _mm512_mask_storeu_ps(d, mask, y) };
                }
                if matches!(self.act, Activation::Sigmoid | Activation::Tanh) {
                    let n = left.saturating_sub(16 * h).min(16);
                    // SAFETY: the n values just stored, inside row o.
                    let vals = unsafe { std::slice::from_raw_parts_mut(d, n) };
                    vals.iter_mut().for_each(|x| *x = self.act.apply(*x));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every row-block remainder (m = 1..=17) and column tail (cols = 1, 16, 31, 33, 70, and 300:
    /// output prefetches ahead, and with three slices two column chunks), inner dimensions of
    /// one and of three slices, each activation, weights row-major and read transposed, `rhs`
    /// rows packed and spaced apart, outputs stored and streamed,
    /// against a plain f64 product with the same epilogue; output rows at a stride larger than
    /// `cols`, whose gaps must stay untouched.
    #[test]
    fn matches_an_f64_product_on_every_block_remainder() {
        if !available() {
            eprintln!("skipped: no AVX-512F");
            return;
        }
        let acts = [
            Activation::None,
            Activation::Relu,
            Activation::LeakyRelu(0.1),
            Activation::Sigmoid,
            Activation::Tanh,
        ];
        let mut seed = 1u32;
        let mut next = move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        };
        for m in 1..=17 {
            for (ci, cols) in [1, 16, 31, 33, 70, 300].into_iter().enumerate() {
                // Every fifth row count also spans three slices of the inner dimension.
                let k = 1 + (m * 7 + ci * 3) % 40 + if m % 5 == 0 { 2 * KC } else { 0 };
                let act = acts[(m + ci) % acts.len()];
                let w: Vec<f32> = (0..m * k).map(|_| next()).collect();
                // Odd cases: weights stored `[k × m]`, `rhs` rows 3 floats apart from each other.
                let odd = (m + ci) % 2 == 1;
                let w_strides = if odd { (1, m) } else { (k, 1) };
                let rhs_stride = cols + if odd { 3 } else { 0 };
                let rhs: Vec<f32> = (0..k * rhs_stride).map(|_| next()).collect();
                let bias: Vec<f32> = (0..m).map(|_| next()).collect();
                // Every third case streams its output: rows of whole lines from a 64-byte
                // boundary (the non-temporal stores), the row tails stored as usual.
                let stream = (m + ci) % 3 == 0;
                let stride = if stream {
                    cols.next_multiple_of(16) + 16
                } else {
                    cols + 5
                };
                let mut buf = vec![f32::NAN; m * stride + 16];
                let skip = buf.as_ptr().align_offset(64).min(16);
                let out = &mut buf[skip..skip + m * stride];
                let g = EpilogueGemm {
                    w: &w,
                    w_strides,
                    m,
                    k,
                    bias: (m % 2 == 0).then_some(&bias[..]),
                    act,
                    stream,
                };
                // SAFETY: AVX-512F checked; out holds m rows of `stride ≥ cols` values.
                unsafe { g.run(&rhs, rhs_stride, cols, out.as_mut_ptr(), stride) };
                for o in 0..m {
                    for j in 0..stride {
                        let got = out[o * stride + j];
                        if j >= cols {
                            assert!(got.is_nan(), "m {m} cols {cols}: gap ({o}, {j}) written");
                            continue;
                        }
                        let dot: f64 = (0..k)
                            .map(|kk| {
                                let wv = w[o * w_strides.0 + kk * w_strides.1];
                                wv as f64 * rhs[kk * rhs_stride + j] as f64
                            })
                            .sum();
                        let b = g.bias.map_or(0.0, |b| b[o] as f64);
                        let want = act.apply((dot + b) as f32) as f64;
                        assert!(
                            (got as f64 - want).abs() <= 1e-5 + 1e-5 * want.abs(),
                            "m {m} k {k} cols {cols} {act:?}: ({o}, {j}) {got} vs {want}"
                        );
                    }
                }
            }
        }
    }
}
