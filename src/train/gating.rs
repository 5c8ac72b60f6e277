//! Backward passes of the gating ops: global average / max pooling and the broadcast product
//! and sum (forward kernels in `backend::cpu::gating`).

use crate::backend::cpu::gating::{broadcast, broadcast_strides, BroadcastKind};
use crate::error::Result;
use crate::tensor::{Shape, Tensor};

/// `∂L/∂x` of a global average pool: every element of a plane gets `dy / (h·w)`.
pub(crate) fn global_avg_pool_backward(dy: &Tensor, xs: Shape) -> Tensor {
    let plane = xs[2] * xs[3];
    let inv = 1.0 / plane as f32;
    let data = dy
        .data()
        .iter()
        .flat_map(|&g| std::iter::repeat_n(g * inv, plane))
        .collect();
    Tensor::new(xs, data).expect("one plane per pooled value")
}

/// `∂L/∂x` of a global max pool: each plane's gradient goes to its first maximum `arg`.
pub(crate) fn global_max_pool_backward(arg: &[u32], dy: &Tensor, xs: Shape) -> Tensor {
    let plane = xs[2] * xs[3];
    let mut dx = Tensor::zeros(xs);
    for (q, (&a, &g)) in arg.iter().zip(dy.data()).enumerate() {
        dx.data_mut()[q * plane + a as usize] = g;
    }
    dx
}

/// Sums `t` over the axes on which `s` is 1 and `t` is not: the adjoint of broadcasting a
/// tensor of shape `s` to `t`'s shape.
pub(crate) fn reduce_to(t: &Tensor, s: Shape) -> Tensor {
    let os = t.shape();
    if os == s {
        return t.clone();
    }
    let st = broadcast_strides(s, os);
    let [_, c, h, w] = os;
    let mut out = Tensor::zeros(s);
    let o = out.data_mut();
    for (i, &g) in t.data().iter().enumerate() {
        let (x, y, ch, n) = (i % w, (i / w) % h, (i / (w * h)) % c, i / (w * h * c));
        o[n * st[0] + ch * st[1] + y * st[2] + x * st[3]] += g;
    }
    out
}

/// `(∂L/∂a, ∂L/∂b)` of `a ∘ b` under broadcasting, each only when wanted.
pub(crate) fn broadcast_backward(
    kind: BroadcastKind,
    a: &Tensor,
    b: &Tensor,
    dy: &Tensor,
    want: (bool, bool),
) -> Result<(Option<Tensor>, Option<Tensor>)> {
    let grad = |other: &Tensor, own: Shape| -> Result<Tensor> {
        match kind {
            BroadcastKind::Add => Ok(reduce_to(dy, own)),
            BroadcastKind::Mul => Ok(reduce_to(&broadcast(BroadcastKind::Mul, dy, other)?, own)),
        }
    };
    let da = if want.0 {
        Some(grad(b, a.shape())?)
    } else {
        None
    };
    let db = if want.1 {
        Some(grad(a, b.shape())?)
    } else {
        None
    };
    Ok((da, db))
}
