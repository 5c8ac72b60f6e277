//! Reverse-mode gradients of the non-convolution ops (BatchNorm, activations, max-pool,
//! nearest/bilinear resize, channel softmax, dropout) and the forward passes that only
//! training has: BatchNorm with batch statistics, dropout masks. Every other forward is the CPU
//! backend's (`crate::backend::cpu::ops`, and its `pool::max_pool2d` with the argmax).

use super::zeroed::{zeroed, zeroed_vec};
use crate::backend::cpu::ops;
use crate::nn::graph::{Activation, BatchNorm, ResizeMode};
use crate::tensor::Tensor;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// Elements per rayon task for element-wise work.
const CHUNK: usize = 16 * 1024;

/// The backend's point-wise activation (`ops::activation`) into an output zeroed in parallel.
pub(crate) fn activation(x: &Tensor, a: Activation) -> Tensor {
    let mut y = zeroed(x.shape());
    ops::activation_into(x.data(), a, y.data_mut());
    y
}

/// The backend's `scale·x + shift` (`ops::affine`) into an output zeroed in parallel.
pub(crate) fn affine(x: &Tensor, scale: f32, shift: f32) -> Tensor {
    let mut y = zeroed(x.shape());
    ops::affine_into(x.data(), scale, shift, y.data_mut());
    y
}

/// `scale·x`, chunks in parallel (the gradient of an affine map).
pub(crate) fn scaled(x: &Tensor, scale: f32) -> Tensor {
    affine(x, scale, 0.0)
}

/// `acc += g` element-wise, chunks in parallel.
pub(crate) fn add_assign(acc: &mut Tensor, g: &Tensor) {
    acc.data_mut()
        .par_chunks_mut(CHUNK)
        .zip(g.data().par_chunks(CHUNK))
        .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, b)| *a += b));
}

/// What a training-mode BatchNorm keeps for its backward pass.
#[derive(Clone, Debug)]
pub(crate) struct BnCache {
    /// Normalised input `x̂`.
    pub xhat: Vec<f32>,
    /// Per-channel `1/√(σ²+ε)` that was applied.
    pub inv_std: Vec<f32>,
    /// True when batch statistics were used (training mode).
    pub batch_stats: bool,
}

/// BatchNorm forward. In training mode (`batch_stats`) it normalises with the batch mean and
/// biased variance over `(n, h, w)` and updates the running statistics with `momentum`
/// (`r ← (1−m)·r + m·s`, running variance from the unbiased estimate, as PyTorch); otherwise it
/// uses the running statistics.
pub(crate) fn batch_norm_forward(
    bn: &mut BatchNorm,
    x: &Tensor,
    batch_stats: bool,
) -> (Tensor, BnCache) {
    let [n, c, h, w] = x.shape();
    let hw = h * w;
    let count = (n * hw) as f64;
    // Per channel (in parallel): the batch mean and biased variance, or None in eval mode.
    let stats: Vec<Option<(f64, f64)>> = (0..c)
        .into_par_iter()
        .map(|ch| {
            batch_stats.then(|| {
                let (mut s, mut s2) = (0.0f64, 0.0f64);
                for b in 0..n {
                    let (ps, ps2) = sum_and_squares(x.plane(b, ch));
                    s += ps;
                    s2 += ps2;
                }
                let m = s / count;
                (m, (s2 / count - m * m).max(0.0))
            })
        })
        .collect();
    let mut inv_std = vec![0.0f32; c];
    let mut mean = vec![0.0f32; c];
    for (ch, st) in stats.iter().enumerate() {
        if let Some((m, var)) = *st {
            mean[ch] = m as f32;
            inv_std[ch] = (1.0 / (var + bn.eps as f64).sqrt()) as f32;
            let unbiased = if count > 1.0 {
                var * count / (count - 1.0)
            } else {
                var
            };
            let mo = bn.momentum;
            bn.running_mean[ch] = (1.0 - mo) * bn.running_mean[ch] + mo * m as f32;
            bn.running_var[ch] = (1.0 - mo) * bn.running_var[ch] + mo * unbiased as f32;
        } else {
            mean[ch] = bn.running_mean[ch];
            inv_std[ch] = 1.0 / (bn.running_var[ch] + bn.eps).sqrt();
        }
    }
    let mut y = zeroed(x.shape());
    let mut xhat = zeroed_vec(x.len());
    y.data_mut()
        .par_chunks_mut(hw)
        .zip(xhat.par_chunks_mut(hw))
        .zip(x.data().par_chunks(hw))
        .enumerate()
        .for_each(|(plane, ((ys, xh), xs))| {
            let ch = plane % c;
            let (m, k, g, b) = (mean[ch], inv_std[ch], bn.gamma[ch], bn.beta[ch]);
            for ((xh, yv), &xv) in xh.iter_mut().zip(ys).zip(xs) {
                *xh = (xv - m) * k;
                *yv = g * *xh + b;
            }
        });
    (
        y,
        BnCache {
            xhat,
            inv_std,
            batch_stats,
        },
    )
}

