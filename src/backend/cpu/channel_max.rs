//! The channel maximum on the CPU (GMNet's LFE spatial attention, seed 001 §4.1.4):
//! `N×C×H×W → N×1×H×W`, the largest of the `C` values of every pixel. The GPU twin is
//! `shaders/channel_max.wgsl`.

use crate::error::{Error, Result};
use crate::tensor::{Shape, Tensor};
use rayon::prelude::*;

/// `torch.max(x, dim=1, keepdim=True)`: the maximum over the channels of every pixel, and
/// the channel of its first occurrence (what the backward routes the gradient to).
pub fn channel_max(x: &Tensor) -> Result<(Tensor, Vec<u32>)> {
    let xs = x.shape();
    if xs.contains(&0) {
        return Err(Error::Shape(format!(
            "channel_max: zero-sized input {xs:?}"
        )));
    }
    let mut out = Tensor::zeros([xs[0], 1, xs[2], xs[3]]);
    let arg = channel_max_into(x.data(), xs, out.data_mut());
    Ok((out, arg))
}

/// Maximum over the channels of `x` (shape `xs`) into `out` (`n·h·w` values), in parallel
/// over images; returns the channel of each first maximum.
pub(crate) fn channel_max_into(x: &[f32], xs: Shape, out: &mut [f32]) -> Vec<u32> {
    let [_, c, h, w] = xs;
    let plane = h * w;
    let mut arg = vec![0u32; out.len()];
    out.par_chunks_mut(plane)
        .zip(arg.par_chunks_mut(plane))
        .zip(x.par_chunks(c * plane))
        .for_each(|((o, a), img)| {
            o.copy_from_slice(&img[..plane]);
            for (ch, p) in img.chunks(plane).enumerate().skip(1) {
                for ((m, k), &v) in o.iter_mut().zip(a.iter_mut()).zip(p) {
                    if v > *m {
                        *m = v;
                        *k = ch as u32;
                    }
                }
            }
        });
    arg
}
