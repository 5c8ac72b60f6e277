//! A conv's matrix product with its epilogue fused, for AVX2 + FMA CPUs (those without
//! AVX-512, where [`super::epilogue_gemm`] does not run):
//! `out[o][j] = act(Σ_k w[o][k] · rhs[k][j] + bias[o])`, written straight into the output
//! planes, from a right operand the caller has laid out in 16-column panels.
//!
//! The `gemm` crate packs its operands itself and writes a staging tile that a second pass
//! copies out with bias and activation. A separable unit computes its band's depthwise rows
//! anyway, so it writes them in the panel layout ([`pack_row`]); the weights are packed once
//! per conv run ([`PackedWeights`]) in blocks of up to [`MR`] outputs. Each register block keeps
//! 6 outputs × 16 columns of sums in twelve registers over the whole inner dimension, reading
//! its panel and its weights as two sequential streams, and stores the finished values once.

use super::isa::{self, Isa};
use crate::nn::graph::Activation;

/// Columns per panel (two 8-lane vectors).
pub(crate) const PANEL: usize = 16;
/// Outputs per register block.
pub(crate) const MR: usize = 6;

/// Whether this CPU runs [`PanelGemm::run`] (AVX2 and FMA, not capped off: [`isa::level`]).
pub(crate) fn available() -> bool {
    isa::level() >= Isa::Avx2
}

/// Floats of the panels of a `[k × cols]` right operand (the last panel zero-padded).
pub(crate) fn panel_floats(k: usize, cols: usize) -> usize {
    k * cols.div_ceil(PANEL) * PANEL
}

/// Writes `row` (row `kk` of a `[k × row.len()]` right operand) into its place in `panels`
/// ([`panel_floats`] long): panel `p` holds columns `16p .. 16p + 16` of every row, row after
/// row; the columns past the row's end are zeroed.
pub(crate) fn pack_row(row: &[f32], kk: usize, k: usize, panels: &mut [f32]) {
    let mut chunks = row.chunks_exact(PANEL);
    let mut p = 0;
    for chunk in &mut chunks {
        let at = (p * k + kk) * PANEL;
        panels[at..at + PANEL].copy_from_slice(chunk);
        p += 1;
    }
    let rest = chunks.remainder();
    if !rest.is_empty() {
        let at = (p * k + kk) * PANEL;
        panels[at..at + rest.len()].copy_from_slice(rest);
        panels[at + rest.len()..at + PANEL].fill(0.0);
    }
}

/// A `[m × k]` weight matrix in register blocks of outputs (`blocks`): the block of outputs
/// `o .. o + r` holds, from `o·k` on, inner index after inner index, their `r` weights.
#[derive(Clone, Debug)]
pub(crate) struct PackedWeights {
    data: Vec<f32>,
    m: usize,
    k: usize,
}

impl PackedWeights {
    /// Packs the row-major `[m × k]` matrix `w`.
    pub(crate) fn new(w: &[f32], m: usize, k: usize) -> Self {
        debug_assert!(w.len() >= m * k);
        let mut data = vec![0.0; m * k];
        for (o0, r) in blocks(m) {
            let block = &mut data[o0 * k..(o0 + r) * k];
            for (o, row) in w[o0 * k..(o0 + r) * k].chunks_exact(k).enumerate() {
                for (kk, &v) in row.iter().enumerate() {
                    block[kk * r + o] = v;
                }
            }
        }
        Self { data, m, k }
    }
}

/// The register blocks of `m` outputs, as (first output, outputs): [`MR`] each, but for a
/// remainder of one or two, which the last full block shares instead (6 + 2 = 4 + 4): a block
/// of one or two outputs has too few independent sums to keep both FMA pipes busy. (Single
/// thread, 32 outputs, four paired rounds of `bench ops` pointwise 32→32 320×256: 4.5–5.7 →
/// 4.0–4.6 ms.)
fn blocks(m: usize) -> impl Iterator<Item = (usize, usize)> {
    let full = m / MR;
    let rest = m % MR;
    let (plain, tail) = if full > 0 && rest > 0 && rest <= 2 {
        let pair = MR + rest;
        (full - 1, [pair / 2, pair - pair / 2])
    } else {
        (full, [rest, 0])
    };
    let sizes = std::iter::repeat_n(MR, plain).chain(tail.into_iter().filter(|&r| r > 0));
    sizes.scan(0, |o, r| {
        let at = *o;
        *o += r;
        Some((at, r))
    })
}

/// The left operand and epilogue of a product: packed weights, an optional bias per output and
/// the activation.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PanelGemm<'a> {
    /// The `[m × k]` weights.
    pub w: &'a PackedWeights,
    /// Per-output bias (`m` values), if any.
    pub bias: Option<&'a [f32]>,
    /// Activation after the bias.
    pub act: Activation,
}

