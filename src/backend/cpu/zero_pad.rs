//! Spatial zero padding on the CPU (PyTorch `nn.ZeroPad2d`; per-axis conv padding for GMNet's
//! 1×k and k×1 convs, seed 001 §4.1.4). The GPU twin is `shaders/zero_pad2d.wgsl`.

use crate::error::{Error, Result};
use crate::tensor::{Shape, Tensor};
use rayon::prelude::*;

/// Zeros added on each side, in PyTorch's `(left, right, top, bottom)` order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pads {
    /// Columns before the first.
    pub left: usize,
    /// Columns after the last.
    pub right: usize,
    /// Rows before the first.
    pub top: usize,
    /// Rows after the last.
    pub bottom: usize,
}

/// `x` with `pads` zeros around every plane.
pub fn zero_pad2d(x: &Tensor, pads: Pads) -> Result<Tensor> {
    let xs = x.shape();
    if xs.contains(&0) {
        return Err(Error::Shape(format!("zero_pad2d: zero-sized input {xs:?}")));
    }
    let os = [
        xs[0],
        xs[1],
        xs[2] + pads.top + pads.bottom,
        xs[3] + pads.left + pads.right,
    ];
    let mut out = Tensor::zeros(os);
    zero_pad2d_into(x.data(), xs, pads, out.data_mut());
    Ok(out)
}

/// `x` (shape `xs`) padded by `pads` into `out` (every element written), in parallel over
/// planes.
pub(crate) fn zero_pad2d_into(x: &[f32], xs: Shape, pads: Pads, out: &mut [f32]) {
    let [_, _, h, w] = xs;
    let ow = w + pads.left + pads.right;
    let oh = h + pads.top + pads.bottom;
    out.par_chunks_mut(oh * ow)
        .zip(x.par_chunks(h * w))
        .for_each(|(o, p)| {
            o.fill(0.0);
            for (y, row) in p.chunks(w).enumerate() {
                let start = (y + pads.top) * ow + pads.left;
                o[start..start + w].copy_from_slice(row);
            }
        });
}
