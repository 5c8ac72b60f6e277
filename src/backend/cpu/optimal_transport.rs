//! CPU twin of `shaders/sinkhorn.wgsl`: SuperGlue's optimal-transport layer
//! ([`OptimalTransport`]): score matrix, dustbins, log-space Sinkhorn iterations.
//!
//! Per image of the batch, in `f32` as the reference: the couplings
//! `Z = [[S, α·1], [α·1ᵀ, α]]` with `S_ij = ⟨a_i, b_j⟩/√D`, then `iterations` times
//! `u_i = log μ_i − logsumexp_j(Z_ij + v_j)` and `v_j = log ν_j − logsumexp_i(Z_ij + u_i)`
//! (`u = v = 0` at the start), and the output `Z_ij + u_i + v_j − log_norm` with
//! `log_norm = −log(M + N)`. Each logsumexp subtracts its maximum first.

use crate::error::Result;
use crate::nn::graph::{Op, OptimalTransport};
use crate::tensor::{Shape, Tensor};
use rayon::prelude::*;

/// Rows (or columns) per rayon task.
const CHUNK: usize = 16;

/// The log assignment of token sets `a` (`N×D×H×W`) and `b` (`N×D×h×w`): `N×1×(M+1)×(N'+1)`.
pub fn optimal_transport(a: &Tensor, b: &Tensor, ot: &OptimalTransport) -> Result<Tensor> {
    let op = Op::OptimalTransport(ot.clone());
    op.validate().map_err(crate::error::Error::Invalid)?;
    let os = op.output_shape(&[a.shape(), b.shape()], None)?;
    let mut out = Tensor::zeros(os);
    optimal_transport_into(a.data(), a.shape(), b.data(), b.shape(), ot, out.data_mut());
    Ok(out)
}

/// [`optimal_transport`] into `out` (`N·(M+1)·(N'+1)` values; shapes already checked).
pub fn optimal_transport_into(
    a: &[f32],
    sa: Shape,
    b: &[f32],
    sb: Shape,
    ot: &OptimalTransport,
    out: &mut [f32],
) {
    let [batch, d, _, _] = sa;
    let (m, n) = (sa[2] * sa[3], sb[2] * sb[3]);
    let (rows, cols) = (m + 1, n + 1);
    for img in 0..batch {
        let a = &a[img * d * m..(img + 1) * d * m];
        let b = &b[img * d * n..(img + 1) * d * n];
        let z = &mut out[img * rows * cols..(img + 1) * rows * cols];
        couplings(a, b, d, m, n, ot.bin_score, z);
        let (u, v) = sinkhorn(z, m, n, ot.iterations);
        let log_norm = -((m + n) as f32).ln();
        z.par_chunks_mut(cols).zip(&u).for_each(|(row, &ui)| {
            for (x, &vj) in row.iter_mut().zip(&v) {
                *x = *x + ui + vj - log_norm;
            }
        });
    }
}

/// `z` (`(m+1)×(n+1)`, row-major) := the score matrix `⟨a_i, b_j⟩/√d` bordered by `bin`.
fn couplings(a: &[f32], b: &[f32], d: usize, m: usize, n: usize, bin: f32, z: &mut [f32]) {
    let scale = 1.0 / (d as f32).sqrt();
    let cols = n + 1;
    z.par_chunks_mut(cols).enumerate().for_each(|(i, row)| {
        if i == m {
            row.fill(bin);
            return;
        }
        row[n] = bin;
        let s = &mut row[..n];
        s.fill(0.0);
        for c in 0..d {
            let ai = a[c * m + i];
            for (x, &bj) in s.iter_mut().zip(&b[c * n..(c + 1) * n]) {
                *x += ai * bj;
            }
        }
        s.iter_mut().for_each(|x| *x *= scale);
    });
}

/// The dual potentials `(u, v)` after `iterations` log-space Sinkhorn iterations on the
/// couplings `z` (`(m+1)×(n+1)`) towards the marginals of [`OptimalTransport`].
fn sinkhorn(z: &[f32], m: usize, n: usize, iterations: usize) -> (Vec<f32>, Vec<f32>) {
    let (rows, cols) = (m + 1, n + 1);
    let log_norm = -((m + n) as f32).ln();
    let log_mu = |i: usize| {
        if i < m {
            log_norm
        } else {
            (n as f32).ln() + log_norm
        }
    };
    let log_nu = |j: usize| {
        if j < n {
            log_norm
        } else {
            (m as f32).ln() + log_norm
        }
    };
    let mut u = vec![0.0f32; rows];
    let mut v = vec![0.0f32; cols];
    let mut col_max = vec![0.0f32; cols];
    let mut col_sum = vec![0.0f32; cols];
    for _ in 0..iterations {
        u.par_chunks_mut(CHUNK).enumerate().for_each(|(k, chunk)| {
            for (r, ui) in chunk.iter_mut().enumerate() {
                let i = k * CHUNK + r;
                let row = &z[i * cols..(i + 1) * cols];
                let mx = row
                    .iter()
                    .zip(&v)
                    .map(|(x, vj)| x + vj)
                    .fold(f32::NEG_INFINITY, f32::max);
                let sum: f32 = row.iter().zip(&v).map(|(x, vj)| (x + vj - mx).exp()).sum();
                *ui = log_mu(i) - (mx + sum.ln());
            }
        });
        // Column logsumexp over row-major data: each task owns a range of columns and walks
        // every row, first for the maxima, then for the sums.
        col_max
            .par_chunks_mut(CHUNK)
            .zip(col_sum.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .enumerate()
            .for_each(|(k, ((mx, sum), vk))| {
                let j0 = k * CHUNK;
                let w = mx.len();
                mx.fill(f32::NEG_INFINITY);
                for (i, &ui) in u.iter().enumerate() {
                    let row = &z[i * cols + j0..i * cols + j0 + w];
                    for (x, &zij) in mx.iter_mut().zip(row) {
                        *x = x.max(zij + ui);
                    }
                }
                sum.fill(0.0);
                for (i, &ui) in u.iter().enumerate() {
                    let row = &z[i * cols + j0..i * cols + j0 + w];
                    for ((s, &zij), &x) in sum.iter_mut().zip(row).zip(mx.iter()) {
                        *s += (zij + ui - x).exp();
                    }
                }
                for (t, vj) in vk.iter_mut().enumerate() {
                    *vj = log_nu(j0 + t) - (mx[t] + sum[t].ln());
                }
            });
    }
    (u, v)
}