impl PanelGemm<'_> {
    /// Writes `act(w · rhs + bias)` for the `[k × cols]` right operand laid out in `panels`
    /// ([`pack_row`]): output `o`'s `cols` values go to `out + o·out_stride`.
    ///
    /// # Safety
    /// [`available`] must be true; `panels` must hold [`panel_floats`]`(k, cols)` values;
    /// every output row `out + o·out_stride .. + cols` (`o < m`) must be valid for writes,
    /// not overlap `panels` or another row, and be accessed by nobody else meanwhile.
    #[cfg(target_arch = "x86_64")]
    pub unsafe fn run(&self, panels: &[f32], cols: usize, out: *mut f32, out_stride: usize) {
        debug_assert!(panels.len() >= panel_floats(self.w.k, cols));
        debug_assert!(self.bias.is_none_or(|b| b.len() >= self.w.m));
        // SAFETY: forwarded from the caller's contract.
        unsafe { self.run_avx2(panels, cols, out, out_stride) }
    }

    /// Unreachable without AVX2 ([`available`] is false).
    ///
    /// # Safety
    /// Never callable: [`available`] is false on this architecture.
    #[cfg(not(target_arch = "x86_64"))]
    pub unsafe fn run(&self, _panels: &[f32], _cols: usize, _out: *mut f32, _out_stride: usize) {
        unreachable!("PanelGemm::run without AVX2")
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn run_avx2(&self, panels: &[f32], cols: usize, out: *mut f32, out_stride: usize) {
        let (m, k) = (self.w.m, self.w.k);
        let panel_count = cols.div_ceil(PANEL);
        for (o, r) in blocks(m) {
            let weights = &self.w.data[o * k..(o + r) * k];
            for p in 0..panel_count {
                let at = Block {
                    panel: &panels[p * k * PANEL..(p + 1) * k * PANEL],
                    weights,
                    j: p * PANEL,
                    cols,
                    out,
                    out_stride,
                };
                // SAFETY: rows o..o+R exist; the stores are masked to `cols`.
                unsafe {
                    match r {
                        MR => self.block::<MR>(o, &at),
                        1 => self.block::<1>(o, &at),
                        2 => self.block::<2>(o, &at),
                        3 => self.block::<3>(o, &at),
                        4 => self.block::<4>(o, &at),
                        _ => self.block::<5>(o, &at),
                    }
                }
            }
        }
    }

    /// Outputs `o0 .. o0 + R`, the columns of one panel: the sums over the whole inner
    /// dimension, then bias and activation, stored once.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn block<const R: usize>(&self, o0: usize, at: &Block<'_>) {
        use std::arch::x86_64::*;
        let left = at.cols - at.j;
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        let mut src = at.panel.as_ptr();
        let mut wp = at.weights.as_ptr();
        for _ in 0..self.w.k {
            // SAFETY: the panel holds k rows of 16 values and the block k × R weights; src and
            // wp step through them row by row.
            let (b0, b1) = unsafe { (_mm256_loadu_ps(src), _mm256_loadu_ps(src.add(8))) };
            for (r, a) in acc.iter_mut().enumerate() {
                // SAFETY: see above (r < R ≤ MR).
                let wv = unsafe { _mm256_broadcast_ss(&*wp.add(r)) };
                a[0] = _mm256_fmadd_ps(wv, b0, a[0]);
                a[1] = _mm256_fmadd_ps(wv, b1, a[1]);
            }
            src = src.wrapping_add(PANEL);
            wp = wp.wrapping_add(R);
        }
        let finish = |v: __m256, b: __m256| activate(_mm256_add_ps(v, b), self.act);
        let bias = |o: usize| _mm256_set1_ps(self.bias.map_or(0.0, |bv| bv[o]));
        if left >= PANEL {
            for (r, a) in acc.iter().enumerate() {
                let b = bias(o0 + r);
                let (y0, y1) = (finish(a[0], b), finish(a[1], b));
                let d = at.out.wrapping_add((o0 + r) * at.out_stride + at.j);
                // SAFETY: the 16 columns j..j + 16 lie inside output row o0 + r.
                unsafe {
                    _mm256_storeu_ps(d, y0);
                    _mm256_storeu_ps(d.add(8), y1);
                }
            }
        } else {
            let lanes = |n: usize| {
                let idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
                _mm256_cmpgt_epi32(_mm256_set1_epi32(n.min(8) as i32), idx)
            };
            let masks = [lanes(left), lanes(left.saturating_sub(8))];
            for (r, a) in acc.iter().enumerate() {
                let b = bias(o0 + r);
                let d = at.out.wrapping_add((o0 + r) * at.out_stride + at.j);
                // SAFETY: the masks keep the stores inside output row o0 + r's columns
                // j..cols.
                unsafe {
                    _mm256_maskstore_ps(d, masks[0], finish(a[0], b));
                    _mm256_maskstore_ps(d.add(8), masks[1], finish(a[1], b));
                }
            }
        }
        if matches!(self.act, Activation::Sigmoid | Activation::Tanh) {
            for r in 0..R {
                let d = at.out.wrapping_add((o0 + r) * at.out_stride + at.j);
                // SAFETY: the min(left, 16) values just stored, inside row o0 + r.
                let vals = unsafe { std::slice::from_raw_parts_mut(d, left.min(PANEL)) };
                vals.iter_mut().for_each(|x| *x = self.act.apply(*x));
            }
        }
    }
}

