//! Gradient checks of the transformer token ops on small odd shapes.

use super::{check, single};
use crate::nn::graph::{Activation, Conv2d, Graph, LayerNorm, Op};
use crate::tensor::Tensor;
use crate::train::autograd::ForwardOptions;

fn linear(out: usize, inf: usize, bias: bool, seed: u64) -> Op {
    Op::Linear(Conv2d {
        weight: Tensor::random([out, inf, 1, 1], seed, -0.5, 0.5),
        bias: bias.then(|| Tensor::random([1, 1, 1, out], seed + 1, -0.5, 0.5).into_data()),
        stride: 1,
        padding: 0,
        groups: 1,
        activation: Activation::None,
        dilation: 1,
    })
}

fn layer_norm(c: usize, seed: u64) -> Op {
    Op::LayerNorm(LayerNorm {
        gamma: Tensor::random([1, 1, 1, c], seed, 0.5, 1.5).into_data(),
        beta: Tensor::random([1, 1, 1, c], seed + 1, -0.5, 0.5).into_data(),
        eps: 1e-6,
    })
}

#[test]
fn linear_with_and_without_bias() {
    for bias in [true, false] {
        check(
            &format!("linear bias {bias}"),
            single(linear(5, 3, bias, 40), 3),
            vec![Tensor::random([2, 3, 3, 5], 41, -1.0, 1.0)],
            ForwardOptions::train(0),
        );
    }
}

#[test]
fn layer_norm_over_token_channels() {
    // Followed by GELU so the projection loss is not invariant to the normalisation.
    let mut g = Graph::new();
    let x = g.input("x", 5);
    let n = g.push("norm", layer_norm(5, 42), vec![x]);
    let a = g.push("act", Op::Gelu, vec![n]);
    g.output(a);
    check(
        "layer_norm + gelu",
        g,
        vec![Tensor::random([2, 5, 3, 3], 43, -2.0, 1.5)],
        ForwardOptions::train(0),
    );
}

#[test]
fn gelu_exact() {
    check(
        "gelu",
        single(Op::Gelu, 3),
        vec![Tensor::random([2, 3, 5, 3], 44, -3.0, 3.0)],
        ForwardOptions::train(0),
    );
}

#[test]
fn attention_two_heads_over_fewer_keys() {
    // q from one linear, kv (6 = 2·3·… channels) from another on a 2×2-strided map: the
    // spatial-reduction pattern of SegFormer, with 2 heads of 3 channels.
    let mut g = Graph::new();
    let x = g.input("x", 4);
    let q = g.push("q", linear(6, 4, true, 45), vec![x]);
    let sr = g.push(
        "sr",
        Op::Conv2d(Conv2d {
            weight: Tensor::random([4, 4, 2, 2], 46, -0.5, 0.5),
            bias: Some(vec![0.1, -0.1, 0.2, 0.0]),
            stride: 2,
            padding: 0,
            groups: 1,
            activation: Activation::None,
            dilation: 1,
        }),
        vec![x],
    );
    let kv = g.push("kv", linear(12, 4, true, 47), vec![sr]);
    let at = g.push("attn", Op::Attention { heads: 2 }, vec![q, kv]);
    g.output(at);
    check(
        "attention 2 heads",
        g,
        vec![Tensor::random([2, 4, 5, 3], 48, -1.0, 1.0)],
        ForwardOptions::train(0),
    );
}

#[test]
fn slice_and_channel_attention_like_cmx_cross_path() {
    // CMX's CrossPath on one modality pair: a linear to 2·C, its second half as the queries,
    // the context from the other input's kv linear, plus the first half as a second output.
    let mut g = Graph::new();
    let x1 = g.input("x1", 4);
    let x2 = g.input("x2", 4);
    let proj = g.push("proj", linear(8, 4, true, 50), vec![x1]);
    let y = g.push("y", Op::Slice { start: 0, len: 4 }, vec![proj]);
    let u = g.push("u", Op::Slice { start: 4, len: 4 }, vec![proj]);
    let kv = g.push("kv", linear(8, 4, false, 51), vec![x2]);
    let v = g.push("cross", Op::ChannelAttention { heads: 2 }, vec![u, kv]);
    g.output(v);
    g.output(y);
    check(
        "slice + channel attention",
        g,
        vec![
            Tensor::random([2, 4, 3, 5], 52, -1.0, 1.0),
            Tensor::random([2, 4, 3, 5], 53, -1.0, 1.0),
        ],
        ForwardOptions::train(0),
    );
}
