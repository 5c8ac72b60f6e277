//! Reverse-mode gradients of the transformer token ops (seed 001 §4.1.5): LayerNorm over a
//! token's channels, exact-erf GELU, multi-head attention, channel slices and CMX's
//! channel-context attention. Their forwards are the CPU
//! backend's (`crate::backend::cpu::transformer`); the linear layer's backward is the 1×1
//! conv's.

use crate::backend::cpu::attention_heads::Heads;
use crate::backend::cpu::transformer::{attention_row, channel_context, token_stats};
use crate::nn::graph::LayerNorm;
use crate::tensor::Tensor;
use rayon::prelude::*;

/// Gradient of LayerNorm: with `x̂ = (x − μ)·r` and `g = ∂L/∂y · γ`,
/// `∂L/∂x = r·(g − mean(g) − x̂·mean(g·x̂))` over each token's channels; `∂L/∂γ += Σ ∂L/∂y·x̂`,
/// `∂L/∂β += Σ ∂L/∂y` when `dparams` is given.
pub(crate) fn layer_norm_backward(
    ln: &LayerNorm,
    x: &Tensor,
    dy: &Tensor,
    dparams: Option<(&mut [f32], &mut [f32])>,
) -> Tensor {
    let xs = x.shape();
    let [n, c, h, w] = xs;
    let plane = h * w;
    let stats = token_stats(x.data(), xs, ln.eps);
    let (xd, gd) = (x.data(), dy.data());
    let at = |b: usize, ch: usize, t: usize| (b * c + ch) * plane + t;
    // x̂ and g of channel `ch` of token `t` of image `b`.
    let xhat = |b: usize, ch: usize, t: usize| {
        let (m, r) = stats[b * plane + t];
        (xd[at(b, ch, t)] - m) * r
    };
    let g = |b: usize, ch: usize, t: usize| gd[at(b, ch, t)] * ln.gamma[ch];
    let mut dx = vec![0.0f32; x.len()];
    // Per image: the token sums of g and g·x̂, then dx.
    dx.par_chunks_mut(c * plane)
        .enumerate()
        .for_each(|(b, dxb)| {
            let mut sg = vec![0.0f64; plane];
            let mut sgx = vec![0.0f64; plane];
            for ch in 0..c {
                for t in 0..plane {
                    let g = g(b, ch, t);
                    sg[t] += g as f64;
                    sgx[t] += (g * xhat(b, ch, t)) as f64;
                }
            }
            for ch in 0..c {
                for t in 0..plane {
                    let r = stats[b * plane + t].1;
                    let mg = (sg[t] / c as f64) as f32;
                    let mgx = (sgx[t] / c as f64) as f32;
                    dxb[ch * plane + t] = r * (g(b, ch, t) - mg - xhat(b, ch, t) * mgx);
                }
            }
        });
    if let Some((dg, db)) = dparams {
        let sums: Vec<(f64, f64)> = (0..c)
            .into_par_iter()
            .map(|ch| {
                let (mut sg, mut sb) = (0.0f64, 0.0f64);
                for b in 0..n {
                    for t in 0..plane {
                        sg += (gd[at(b, ch, t)] * xhat(b, ch, t)) as f64;
                        sb += gd[at(b, ch, t)] as f64;
                    }
                }
                (sg, sb)
            })
            .collect();
        for (ch, (sg, sb)) in sums.into_iter().enumerate() {
            dg[ch] += sg as f32;
            db[ch] += sb as f32;
        }
    }
    Tensor::new(xs, dx).expect("same shape")
}

/// Gradient of exact GELU: `∂y/∂x = Φ(x) + x·φ(x)`.
pub(crate) fn gelu_backward(x: &Tensor, dy: &Tensor) -> Tensor {
    let data = x
        .data()
        .par_iter()
        .zip(dy.data().par_iter())
        .map(|(&v, &g)| {
            let v = v as f64;
            let cdf = 0.5 * (1.0 + libm::erf(v * std::f64::consts::FRAC_1_SQRT_2));
            let pdf = (-0.5 * v * v).exp() / (2.0 * std::f64::consts::PI).sqrt();
            (g as f64 * (cdf + v * pdf)) as f32
        })
        .collect();
    Tensor::new(x.shape(), data).expect("same shape")
}

