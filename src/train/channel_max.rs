//! Backward of the channel maximum (forward in `backend::cpu::channel_max`).

use crate::tensor::{Shape, Tensor};

/// `∂L/∂x` of a channel maximum: each pixel's gradient goes to its first maximal channel
/// `arg` (as PyTorch's `max(dim=1)`), the other channels get 0.
pub(crate) fn channel_max_backward(arg: &[u32], dy: &Tensor, xs: Shape) -> Tensor {
    let [_, c, h, w] = xs;
    let plane = h * w;
    let mut dx = Tensor::zeros(xs);
    let d = dx.data_mut();
    for (i, (&a, &g)) in arg.iter().zip(dy.data()).enumerate() {
        let (n, q) = (i / plane, i % plane);
        d[(n * c + a as usize) * plane + q] = g;
    }
    dx
}
