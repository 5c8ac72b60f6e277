//! The token ops of the transformer models (SegFormer MiT, CMX; seed 001 §4.1.5): a linear
//! layer per token, LayerNorm over a token's channels, exact-erf GELU and multi-head
//! attention. Tokens live in the NCHW tensor as `N×C×H×W`, token `t = y·W + x` holding the
//! `C` values of pixel `(y, x)`; the GPU kernels in `shaders/layer_norm.wgsl`,
//! `shaders/gelu.wgsl` and `shaders/attention.wgsl` implement the same semantics.

use super::attention_heads::Heads;
use super::ops::op_output_shape;
use crate::error::Result;
use crate::nn::graph::{LayerNorm, Op};
use crate::tensor::{Shape, Tensor};
use rayon::prelude::*;

/// Tokens per rayon task of the per-token kernels.
const TOKENS: usize = 1024;
/// Elements per rayon task of GELU.
const CHUNK: usize = 16 * 1024;

/// GELU of one value, `x·(1 + erf(x/√2))/2`, with `erf` in f64 (PyTorch's exact form).
#[inline]
pub fn gelu(x: f32) -> f32 {
    let x = x as f64;
    (0.5 * x * (1.0 + libm::erf(x * std::f64::consts::FRAC_1_SQRT_2))) as f32
}

/// GELU (exact erf form) on every element.
pub fn gelu_tensor(x: &Tensor) -> Tensor {
    let mut out = Tensor::zeros(x.shape());
    gelu_into(x.data(), out.data_mut());
    out
}

/// LayerNorm over the channels of every token of `x` (`N×C×H×W`).
pub fn layer_norm(x: &Tensor, ln: &LayerNorm) -> Result<Tensor> {
    output_of(&Op::LayerNorm(ln.clone()), &[x.shape()], |out| {
        layer_norm_into(x.data(), x.shape(), ln, out)
    })
}

/// Multi-head attention of queries `q` (`N×C×H×W`) over keys and values `kv` (`N×2C×h×w`)
/// with `heads` heads (see [`Op::Attention`]).
pub fn attention(q: &Tensor, kv: &Tensor, heads: usize) -> Result<Tensor> {
    output_of(&Op::Attention { heads }, &[q.shape(), kv.shape()], |out| {
        attention_into(q.data(), q.shape(), kv.data(), kv.shape(), heads, out)
    })
}

/// A new tensor of `op`'s output shape for inputs of shapes `inputs` (an error when the op
/// refuses them), filled by `fill`.
fn output_of(op: &Op, inputs: &[Shape], fill: impl FnOnce(&mut [f32])) -> Result<Tensor> {
    let mut out = Tensor::zeros(op_output_shape(op, inputs)?);
    fill(out.data_mut());
    Ok(out)
}

/// GELU of `x` into `out` (same length).
pub(crate) fn gelu_into(x: &[f32], out: &mut [f32]) {
    out.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK))
        .for_each(|(o, xi)| {
            for (d, &v) in o.iter_mut().zip(xi) {
                *d = gelu(v);
            }
        });
}

/// Per-token mean and `1/√(σ² + ε)` of `x` (shape `xs`), two passes over the channels in
/// f64: `(mean, inv_std)` for every `(n, token)`, token-major within each image.
pub(crate) fn token_stats(x: &[f32], xs: Shape, eps: f32) -> Vec<(f32, f32)> {
    let [n, c, h, w] = xs;
    let plane = h * w;
    let mut stats = vec![(0.0f32, 0.0f32); n * plane];
    stats
        .par_chunks_mut(plane)
        .enumerate()
        .flat_map(|(b, st)| {
            st.par_chunks_mut(TOKENS)
                .enumerate()
                .map(move |(k, s)| (b, k, s))
        })
        .for_each(|(b, k, st)| {
            let t0 = k * TOKENS;
            let img = &x[b * c * plane..(b + 1) * c * plane];
            let len = st.len();
            let mut sum = vec![0.0f64; len];
            for ch in 0..c {
                let row = &img[ch * plane + t0..ch * plane + t0 + len];
                for (s, &v) in sum.iter_mut().zip(row) {
                    *s += v as f64;
                }
            }
            let mean: Vec<f64> = sum.iter().map(|s| s / c as f64).collect();
            let mut var = vec![0.0f64; len];
            for ch in 0..c {
                let row = &img[ch * plane + t0..ch * plane + t0 + len];
                for ((s, &v), &m) in var.iter_mut().zip(row).zip(&mean) {
                    let d = v as f64 - m;
                    *s += d * d;
                }
            }
            for ((s, &m), &v) in st.iter_mut().zip(&mean).zip(&var) {
                *s = (m as f32, (1.0 / (v / c as f64 + eps as f64).sqrt()) as f32);
            }
        });
    stats
}

