//! How the two attention ops of the transformer models (multi-head attention and CMX's
//! channel-context attention, seed 001 §4.1.5) split their tensors into heads: queries
//! `N×C×H×W`, keys and values packed as `N×2C×h×w` (keys in channels `0..C`, values in
//! `C..2C`), `heads` heads of `d = C/heads` channels each, scores scaled by `1/√d`. The
//! forwards (`super::transformer`) and their gradients (`crate::train::token_layers`) gather
//! and scatter heads through this one layout.

use crate::tensor::Shape;
use rayon::prelude::*;

/// The head layout of one attention op.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Heads {
    /// Images.
    pub n: usize,
    /// Query channels `C` (keys and values have `C` each).
    pub c: usize,
    /// Number of heads.
    pub heads: usize,
    /// Channels per head, `C / heads`.
    pub d: usize,
    /// Query tokens `H·W`.
    pub l: usize,
    /// Key / value tokens `h·w`.
    pub s: usize,
    /// Score scale `1/√d`.
    pub scale: f32,
}

impl Heads {
    /// The layout of queries of shape `qs` over packed keys and values of shape `kvs`.
    pub(crate) fn new(qs: Shape, kvs: Shape, heads: usize) -> Self {
        let [n, c, h, w] = qs;
        let d = c / heads;
        Heads {
            n,
            c,
            heads,
            d,
            l: h * w,
            s: kvs[2] * kvs[3],
            scale: 1.0 / (d as f32).sqrt(),
        }
    }

    /// `f(image, head)` for every (image, head) in parallel, in the order `image · heads + head`.
    pub(crate) fn map<T: Send>(&self, f: impl Fn(usize, usize) -> T + Sync + Send) -> Vec<T> {
        let heads = self.heads;
        (0..self.n * heads)
            .into_par_iter()
            .map(|bh| f(bh / heads, bh % heads))
            .collect()
    }

    /// Head `hd` of image `b` of a query-shaped tensor (queries, or a gradient of the output),
    /// token-major `[l, d]`.
    pub(crate) fn queries(&self, q: &[f32], b: usize, hd: usize) -> Vec<f32> {
        gather(q, self.c, self.l, b, hd * self.d, self.d)
    }

    /// The keys of head `hd` of image `b`, token-major `[s, d]`.
    pub(crate) fn keys(&self, kv: &[f32], b: usize, hd: usize) -> Vec<f32> {
        gather(kv, 2 * self.c, self.s, b, hd * self.d, self.d)
    }

    /// The values of head `hd` of image `b`, token-major `[s, d]`.
    pub(crate) fn values(&self, kv: &[f32], b: usize, hd: usize) -> Vec<f32> {
        gather(kv, 2 * self.c, self.s, b, self.c + hd * self.d, self.d)
    }

    /// Image, head and channel within the head of plane `i` of a query-shaped tensor.
    pub(crate) fn plane(&self, i: usize) -> (usize, usize, usize) {
        let (b, ch) = (i / self.c, i % self.c);
        (b, ch / self.d, ch % self.d)
    }

    /// Writes token-major per-(image, head) blocks `[l, d]` (indexed `image · heads + head`)
    /// back into the query-shaped NCHW tensor `out`.
    pub(crate) fn scatter_queries(&self, blocks: &[&[f32]], out: &mut [f32]) {
        scatter(out, self.c, self.l, self.d, |b, hd| {
            blocks[b * self.heads + hd]
        });
    }

    /// Writes token-major per-(image, head) key and value blocks `[s, d]` (indexed
    /// `image · heads + head`) back into the packed key/value NCHW tensor `out`.
    pub(crate) fn scatter_keys_values(&self, keys: &[&[f32]], values: &[&[f32]], out: &mut [f32]) {
        let heads = self.heads;
        scatter(out, 2 * self.c, self.s, self.d, |b, hd| {
            if hd < heads {
                keys[b * heads + hd]
            } else {
                values[b * heads + hd - heads]
            }
        });
    }
}

/// The `d` channels from channel offset `c0` of every token of image `b` of an
/// `N×channels×…` tensor with `tokens` tokens per plane, gathered token-major (`[tokens, d]`).
fn gather(x: &[f32], channels: usize, tokens: usize, b: usize, c0: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; tokens * d];
    let img = &x[b * channels * tokens..(b + 1) * channels * tokens];
    for e in 0..d {
        let row = &img[(c0 + e) * tokens..(c0 + e + 1) * tokens];
        for (t, &v) in row.iter().enumerate() {
            out[t * d + e] = v;
        }
    }
    out
}

/// The inverse of [`gather`] for a whole tensor: plane `(b, ch)` of the `N×channels×…` tensor
/// `out` (`tokens` per plane) is column `ch % d` of the token-major block `block(b, ch / d)`.
fn scatter<'a>(
    out: &mut [f32],
    channels: usize,
    tokens: usize,
    d: usize,
    block: impl Fn(usize, usize) -> &'a [f32] + Sync,
) {
    if tokens == 0 {
        return;
    }
    out.par_chunks_mut(tokens)
        .enumerate()
        .for_each(|(i, plane)| {
            let (b, ch) = (i / channels, i % channels);
            let (src, e) = (block(b, ch / d), ch % d);
            for (t, v) in plane.iter_mut().enumerate() {
                *v = src[t * d + e];
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scatter_inverts_gather() {
        let hs = Heads::new([2, 6, 2, 3], [2, 12, 1, 4], 3);
        let q: Vec<f32> = (0..2 * 6 * 6).map(|v| v as f32).collect();
        let kv: Vec<f32> = (0..2 * 12 * 4).map(|v| -(v as f32)).collect();
        let qb = hs.map(|b, hd| hs.queries(&q, b, hd));
        let kb = hs.map(|b, hd| hs.keys(&kv, b, hd));
        let vb = hs.map(|b, hd| hs.values(&kv, b, hd));
        fn refs(v: &[Vec<f32>]) -> Vec<&[f32]> {
            v.iter().map(Vec::as_slice).collect()
        }
        let mut q2 = vec![0.0; q.len()];
        hs.scatter_queries(&refs(&qb), &mut q2);
        assert_eq!(q2, q);
        let mut kv2 = vec![0.0; kv.len()];
        hs.scatter_keys_values(&refs(&kb), &refs(&vb), &mut kv2);
        assert_eq!(kv2, kv);
        assert_eq!(hs.plane(6 + 5), (1, 2, 1));
    }
}