/// Gradients of attention with respect to its queries `q` (`N×C×H×W`) and packed keys and
/// values `kv` (`N×2C×h×w`). The softmax rows are recomputed per query (nothing of the
/// forward is kept): with `p = softmax(q_i·Kᵀ·s)`, `∂L/∂v_j += p_j·∂L/∂o_i`,
/// `∂p_j = ∂L/∂o_i·v_j`, `∂z_j = p_j·(∂p_j − Σ_k p_k·∂p_k)`, `∂L/∂q_i = s·Σ_j ∂z_j·k_j`,
/// `∂L/∂k_j += s·∂z_j·q_i`.
pub(crate) fn attention_backward(
    q: &Tensor,
    kv: &Tensor,
    heads: usize,
    dout: &Tensor,
) -> (Tensor, Tensor) {
    per_head_backward(q, kv, heads, dout, |hs, h| {
        let (l, s, d, scale) = (hs.l, hs.s, hs.d, hs.scale);
        let mut dq = vec![0.0f32; l * d];
        let mut dk = vec![0.0f32; s * d];
        let mut dv = vec![0.0f32; s * d];
        let mut p = vec![0.0f32; s];
        let mut dz = vec![0.0f32; s];
        for i in 0..l {
            let qi = &h.q[i * d..(i + 1) * d];
            let doi = &h.dout[i * d..(i + 1) * d];
            attention_row(qi, &h.k, scale, &mut p);
            let mut dot = 0.0f32;
            for j in 0..s {
                let vj = &h.v[j * d..(j + 1) * d];
                let dp: f32 = doi.iter().zip(vj).map(|(a, b)| a * b).sum();
                dz[j] = dp;
                dot += p[j] * dp;
                for (a, &g) in dv[j * d..(j + 1) * d].iter_mut().zip(doi) {
                    *a += p[j] * g;
                }
            }
            let dqi = &mut dq[i * d..(i + 1) * d];
            for j in 0..s {
                let z = p[j] * (dz[j] - dot) * scale;
                let kj = &h.k[j * d..(j + 1) * d];
                for (a, &k) in dqi.iter_mut().zip(kj) {
                    *a += z * k;
                }
                for (a, &qv) in dk[j * d..(j + 1) * d].iter_mut().zip(qi) {
                    *a += z * qv;
                }
            }
        }
        (dq, dk, dv)
    })
}

/// Gradient of a channel slice: `∂L/∂y` placed at channels `start..start + len` of a zero
/// tensor of the input's shape `xs`.
pub(crate) fn slice_backward(dy: &Tensor, xs: crate::tensor::Shape, start: usize) -> Tensor {
    let [n, c, h, w] = xs;
    let plane = h * w;
    let len = dy.c();
    let mut dx = vec![0.0f32; n * c * plane];
    for b in 0..n {
        let src = &dy.data()[b * len * plane..(b + 1) * len * plane];
        dx[(b * c + start) * plane..(b * c + start + len) * plane].copy_from_slice(src);
    }
    Tensor::new(xs, dx).expect("input shape")
}