/// LayerNorm of `x` (shape `xs`) into `out`.
pub(crate) fn layer_norm_into(x: &[f32], xs: Shape, ln: &LayerNorm, out: &mut [f32]) {
    let [_, c, h, w] = xs;
    let plane = h * w;
    let stats = token_stats(x, xs, ln.eps);
    out.par_chunks_mut(plane)
        .zip(x.par_chunks(plane))
        .enumerate()
        .for_each(|(i, (o, xi))| {
            let (b, ch) = (i / c, i % c);
            let (g, be) = (ln.gamma[ch], ln.beta[ch]);
            let st = &stats[b * plane..(b + 1) * plane];
            for ((d, &v), &(m, inv)) in o.iter_mut().zip(xi).zip(st) {
                *d = (v - m) * inv * g + be;
            }
        });
}

/// Softmax weights of one query `qi` (`d` values) over the keys `k` (`[s, d]`), scaled by
/// `scale`, into `p` (`s` values); max-subtracted in f32, normalised.
#[inline]
pub(crate) fn attention_row(qi: &[f32], k: &[f32], scale: f32, p: &mut [f32]) {
    let d = qi.len();
    let mut m = f32::NEG_INFINITY;
    for (j, pj) in p.iter_mut().enumerate() {
        let kj = &k[j * d..(j + 1) * d];
        let s: f32 = qi.iter().zip(kj).map(|(a, b)| a * b).sum::<f32>() * scale;
        *pj = s;
        m = m.max(s);
    }
    let mut sum = 0.0f32;
    for pj in p.iter_mut() {
        *pj = (*pj - m).exp();
        sum += *pj;
    }
    let inv = 1.0 / sum;
    for pj in p.iter_mut() {
        *pj *= inv;
    }
}

/// Attention of `q` (shape `qs`) over `kv` (shape `kvs`) with `heads` heads into `out`
/// (shape `qs`): per (image, head), the head's queries, keys and values are gathered
/// token-major, then each query row is scored, soft-maxed and mixed independently.
pub(crate) fn attention_into(
    q: &[f32],
    qs: Shape,
    kv: &[f32],
    kvs: Shape,
    heads: usize,
    out: &mut [f32],
) {
    let hs = Heads::new(qs, kvs, heads);
    let (d, s) = (hs.d, hs.s);
    // Per (image, head): the output rows, token-major `[l, d]`.
    let rows: Vec<Vec<f32>> = hs.map(|b, hd| {
        let qh = hs.queries(q, b, hd);
        let kh = hs.keys(kv, b, hd);
        let vh = hs.values(kv, b, hd);
        let mut o = vec![0.0f32; hs.l * d];
        o.par_chunks_mut(TOKENS * d)
            .enumerate()
            .for_each(|(chunk, oc)| {
                let mut p = vec![0.0f32; s];
                for (r, orow) in oc.chunks_mut(d).enumerate() {
                    let i = chunk * TOKENS + r;
                    attention_row(&qh[i * d..(i + 1) * d], &kh, hs.scale, &mut p);
                    for (j, &pj) in p.iter().enumerate() {
                        for (a, &v) in orow.iter_mut().zip(&vh[j * d..(j + 1) * d]) {
                            *a += pj * v;
                        }
                    }
                }
            });
        o
    });
    let blocks: Vec<&[f32]> = rows.iter().map(Vec::as_slice).collect();
    hs.scatter_queries(&blocks, out);
}