/// `(Σ v, Σ v²)` of `xs` in f64, in eight independent lanes (one running sum would keep the
/// compiler from vectorising the loop).
fn sum_and_squares(xs: &[f32]) -> (f64, f64) {
    let (mut s, mut s2) = ([0.0f64; 8], [0.0f64; 8]);
    let chunks = xs.chunks_exact(8);
    let (mut ts, mut ts2) = (0.0f64, 0.0f64);
    for &v in chunks.remainder() {
        ts += v as f64;
        ts2 += (v as f64) * (v as f64);
    }
    for c in chunks {
        for i in 0..8 {
            let v = c[i] as f64;
            s[i] += v;
            s2[i] += v * v;
        }
    }
    (s.iter().sum::<f64>() + ts, s2.iter().sum::<f64>() + ts2)
}

/// `(Σ g, Σ g·x)` in f64 (each product rounded to f32 first), in eight independent lanes like
/// [`sum_and_squares`].
fn sum_and_dot(g: &[f32], x: &[f32]) -> (f64, f64) {
    let (mut s, mut d) = ([0.0f64; 8], [0.0f64; 8]);
    let (gc, xc) = (g.chunks_exact(8), x.chunks_exact(8));
    let (mut ts, mut td) = (0.0f64, 0.0f64);
    for (&gv, &xv) in gc.remainder().iter().zip(xc.remainder()) {
        ts += gv as f64;
        td += (gv * xv) as f64;
    }
    for (gs, xs) in gc.zip(xc) {
        for i in 0..8 {
            s[i] += gs[i] as f64;
            d[i] += (gs[i] * xs[i]) as f64;
        }
    }
    (s.iter().sum::<f64>() + ts, d.iter().sum::<f64>() + td)
}

/// BatchNorm gradients: returns `dx` and adds `dγ = Σ dy·x̂`, `dβ = Σ dy` into `dparams`.
/// In training mode `dx = γ/σ · (dy − mean(dy) − x̂·mean(dy·x̂))`; in eval mode `dx = γ/σ · dy`.
pub(crate) fn batch_norm_backward(
    bn: &BatchNorm,
    cache: &BnCache,
    dy: &Tensor,
    dparams: Option<(&mut [f32], &mut [f32])>,
) -> Tensor {
    let [n, c, h, w] = dy.shape();
    let hw = h * w;
    let count = (n * hw) as f64;
    let sums: Vec<(f64, f64)> = (0..c)
        .into_par_iter()
        .map(|ch| {
            let (mut sdy, mut sdyx) = (0.0f64, 0.0f64);
            for b in 0..n {
                let off = (b * c + ch) * hw;
                let (ps, pd) = sum_and_dot(&dy.data()[off..][..hw], &cache.xhat[off..][..hw]);
                sdy += ps;
                sdyx += pd;
            }
            (sdy, sdyx)
        })
        .collect();
    if let Some((dg, dbeta)) = dparams {
        for (ch, &(sdy, sdyx)) in sums.iter().enumerate() {
            dg[ch] += sdyx as f32;
            dbeta[ch] += sdy as f32;
        }
    }
    let mut dx = zeroed(dy.shape());
    dx.data_mut()
        .par_chunks_mut(hw)
        .zip(dy.data().par_chunks(hw))
        .zip(cache.xhat.par_chunks(hw))
        .enumerate()
        .for_each(|(plane, ((dxs, dys), xh))| {
            let ch = plane % c;
            let k = bn.gamma[ch] * cache.inv_std[ch];
            let (mdy, mdyx) = ((sums[ch].0 / count) as f32, (sums[ch].1 / count) as f32);
            for ((d, &g), &xv) in dxs.iter_mut().zip(dys).zip(xh) {
                *d = if cache.batch_stats {
                    k * (g - mdy - xv * mdyx)
                } else {
                    k * g
                };
            }
        });
    dx
}