/// Gradients of CMX's channel-context attention with respect to `q` and `kv`. Per head, with
/// `z = s·Kᵀ·V`, `P = softmax` over each column of `z` and `O = Q·P`: `∂Q = ∂O·Pᵀ`,
/// `∂P = Qᵀ·∂O`, `∂z_{a,b} = P_{a,b}·(∂P_{a,b} − Σ_a' P_{a',b}·∂P_{a',b})`,
/// `∂K = s·V·∂zᵀ`, `∂V = s·K·∂z`.
pub(crate) fn channel_attention_backward(
    q: &Tensor,
    kv: &Tensor,
    heads: usize,
    dout: &Tensor,
) -> (Tensor, Tensor) {
    per_head_backward(q, kv, heads, dout, |hs, h| {
        let (l, s, d, scale) = (hs.l, hs.s, hs.d, hs.scale);
        let p = channel_context(&h.k, &h.v, d, scale);
        // ∂Q = ∂O·Pᵀ, ∂P = Qᵀ·∂O.
        let mut dq = vec![0.0f32; l * d];
        let mut dp = vec![0.0f64; d * d];
        for t in 0..l {
            let (qt, dot) = (&h.q[t * d..(t + 1) * d], &h.dout[t * d..(t + 1) * d]);
            for a in 0..d {
                let row = &p[a * d..(a + 1) * d];
                dq[t * d + a] = row.iter().zip(dot).map(|(x, y)| x * y).sum();
                for (g, &o) in dp[a * d..(a + 1) * d].iter_mut().zip(dot) {
                    *g += qt[a] as f64 * o as f64;
                }
            }
        }
        let mut dz = vec![0.0f32; d * d];
        for col in 0..d {
            let inner: f64 = (0..d)
                .map(|a| p[a * d + col] as f64 * dp[a * d + col])
                .sum();
            for a in 0..d {
                dz[a * d + col] =
                    (p[a * d + col] as f64 * (dp[a * d + col] - inner)) as f32 * scale;
            }
        }
        let mut dk = vec![0.0f32; s * d];
        let mut dv = vec![0.0f32; s * d];
        for t in 0..s {
            let (kt, vt) = (&h.k[t * d..(t + 1) * d], &h.v[t * d..(t + 1) * d]);
            for a in 0..d {
                let zr = &dz[a * d..(a + 1) * d];
                dk[t * d + a] = zr.iter().zip(vt).map(|(x, y)| x * y).sum();
                for (g, &z) in dv[t * d..(t + 1) * d].iter_mut().zip(zr) {
                    *g += kt[a] * z;
                }
            }
        }
        (dq, dk, dv)
    })
}

/// One head's inputs of an attention backward, gathered token-major: queries and output
/// gradient `[l, d]`, keys and values `[s, d]`.
struct HeadInputs {
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    dout: Vec<f32>,
}

/// One head's token-major gradients `(dq [l, d], dk [s, d], dv [s, d])`.
type HeadGrads = (Vec<f32>, Vec<f32>, Vec<f32>);

/// The shared frame of both attention backwards: per (image, head) in parallel, gathers the
/// head's [`HeadInputs`], lets `grad` compute its token-major `(dq [l, d], dk [s, d],
/// dv [s, d])`, and scatters them into `(∂L/∂q, ∂L/∂kv)` of the query and packed key/value
/// shapes.
fn per_head_backward(
    q: &Tensor,
    kv: &Tensor,
    heads: usize,
    dout: &Tensor,
    grad: impl Fn(&Heads, HeadInputs) -> HeadGrads + Sync + Send,
) -> (Tensor, Tensor) {
    let hs = Heads::new(q.shape(), kv.shape(), heads);
    let parts = hs.map(|b, hd| {
        let inputs = HeadInputs {
            q: hs.queries(q.data(), b, hd),
            k: hs.keys(kv.data(), b, hd),
            v: hs.values(kv.data(), b, hd),
            dout: hs.queries(dout.data(), b, hd),
        };
        grad(&hs, inputs)
    });
    let mut dq = Tensor::zeros(q.shape());
    let mut dkv = Tensor::zeros(kv.shape());
    let blocks = |pick: fn(&HeadGrads) -> &Vec<f32>| -> Vec<&[f32]> {
        parts.iter().map(|p| pick(p).as_slice()).collect()
    };
    hs.scatter_queries(&blocks(|p| &p.0), dq.data_mut());
    hs.scatter_keys_values(&blocks(|p| &p.1), &blocks(|p| &p.2), dkv.data_mut());
    (dq, dkv)
}