/// Channels `start..start + len` of `x`.
pub fn slice(x: &Tensor, start: usize, len: usize) -> Result<Tensor> {
    output_of(&Op::Slice { start, len }, &[x.shape()], |out| {
        slice_into(x.data(), x.shape(), start, out)
    })
}

/// CMX's channel-context attention of `q` (`N×C×H×W`) with the context of `kv`
/// (`N×2C×h×w`), `heads` heads (see [`Op::ChannelAttention`]).
pub fn channel_attention(q: &Tensor, kv: &Tensor, heads: usize) -> Result<Tensor> {
    output_of(
        &Op::ChannelAttention { heads },
        &[q.shape(), kv.shape()],
        |out| channel_attention_into(q.data(), q.shape(), kv.data(), kv.shape(), heads, out),
    )
}

/// Channel slice of `x` (shape `xs`) from channel `start` into `out` (its length fixes the
/// channel count).
pub(crate) fn slice_into(x: &[f32], xs: Shape, start: usize, out: &mut [f32]) {
    let [n, c, h, w] = xs;
    let plane = h * w;
    let len = out.len() / (n * plane);
    out.par_chunks_mut(plane).enumerate().for_each(|(i, o)| {
        let (b, ch) = (i / len, i % len);
        let src = (b * c + start + ch) * plane;
        o.copy_from_slice(&x[src..src + plane]);
    });
}

/// The `d×d` context of one head: `softmax_a(scale·Σ_t k_{t,a}·v_{t,b})`, row-major `[a][b]`,
/// from token-major keys and values (`[s, d]`); sums in f64.
pub(crate) fn channel_context(k: &[f32], v: &[f32], d: usize, scale: f32) -> Vec<f32> {
    let s = k.len() / d;
    let mut z = vec![0.0f64; d * d];
    for t in 0..s {
        let (kt, vt) = (&k[t * d..(t + 1) * d], &v[t * d..(t + 1) * d]);
        for (a, &ka) in kt.iter().enumerate() {
            for (zab, &vb) in z[a * d..(a + 1) * d].iter_mut().zip(vt) {
                *zab += ka as f64 * vb as f64;
            }
        }
    }
    let mut ctx = vec![0.0f32; d * d];
    for b in 0..d {
        let m = (0..d)
            .map(|a| z[a * d + b] * scale as f64)
            .fold(f64::NEG_INFINITY, f64::max);
        let sum: f64 = (0..d)
            .map(|a| (z[a * d + b] * scale as f64 - m).exp())
            .sum();
        for a in 0..d {
            ctx[a * d + b] = ((z[a * d + b] * scale as f64 - m).exp() / sum) as f32;
        }
    }
    ctx
}

/// Channel-context attention of `q` (shape `qs`) with `kv` (shape `kvs`) into `out`.
pub(crate) fn channel_attention_into(
    q: &[f32],
    qs: Shape,
    kv: &[f32],
    kvs: Shape,
    heads: usize,
    out: &mut [f32],
) {
    let hs = Heads::new(qs, kvs, heads);
    let (c, d, l) = (hs.c, hs.d, hs.l);
    let ctx: Vec<Vec<f32>> =
        hs.map(|b, hd| channel_context(&hs.keys(kv, b, hd), &hs.values(kv, b, hd), d, hs.scale));
    out.par_chunks_mut(l).enumerate().for_each(|(i, o)| {
        let (b, hd, e) = hs.plane(i);
        let cx = &ctx[b * heads + hd];
        o.fill(0.0);
        for a in 0..d {
            let wgt = cx[a * d + e];
            let qa = &q[(b * c + hd * d + a) * l..][..l];
            for (dst, &qv) in o.iter_mut().zip(qa) {
                *dst += wgt * qv;
            }
        }
    });
}