/// `dx = dy · act'(x)` given the forward input `x` and output `y`, computed in place in `dy`
/// (chunks in parallel, one loop per activation so each vectorises).
pub(crate) fn activation_backward(
    act: Activation,
    x: &Tensor,
    y: &Tensor,
    mut dy: Tensor,
) -> Tensor {
    dy.data_mut()
        .par_chunks_mut(CHUNK)
        .zip(x.data().par_chunks(CHUNK))
        .zip(y.data().par_chunks(CHUNK))
        .for_each(|((g, x), y)| match act {
            Activation::None => {}
            Activation::Relu => g
                .iter_mut()
                .zip(x)
                .for_each(|(g, &x)| *g *= (x > 0.0) as u8 as f32),
            Activation::LeakyRelu(a) => g
                .iter_mut()
                .zip(x)
                .for_each(|(g, &x)| *g *= if x >= 0.0 { 1.0 } else { a }),
            Activation::Sigmoid => g.iter_mut().zip(y).for_each(|(g, &y)| *g *= y * (1.0 - y)),
            Activation::Tanh => g.iter_mut().zip(y).for_each(|(g, &y)| *g *= 1.0 - y * y),
        });
    dy
}

/// Max-pool gradient: each output gradient goes to its argmax.
pub(crate) fn max_pool_backward(arg: &[u32], dy: &Tensor, x_shape: [usize; 4]) -> Tensor {
    let [_, _, h, w] = x_shape;
    let [_, _, oh, ow] = dy.shape();
    let mut dx = zeroed(x_shape);
    // Every argmax of an output plane lies in the matching input plane.
    dx.data_mut()
        .par_chunks_mut(h * w)
        .zip(arg.par_chunks(oh * ow))
        .zip(dy.data().par_chunks(oh * ow))
        .enumerate()
        .for_each(|(p, ((dst, args), g))| {
            let base = p * h * w;
            for (&i, &gv) in args.iter().zip(g) {
                dst[i as usize - base] += gv;
            }
        });
    dx
}

/// Source taps of a 1-D resize from `len_in` to `len_out`: per output index, up to two
/// `(input index, weight)` pairs, from the CPU backend's index maths so the gradient is the
/// exact adjoint of the forward resize it runs.
fn resize_taps(mode: ResizeMode, len_in: usize, len_out: usize) -> Vec<[(usize, f32); 2]> {
    (0..len_out)
        .map(|d| match mode {
            ResizeMode::Nearest => [(ops::nearest_source(d, len_in, len_out), 1.0), (0, 0.0)],
            ResizeMode::Bilinear | ResizeMode::BilinearAlignCorners => {
                let (i0, i1, l) = ops::bilinear_taps(mode, d, len_in, len_out);
                [(i0, 1.0 - l), (i1, l)]
            }
        })
        .collect()
}

