//! Receptive field of a graph node, computed from the graph itself (used to check seed 000's
//! "the maximum receptive field size for 𝓗ᵢ,₂ is 93×93").
//!
//! Standard recurrence per spatial axis: a node's field `r` and jump `j` (input pixels between
//! adjacent output pixels) follow `r' = r + (k − 1)·j`, `j' = j·s` for a `k×k` stride-`s`
//! conv (max-pool: `k = s = 2`; a dilated conv counts with its span `(k − 1)·d + 1`); element-wise ops keep them; merges (concat, add) take the
//! largest field of their inputs; a resize keeps the field (every output pixel copies or
//! blends input pixels of the same field) and rescales the jump by `in/out`; per-token ops
//! (linear, layer norm, GELU) keep them, and attention makes the field unbounded.

use crate::error::{Error, Result};
use crate::nn::graph::{Graph, NodeId, Op};
use crate::tensor::Shape;

/// Receptive field `(rows, cols)` in input pixels of node `id` for inputs of `input_shapes`.
pub fn receptive_field(graph: &Graph, id: NodeId, input_shapes: &[Shape]) -> Result<(f64, f64)> {
    if id >= graph.nodes.len() {
        return Err(Error::Invalid(format!(
            "receptive_field: node {id} out of range ({} nodes)",
            graph.nodes.len()
        )));
    }
    let shapes = graph.infer_shapes(input_shapes)?;
    // (field_h, field_w, jump_h, jump_w) per node.
    let mut rf: Vec<[f64; 4]> = Vec::with_capacity(id + 1);
    for (i, node) in graph.nodes.iter().enumerate().take(id + 1) {
        let first = node.inputs.first().map(|&s| rf[s]);
        let v = match &node.op {
            Op::Input { .. } => [1.0, 1.0, 1.0, 1.0],
            Op::Conv2d(c) => {
                let [r_h, r_w, j_h, j_w] = first.expect("conv has an input");
                // A dilated kernel acts as one of its span, `(k − 1)·dilation + 1`.
                let (kh, kw) = c.span();
                let s = c.stride as f64;
                [
                    r_h + (kh as f64 - 1.0) * j_h,
                    r_w + (kw as f64 - 1.0) * j_w,
                    j_h * s,
                    j_w * s,
                ]
            }
            Op::ConvTranspose2d(c) => {
                let [r_h, r_w, j_h, j_w] = first.expect("conv has an input");
                let [_, _, kh, kw] = c.weight.shape();
                let s = c.stride as f64;
                let (jh, jw) = (j_h / s, j_w / s);
                [
                    r_h + (kh as f64 - 1.0) * jh,
                    r_w + (kw as f64 - 1.0) * jw,
                    jh,
                    jw,
                ]
            }
            Op::MaxPool2x2 => {
                let [r_h, r_w, j_h, j_w] = first.expect("pool has an input");
                [r_h + j_h, r_w + j_w, 2.0 * j_h, 2.0 * j_w]
            }
            Op::Resize { .. } => {
                let [r_h, r_w, j_h, j_w] = first.expect("resize has an input");
                let src = shapes[node.inputs[0]];
                let dst = shapes[i];
                [
                    r_h,
                    r_w,
                    j_h * src[2] as f64 / dst[2] as f64,
                    j_w * src[3] as f64 / dst[3] as f64,
                ]
            }
            Op::Concat | Op::Add => node.inputs.iter().map(|&s| rf[s]).fold(
                [0.0, 0.0, f64::INFINITY, f64::INFINITY],
                |a, b| {
                    [
                        a[0].max(b[0]),
                        a[1].max(b[1]),
                        a[2].min(b[2]),
                        a[3].min(b[3]),
                    ]
                },
            ),
            Op::BatchNorm(_)
            | Op::Activation(_)
            | Op::Affine { .. }
            | Op::Softmax
            | Op::Dropout { .. } => first.expect("element-wise op has an input"),
            Op::Linear(_) | Op::LayerNorm(_) | Op::Gelu | Op::Slice { .. } => {
                first.expect("per-token op has an input")
            }
            // Every query sees every key: the field is the whole input.
            Op::Attention { .. } | Op::ChannelAttention { .. } => {
                let [_, _, j_h, j_w] = first.expect("attention has inputs");
                [f64::INFINITY, f64::INFINITY, j_h, j_w]
            }
            // A pool over the whole plane: a kernel of the input's size.
            Op::GlobalAvgPool | Op::GlobalMaxPool => {
                let [r_h, r_w, j_h, j_w] = first.expect("pool has an input");
                let [_, _, h, w] = shapes[node.inputs[0]];
                [
                    r_h + (h as f64 - 1.0) * j_h,
                    r_w + (w as f64 - 1.0) * j_w,
                    j_h * h as f64,
                    j_w * w as f64,
                ]
            }
            Op::MaxPool2d { kernel, stride, .. } => {
                let [r_h, r_w, j_h, j_w] = first.expect("pool has an input");
                let (k, s) = (*kernel as f64, *stride as f64);
                [
                    r_h + (k - 1.0) * j_h,
                    r_w + (k - 1.0) * j_w,
                    j_h * s,
                    j_w * s,
                ]
            }
            Op::BroadcastMul | Op::BroadcastAdd => node.inputs.iter().map(|&s| rf[s]).fold(
                [0.0, 0.0, f64::INFINITY, f64::INFINITY],
                |a, b| {
                    [
                        a[0].max(b[0]),
                        a[1].max(b[1]),
                        a[2].min(b[2]),
                        a[3].min(b[3]),
                    ]
                },
            ),
            // A reduction over channels only: the pixel's field is unchanged.
            Op::ChannelMax => first.expect("channel max has an input"),
            // Padding shifts the map but keeps the field and the jump of every pixel.
            Op::ZeroPad2d { .. } => first.expect("padding has an input"),
            // Every assignment entry depends on every token of both sets.
            Op::OptimalTransport(_) => {
                let [_, _, j_h, j_w] = first.expect("optimal transport has inputs");
                [f64::INFINITY, f64::INFINITY, j_h, j_w]
            }
        };
        rf.push(v);
    }
    Ok((rf[id][0], rf[id][1]))
}
