//! Backward of the spatial zero padding (forward in `backend::cpu::zero_pad`).

use crate::tensor::{Shape, Tensor};

/// `∂L/∂x` of a zero padding with `left` columns and `top` rows before the input: the window
/// of `dy` the input was copied to.
pub(crate) fn zero_pad2d_backward(dy: &Tensor, xs: Shape, left: usize, top: usize) -> Tensor {
    let [_, _, h, w] = xs;
    let [_, _, oh, ow] = dy.shape();
    let mut dx = Tensor::zeros(xs);
    for (d, g) in dx
        .data_mut()
        .chunks_mut(h * w)
        .zip(dy.data().chunks(oh * ow))
    {
        for (y, row) in d.chunks_mut(w).enumerate() {
            let start = (y + top) * ow + left;
            row.copy_from_slice(&g[start..start + w]);
        }
    }
    dx
}
