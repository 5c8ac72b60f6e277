//! The gating ops on the CPU: global average / max pooling (`N×C×H×W → N×C×1×1`) and the
//! broadcast product and sum that apply a channel gate (`N×C×1×1`) or a spatial gate
//! (`N×1×H×W`) to a feature map. The GPU twins are `shaders/global_pool.wgsl` and
//! `shaders/broadcast.wgsl`.

use crate::error::{Error, Result};
use crate::nn::graph::Op;
use crate::nn::op::broadcast_shape;
use crate::tensor::{Shape, Tensor};
use rayon::prelude::*;

/// Which binary op a broadcast kernel applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BroadcastKind {
    /// `a · b`.
    Mul,
    /// `a + b`.
    Add,
}

impl BroadcastKind {
    /// The graph op of this kind.
    pub fn op(self) -> Op {
        match self {
            BroadcastKind::Mul => Op::BroadcastMul,
            BroadcastKind::Add => Op::BroadcastAdd,
        }
    }

    #[inline]
    fn apply(self, a: f32, b: f32) -> f32 {
        match self {
            BroadcastKind::Mul => a * b,
            BroadcastKind::Add => a + b,
        }
    }
}

fn check_input(op: &str, xs: Shape) -> Result<()> {
    if xs.contains(&0) {
        return Err(Error::Shape(format!("{op}: zero-sized input {xs:?}")));
    }
    Ok(())
}

/// Global average pool (`AdaptiveAvgPool2d(1)`): the mean of each channel's plane.
pub fn global_avg_pool(x: &Tensor) -> Result<Tensor> {
    check_input("global_avg_pool", x.shape())?;
    let [n, c, _, _] = x.shape();
    let mut out = Tensor::zeros([n, c, 1, 1]);
    global_avg_pool_into(x.data(), x.shape(), out.data_mut());
    Ok(out)
}

/// Global max pool (`AdaptiveMaxPool2d(1)`): the maximum of each channel's plane, and the
/// in-plane index of its first occurrence (what the backward routes the gradient to).
pub fn global_max_pool(x: &Tensor) -> Result<(Tensor, Vec<u32>)> {
    check_input("global_max_pool", x.shape())?;
    let [n, c, _, _] = x.shape();
    let mut out = Tensor::zeros([n, c, 1, 1]);
    let arg = global_max_pool_into(x.data(), x.shape(), out.data_mut());
    Ok((out, arg))
}

/// `a ∘ b` with NumPy broadcasting over the NCHW axes (see [`broadcast_shape`]).
pub fn broadcast(kind: BroadcastKind, a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let (sa, sb) = (a.shape(), b.shape());
    let op = kind.op();
    check_input(op.kind(), sa)?;
    check_input(op.kind(), sb)?;
    let os = broadcast_shape(sa, sb).map_err(|m| Error::Shape(format!("{}: {m}", op.kind())))?;
    let mut out = Tensor::zeros(os);
    broadcast_into(kind, a.data(), sa, b.data(), sb, out.data_mut(), os);
    Ok(out)
}

/// Mean of each `h·w` plane of `x` (shape `xs`) into `out` (one value per plane), summed in
/// f64.
pub(crate) fn global_avg_pool_into(x: &[f32], xs: Shape, out: &mut [f32]) {
    let plane = xs[2] * xs[3];
    out.par_iter_mut()
        .zip(x.par_chunks(plane))
        .for_each(|(o, p)| {
            let s: f64 = p.iter().map(|&v| f64::from(v)).sum();
            *o = (s / plane as f64) as f32;
        });
}

/// Maximum of each plane of `x` into `out`; returns the in-plane index of each first maximum.
pub(crate) fn global_max_pool_into(x: &[f32], xs: Shape, out: &mut [f32]) -> Vec<u32> {
    let plane = xs[2] * xs[3];
    let mut arg = vec![0u32; out.len()];
    out.par_iter_mut()
        .zip(arg.par_iter_mut())
        .zip(x.par_chunks(plane))
        .for_each(|((o, a), p)| {
            let mut best = 0;
            for (i, &v) in p.iter().enumerate() {
                if v > p[best] {
                    best = i;
                }
            }
            *o = p[best];
            *a = best as u32;
        });
    arg
}

/// Element strides of a tensor of shape `s` as seen from an output of shape `os`: 0 on a
/// broadcast axis (size 1 against a larger output).
pub(crate) fn broadcast_strides(s: Shape, os: Shape) -> [usize; 4] {
    let dense = [s[1] * s[2] * s[3], s[2] * s[3], s[3], 1];
    let mut st = [0; 4];
    for d in 0..4 {
        st[d] = if s[d] == os[d] { dense[d] } else { 0 };
    }
    st
}

/// `a ∘ b` (shapes `sa`, `sb`) into `out` (shape `os`, their broadcast shape), in parallel
/// over output rows.
pub(crate) fn broadcast_into(
    kind: BroadcastKind,
    a: &[f32],
    sa: Shape,
    b: &[f32],
    sb: Shape,
    out: &mut [f32],
    os: Shape,
) {
    let (ta, tb) = (broadcast_strides(sa, os), broadcast_strides(sb, os));
    let [_, c, h, w] = os;
    out.par_chunks_mut(w).enumerate().for_each(|(row, o)| {
        let (y, nc) = (row % h, row / h);
        let (ch, n) = (nc % c, nc / c);
        let ia = n * ta[0] + ch * ta[1] + y * ta[2];
        let ib = n * tb[0] + ch * tb[1] + y * tb[2];
        for (x, d) in o.iter_mut().enumerate() {
            *d = kind.apply(a[ia + x * ta[3]], b[ib + x * tb[3]]);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strides_are_zero_on_broadcast_axes() {
        assert_eq!(broadcast_strides([2, 3, 1, 1], [2, 3, 4, 5]), [3, 1, 0, 0]);
        assert_eq!(broadcast_strides([2, 1, 4, 5], [2, 3, 4, 5]), [20, 0, 5, 1]);
    }

    #[test]
    fn bad_shapes_are_named() {
        let a = Tensor::zeros([1, 3, 4, 5]);
        let b = Tensor::zeros([1, 2, 1, 1]);
        let e = broadcast(BroadcastKind::Mul, &a, &b)
            .unwrap_err()
            .to_string();
        assert!(e.contains("broadcast_mul") && e.contains("axis 1"), "{e}");
        let e = global_avg_pool(&Tensor::zeros([1, 0, 2, 2]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("zero-sized"), "{e}");
    }

    #[test]
    fn max_pool_takes_the_first_maximum() {
        let x = Tensor::new([1, 2, 1, 3], vec![1.0, 5.0, 5.0, -2.0, -1.0, -3.0]).unwrap();
        let (y, arg) = global_max_pool(&x).unwrap();
        assert_eq!(y.data(), &[5.0, -1.0]);
        assert_eq!(arg, [1, 1]);
    }
}