/// `act` of 8 lanes; sigmoid and tanh pass through (the callers apply them to the stored
/// values).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(crate) fn activate(t: std::arch::x86_64::__m256, act: Activation) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let zero = _mm256_setzero_ps();
    match act {
        Activation::None | Activation::Sigmoid | Activation::Tanh => t,
        Activation::Relu => _mm256_max_ps(t, zero),
        Activation::LeakyRelu(alpha) => {
            let neg = _mm256_cmp_ps::<_CMP_LT_OQ>(t, zero);
            _mm256_blendv_ps(t, _mm256_mul_ps(t, _mm256_set1_ps(alpha)), neg)
        }
    }
}

/// Where one register block works: its panel, its block of packed weights, its first column
/// and the output rows.
#[cfg(target_arch = "x86_64")]
struct Block<'a> {
    panel: &'a [f32],
    weights: &'a [f32],
    j: usize,
    cols: usize,
    out: *mut f32,
    out_stride: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    /// Every output in exactly one block, in order; no block of one or two outputs once there
    /// are six or more.
    #[test]
    fn register_blocks_cover_every_output_once_without_tiny_tails() {
        for m in 1..40 {
            let blocks: Vec<_> = blocks(m).collect();
            let mut next = 0;
            for &(o, r) in &blocks {
                assert_eq!(o, next, "m {m}: {blocks:?}");
                assert!((1..=MR).contains(&r), "m {m}: {blocks:?}");
                assert!(m < MR || r > 2, "m {m}: {blocks:?}");
                next += r;
            }
            assert_eq!(next, m, "m {m}: {blocks:?}");
        }
        assert_eq!(blocks(32).collect::<Vec<_>>().last(), Some(&(28, 4)));
    }

    /// Against the plain triple loop, on odd sizes (partial panels and output blocks), every
    /// activation, outputs poisoned beforehand and rows wider than the columns written.
    #[test]
    fn panel_products_equal_the_plain_sums() {
        if !available() {
            return;
        }
        let acts = [
            Activation::None,
            Activation::Relu,
            Activation::LeakyRelu(0.2),
            Activation::Sigmoid,
            Activation::Tanh,
        ];
        let sizes = [
            (1, 1, 1),
            (7, 5, 17),
            (13, 32, 300),
            (6, 3, 16),
            (32, 64, 45),
            (5, 9, 64),
        ];
        for (i, &(m, k, cols)) in sizes.iter().enumerate() {
            let act = acts[i % acts.len()];
            let w = Tensor::random([m, k, 1, 1], 10 + i as u64, -1.0, 1.0);
            let rhs = Tensor::random([k, cols, 1, 1], 20 + i as u64, -1.0, 1.0);
            let bias: Vec<f32> = (0..m).map(|o| o as f32 * 0.1 - 0.3).collect();
            let mut panels = vec![f32::NAN; panel_floats(k, cols)];
            for (kk, row) in rhs.data().chunks_exact(cols).enumerate() {
                pack_row(row, kk, k, &mut panels);
            }
            let packed = PackedWeights::new(w.data(), m, k);
            let stride = cols + 3;
            let mut out = vec![f32::NAN; m * stride];
            let product = PanelGemm {
                w: &packed,
                bias: Some(&bias),
                act,
            };
            // SAFETY: AVX2 is available; m rows of `stride` floats hold `cols` each.
            unsafe { product.run(&panels, cols, out.as_mut_ptr(), stride) };
            for o in 0..m {
                for j in 0..cols {
                    let sum: f64 = (0..k)
                        .map(|kk| w.data()[o * k + kk] as f64 * rhs.data()[kk * cols + j] as f64)
                        .sum();
                    let want = act.apply((sum + bias[o] as f64) as f32);
                    let got = out[o * stride + j];
                    assert!(
                        (got - want).abs() <= 1e-5 + 1e-5 * want.abs(),
                        "m {m} k {k} cols {cols} {act:?}: out[{o}][{j}] = {got}, want {want}"
                    );
                }
                assert!(out[o * stride + cols..(o + 1) * stride]
                    .iter()
                    .all(|v| v.is_nan()));
            }
        }
    }
}