/// Resize gradient: the adjoint scatter of [`resize_forward`].
pub(crate) fn resize_backward(mode: ResizeMode, dy: &Tensor, x_shape: [usize; 4]) -> Tensor {
    let [n, c, h, w] = x_shape;
    let [_, _, oh, ow] = dy.shape();
    let ty = resize_taps(mode, h, oh);
    let tx = resize_taps(mode, w, ow);
    let mut dx = zeroed(x_shape);
    debug_assert_eq!(dx.len(), n * c * h * w);
    let planes = dx
        .data_mut()
        .par_chunks_mut(h * w)
        .zip(dy.data().par_chunks(oh * ow));
    planes.for_each(|(dst, g)| {
        for (oy, ry) in ty.iter().enumerate() {
            for (ox, rx) in tx.iter().enumerate() {
                let gv = g[oy * ow + ox];
                for &(iy, wy) in ry {
                    for &(ix, wx) in rx {
                        dst[iy * w + ix] += wy * wx * gv;
                    }
                }
            }
        }
    });
    dx
}

/// Softmax gradient `dx_c = y_c · (dy_c − Σ_k y_k·dy_k)`.
pub(crate) fn softmax_backward(y: &Tensor, dy: &Tensor) -> Tensor {
    let [_, c, h, w] = y.shape();
    let hw = h * w;
    let mut dx = zeroed(y.shape());
    // Images in parallel: each pixel's channels lie in its own image.
    dx.data_mut()
        .par_chunks_mut(c * hw)
        .zip(y.data().par_chunks(c * hw))
        .zip(dy.data().par_chunks(c * hw))
        .for_each(|((dxb, yb), dyb)| {
            for i in 0..hw {
                let dot: f32 = (0..c).map(|ch| yb[ch * hw + i] * dyb[ch * hw + i]).sum();
                for ch in 0..c {
                    dxb[ch * hw + i] = yb[ch * hw + i] * (dyb[ch * hw + i] - dot);
                }
            }
        });
    dx
}

/// Inverted-dropout mask: each element kept with probability `keep` and scaled by `1/keep`.
pub(crate) fn dropout_mask(len: usize, keep: f32, seed: u64) -> Vec<f32> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let scale = 1.0 / keep;
    (0..len)
        .map(|_| {
            if rng.random::<f32>() < keep {
                scale
            } else {
                0.0
            }
        })
        .collect()
}

/// Element-wise product of a tensor with a mask of the same length.
pub(crate) fn mul_mask(x: &Tensor, mask: &[f32]) -> Tensor {
    let mut y = zeroed(x.shape());
    y.data_mut()
        .par_chunks_mut(CHUNK)
        .zip(x.data().par_chunks(CHUNK))
        .zip(mask.par_chunks(CHUNK))
        .for_each(|((d, a), m)| {
            for ((d, a), m) in d.iter_mut().zip(a).zip(m) {
                *d = a * m;
            }
        });
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The eight-lane sums equal f64 sums on lengths around the lane width.
    #[test]
    fn lane_sums_match_f64() {
        for len in [0, 1, 7, 8, 9, 23, 100] {
            let g = Tensor::random([1, 1, 1, len.max(1)], 6, -1.0, 1.0).into_data();
            let x = Tensor::random([1, 1, 1, len.max(1)], 7, -1.0, 1.0).into_data();
            let (s, d) = sum_and_dot(&g[..len], &x[..len]);
            let (s1, s2) = sum_and_squares(&g[..len]);
            let want_s: f64 = g[..len].iter().map(|&v| v as f64).sum();
            let want_d: f64 = (0..len).map(|i| (g[i] * x[i]) as f64).sum();
            let want_s2: f64 = g[..len].iter().map(|&v| v as f64 * v as f64).sum();
            for (got, want) in [(s, want_s), (d, want_d), (s1, want_s), (s2, want_s2)] {
                assert!((got - want).abs() < 1e-12, "len {len}: {got} vs {want}");
            }
        }
    }
}
