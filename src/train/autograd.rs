//! Reverse-mode automatic differentiation over the graph IR.
//!
//! [`forward`] runs a training-form [`Graph`] with the CPU backend's ops (plus the
//! training-only forms: BatchNorm on batch statistics, dropout) and records, per node, what its backward needs
//! (BatchNorm's `x̂` and `1/σ`, max-pool argmax, dropout masks, conv pre-activations); it also
//! updates BatchNorm running statistics in place. [`backward`] then walks the nodes in reverse
//! from the gradients of the chosen outputs and returns the gradients of every non-frozen
//! parameter (and, on request, of the graph inputs). Frozen nodes keep their parameters, run
//! BatchNorm with the running statistics, and gradients are not propagated into parts of the
//! graph that contain nothing trainable.

use super::channel_max::channel_max_backward;
use super::conv::{conv2d, conv2d_backward, conv_transpose2d, conv_transpose2d_backward};
use super::gating::{broadcast_backward, global_avg_pool_backward, global_max_pool_backward};
use super::layers::{self, BnCache};
use super::params::{has_params, Gradients};
use super::token_layers;
use super::zero_pad::zero_pad2d_backward;
use super::zeroed::zeroed;
use crate::backend::cpu::channel_max::channel_max;
use crate::backend::cpu::gating::{self, BroadcastKind};
use crate::backend::cpu::pool::{max_pool2d, PoolWindow};
use crate::backend::cpu::zero_pad::{zero_pad2d, Pads};
use crate::backend::cpu::{ops, transformer};
use crate::error::{Error, Result};
use crate::nn::graph::{Activation, Conv2d, ConvTranspose2d, Graph, NodeId, Op};
use crate::tensor::Tensor;
use rayon::prelude::*;

/// How to run the forward pass.
#[derive(Clone, Debug, Default)]
pub struct ForwardOptions {
    /// Training mode: batch statistics in non-frozen BatchNorm (running statistics updated),
    /// dropout active. Otherwise eval mode throughout.
    pub training: bool,
    /// Per node, true when its parameters must not change (shorter vectors: the rest trainable).
    pub frozen: Vec<bool>,
    /// Seed of the dropout masks of this pass (each dropout node derives its own stream).
    pub seed: u64,
    /// Also compute gradients with respect to the graph inputs (gradient checks).
    pub input_grads: bool,
}

impl ForwardOptions {
    /// Training mode with nothing frozen.
    pub fn train(seed: u64) -> Self {
        Self {
            training: true,
            seed,
            ..Self::default()
        }
    }
    /// Eval mode.
    pub fn eval() -> Self {
        Self::default()
    }
    fn is_frozen(&self, id: NodeId) -> bool {
        self.frozen.get(id).copied().unwrap_or(false)
    }
}

/// Per-node state kept for the backward pass.
#[derive(Clone, Debug)]
enum Cache {
    None,
    /// Conv output before its fused epilogue activation.
    PreActivation(Tensor),
    BatchNorm(BnCache),
    MaxPool(Vec<u32>),
    Dropout(Vec<f32>),
    /// In-plane index of each plane's first maximum (global max pool).
    GlobalMax(Vec<u32>),
    /// Channel of each pixel's first maximum (channel max).
    ChannelMax(Vec<u32>),
}

/// The recorded forward pass.
#[derive(Clone, Debug)]
pub struct Tape {
    /// Output of every node.
    pub values: Vec<Tensor>,
    caches: Vec<Cache>,
    /// Per node: does its output need a gradient?
    needs_grad: Vec<bool>,
    /// Per node: are its parameters trained?
    trainable: Vec<bool>,
}

impl Tape {
    /// The output tensors of the graph, in `graph.outputs` order.
    pub fn outputs(&self, graph: &Graph) -> Vec<Tensor> {
        graph
            .outputs
            .iter()
            .map(|&o| self.values[o].clone())
            .collect()
    }
}

/// Runs `graph` on `inputs`, recording what [`backward`] needs. BatchNorm running statistics of
/// non-frozen nodes are updated in place when `opts.training`.
pub fn forward(graph: &mut Graph, inputs: &[&Tensor], opts: &ForwardOptions) -> Result<Tape> {
    let in_shapes: Vec<_> = inputs.iter().map(|t| t.shape()).collect();
    let shapes = graph.infer_shapes(&in_shapes)?;
    let count = graph.nodes.len();
    let mut values: Vec<Tensor> = Vec::with_capacity(count);
    let mut caches = Vec::with_capacity(count);
    let mut needs_grad = vec![false; count];
    let mut trainable = vec![false; count];
    for id in 0..count {
        let node = &graph.nodes[id];
        trainable[id] = has_params(&node.op) && !opts.is_frozen(id);
        needs_grad[id] = trainable[id]
            || (opts.input_grads && matches!(node.op, Op::Input { .. }))
            || node.inputs.iter().any(|&i| needs_grad[i]);
        let train_here = opts.training && !opts.is_frozen(id);
        let inputs_of = node.inputs.clone();
        let x = |k: usize| &values[inputs_of[k]];
        let (value, cache) = match &mut graph.nodes[id].op {
            Op::Input { .. } => {
                let pos = graph.inputs.iter().position(|&i| i == id).unwrap_or(0);
                (inputs[pos].clone(), Cache::None)
            }
            Op::Conv2d(c) => {
                if c.activation == Activation::None {
                    (conv2d(x(0), c)?, Cache::None)
                } else {
                    let linear = Conv2d {
                        activation: Activation::None,
                        ..c.clone()
                    };
                    activate(c.activation, conv2d(x(0), &linear)?)
                }
            }
            Op::ConvTranspose2d(c) => {
                if c.activation == Activation::None {
                    (conv_transpose2d(x(0), c)?, Cache::None)
                } else {
                    let linear = ConvTranspose2d {
                        activation: Activation::None,
                        ..c.clone()
                    };
                    activate(c.activation, conv_transpose2d(x(0), &linear)?)
                }
            }
            Op::BatchNorm(bn) => {
                let (y, cache) = layers::batch_norm_forward(bn, x(0), train_here);
                (y, Cache::BatchNorm(cache))
            }
            Op::Activation(a) => (layers::activation(x(0), *a), Cache::None),
            Op::Affine { scale, shift } => (layers::affine(x(0), *scale, *shift), Cache::None),
            Op::MaxPool2x2 => {
                let win = PoolWindow {
                    kernel: 2,
                    stride: 2,
                    padding: 0,
                };
                let (y, arg) = max_pool2d(x(0), win)?;
                (y, Cache::MaxPool(arg))
            }
            Op::Resize { mode, .. } => {
                let [_, _, oh, ow] = shapes[id];
                // A resize to the input's own size is the identity in every mode.
                if (oh, ow) == (x(0).h(), x(0).w()) {
                    (x(0).clone(), Cache::None)
                } else {
                    (ops::resize(x(0), *mode, oh, ow)?, Cache::None)
                }
            }
            Op::Concat => {
                let parts: Vec<&Tensor> = inputs_of.iter().map(|&i| &values[i]).collect();
                (ops::concat(&parts)?, Cache::None)
            }
            Op::Add => (ops::add(x(0), x(1))?, Cache::None),
            Op::Softmax => (ops::softmax_channels(x(0)), Cache::None),
            Op::Dropout { keep } => {
                // `Graph::infer_shapes` has checked `keep ∈ (0, 1]`.
                if opts.training && *keep < 1.0 {
                    let seed = opts.seed ^ (0x9E37_79B9_7F4A_7C15u64.wrapping_mul(id as u64 + 1));
                    let mask = layers::dropout_mask(x(0).len(), *keep, seed);
                    (layers::mul_mask(x(0), &mask), Cache::Dropout(mask))
                } else {
                    (x(0).clone(), Cache::None)
                }
            }
            Op::Linear(c) => (conv2d(x(0), c)?, Cache::None),
            Op::LayerNorm(ln) => (transformer::layer_norm(x(0), ln)?, Cache::None),
            Op::Gelu => (transformer::gelu_tensor(x(0)), Cache::None),
            Op::Attention { heads } => (transformer::attention(x(0), x(1), *heads)?, Cache::None),
            Op::Slice { start, len } => (transformer::slice(x(0), *start, *len)?, Cache::None),
            Op::ChannelAttention { heads } => (
                transformer::channel_attention(x(0), x(1), *heads)?,
                Cache::None,
            ),
            Op::GlobalAvgPool => (gating::global_avg_pool(x(0))?, Cache::None),
            Op::GlobalMaxPool => {
                let (y, arg) = gating::global_max_pool(x(0))?;
                (y, Cache::GlobalMax(arg))
            }
            Op::BroadcastMul => (
                gating::broadcast(BroadcastKind::Mul, x(0), x(1))?,
                Cache::None,
            ),
            Op::BroadcastAdd => (
                gating::broadcast(BroadcastKind::Add, x(0), x(1))?,
                Cache::None,
            ),
            &mut Op::MaxPool2d {
                kernel,
                stride,
                padding,
            } => {
                let win = PoolWindow {
                    kernel,
                    stride,
                    padding,
                };
                let (y, arg) = max_pool2d(x(0), win)?;
                (y, Cache::MaxPool(arg))
            }
            Op::ChannelMax => {
                let (y, arg) = channel_max(x(0))?;
                (y, Cache::ChannelMax(arg))
            }
            &mut Op::ZeroPad2d {
                left,
                right,
                top,
                bottom,
            } => {
                let pads = Pads {
                    left,
                    right,
                    top,
                    bottom,
                };
                (zero_pad2d(x(0), pads)?, Cache::None)
            }
            Op::OptimalTransport(_) => return Err(inference_only(&graph.nodes[id])),
        };
        values.push(value);
        caches.push(cache);
    }
    Ok(Tape {
        values,
        caches,
        needs_grad,
        trainable,
    })
}

/// Applies a fused epilogue activation, keeping the pre-activation when it is not the identity.
fn activate(act: Activation, pre: Tensor) -> (Tensor, Cache) {
    if act == Activation::None {
        (pre, Cache::None)
    } else {
        (layers::activation(&pre, act), Cache::PreActivation(pre))
    }
}

/// Gradients of the whole recorded pass.
#[derive(Clone, Debug)]
pub struct Backward {
    /// Gradients of every trainable parameter.
    pub params: Gradients,
    /// Gradients of the graph inputs (when requested with `input_grads`), in input order.
    pub inputs: Vec<Option<Tensor>>,
}

/// Back-propagates `seeds` (pairs of an output node and `∂L/∂output`) through the tape.
pub fn backward(graph: &Graph, tape: &Tape, seeds: &[(NodeId, Tensor)]) -> Result<Backward> {
    let count = graph.nodes.len();
    if tape.values.len() != count {
        return Err(Error::Invalid(format!(
            "tape has {} nodes, graph {count}",
            tape.values.len()
        )));
    }
    let frozen: Vec<bool> = (0..count)
        .map(|i| has_params(&graph.nodes[i].op) && !tape.trainable[i])
        .collect();
    let mut params = Gradients::zeros(graph, &frozen);
    let mut grads: Vec<Option<Tensor>> = vec![None; count];
    for (id, g) in seeds {
        let v = tape.values.get(*id).ok_or_else(|| {
            Error::Invalid(format!(
                "gradient seed for node {id}, graph has {count} nodes"
            ))
        })?;
        if g.shape() != v.shape() {
            return Err(Error::Shape(format!(
                "gradient for node '{}' has shape {:?}, the node's output {:?}",
                graph.nodes[*id].name,
                g.shape(),
                v.shape()
            )));
        }
        accumulate(&mut grads[*id], g.clone());
    }
    for id in (0..count).rev() {
        let Some(dy) = grads[id].take() else { continue };
        if !tape.needs_grad[id] {
            continue;
        }
        let node = &graph.nodes[id];
        let want = |k: usize| tape.needs_grad[node.inputs[k]];
        let x = |k: usize| &tape.values[node.inputs[k]];
        let mut slot_grads = std::mem::take(&mut params.per_node[id]);
        let mut input_grads: Vec<Option<Tensor>> = vec![None; node.inputs.len()];
        match &node.op {
            Op::Input { .. } => {
                grads[id] = Some(dy);
                continue;
            }
            Op::Conv2d(c) => {
                let dy = through_epilogue(c.activation, &tape.caches[id], &tape.values[id], dy);
                let (dw, db) = split_slots(&mut slot_grads);
                input_grads[0] = conv2d_backward(c, x(0), &dy, want(0), dw, db);
            }
            Op::ConvTranspose2d(c) => {
                let dy = through_epilogue(c.activation, &tape.caches[id], &tape.values[id], dy);
                let (dw, db) = split_slots(&mut slot_grads);
                input_grads[0] = conv_transpose2d_backward(c, x(0), &dy, want(0), dw, db);
            }
            Op::BatchNorm(bn) => {
                let Cache::BatchNorm(cache) = &tape.caches[id] else {
                    return Err(missing(node));
                };
                let dp = match split_slots(&mut slot_grads) {
                    (Some(g), Some(b)) => Some((g, b)),
                    _ => None,
                };
                input_grads[0] = Some(layers::batch_norm_backward(bn, cache, &dy, dp));
            }
            Op::Activation(a) => {
                input_grads[0] = Some(layers::activation_backward(*a, x(0), &tape.values[id], dy));
            }
            Op::Affine { scale, .. } => input_grads[0] = Some(layers::scaled(&dy, *scale)),
            Op::MaxPool2x2 => {
                let Cache::MaxPool(arg) = &tape.caches[id] else {
                    return Err(missing(node));
                };
                input_grads[0] = Some(layers::max_pool_backward(arg, &dy, x(0).shape()));
            }
            Op::Resize { mode, .. } => {
                input_grads[0] = Some(if dy.shape() == x(0).shape() {
                    dy
                } else {
                    layers::resize_backward(*mode, &dy, x(0).shape())
                });
            }
            Op::Concat => {
                let [n, _, h, w] = dy.shape();
                let total = dy.c() * h * w;
                let mut off = 0;
                for (k, &i) in node.inputs.iter().enumerate() {
                    let c = tape.values[i].c();
                    if want(k) {
                        let mut part = zeroed([n, c, h, w]);
                        part.data_mut()
                            .par_chunks_mut(c * h * w)
                            .zip(dy.data().par_chunks(total))
                            .for_each(|(dst, src)| dst.copy_from_slice(&src[off..][..c * h * w]));
                        input_grads[k] = Some(part);
                    }
                    off += c * h * w;
                }
            }
            Op::Add => {
                input_grads[0] = Some(dy.clone());
                input_grads[1] = Some(dy);
            }
            Op::Softmax => {
                input_grads[0] = Some(layers::softmax_backward(&tape.values[id], &dy));
            }
            Op::Dropout { .. } => {
                input_grads[0] = Some(match &tape.caches[id] {
                    Cache::Dropout(mask) => layers::mul_mask(&dy, mask),
                    _ => dy,
                });
            }
            Op::Linear(c) => {
                let (dw, db) = split_slots(&mut slot_grads);
                input_grads[0] = conv2d_backward(c, x(0), &dy, want(0), dw, db);
            }
            Op::LayerNorm(ln) => {
                let dp = match split_slots(&mut slot_grads) {
                    (Some(g), Some(b)) => Some((g, b)),
                    _ => None,
                };
                input_grads[0] = Some(token_layers::layer_norm_backward(ln, x(0), &dy, dp));
            }
            Op::Gelu => input_grads[0] = Some(token_layers::gelu_backward(x(0), &dy)),
            Op::Attention { heads } => {
                let (dq, dkv) = token_layers::attention_backward(x(0), x(1), *heads, &dy);
                input_grads[0] = Some(dq);
                input_grads[1] = Some(dkv);
            }
            Op::Slice { start, .. } => {
                input_grads[0] = Some(token_layers::slice_backward(&dy, x(0).shape(), *start));
            }
            Op::ChannelAttention { heads } => {
                let (dq, dkv) = token_layers::channel_attention_backward(x(0), x(1), *heads, &dy);
                input_grads[0] = Some(dq);
                input_grads[1] = Some(dkv);
            }
            Op::GlobalAvgPool => {
                input_grads[0] = Some(global_avg_pool_backward(&dy, x(0).shape()));
            }
            Op::GlobalMaxPool => {
                let Cache::GlobalMax(arg) = &tape.caches[id] else {
                    return Err(missing(node));
                };
                input_grads[0] = Some(global_max_pool_backward(arg, &dy, x(0).shape()));
            }
            Op::BroadcastMul | Op::BroadcastAdd => {
                let kind = match node.op {
                    Op::BroadcastMul => BroadcastKind::Mul,
                    _ => BroadcastKind::Add,
                };
                let (da, db) = broadcast_backward(kind, x(0), x(1), &dy, (want(0), want(1)))?;
                input_grads[0] = da;
                input_grads[1] = db;
            }
            Op::MaxPool2d { .. } => {
                let Cache::MaxPool(arg) = &tape.caches[id] else {
                    return Err(missing(node));
                };
                input_grads[0] = Some(layers::max_pool_backward(arg, &dy, x(0).shape()));
            }
            Op::ChannelMax => {
                let Cache::ChannelMax(arg) = &tape.caches[id] else {
                    return Err(missing(node));
                };
                input_grads[0] = Some(channel_max_backward(arg, &dy, x(0).shape()));
            }
            &Op::ZeroPad2d { left, top, .. } => {
                input_grads[0] = Some(zero_pad2d_backward(&dy, x(0).shape(), left, top));
            }
            Op::OptimalTransport(_) => return Err(inference_only(node)),
        }
        params.per_node[id] = slot_grads;
        for (k, g) in input_grads.into_iter().enumerate() {
            if let Some(g) = g {
                if want(k) {
                    accumulate(&mut grads[node.inputs[k]], g);
                }
            }
        }
    }
    let inputs = graph.inputs.iter().map(|&i| grads[i].take()).collect();
    Ok(Backward { params, inputs })
}

/// The error for an op that has no backward (SuperGlue's optimal transport).
fn inference_only(node: &crate::nn::graph::Node) -> Error {
    Error::Invalid(format!(
        "{} '{}' is inference-only: it has no backward, so a graph holding it cannot be trained",
        node.op.kind(),
        node.name
    ))
}

fn missing(node: &crate::nn::graph::Node) -> Error {
    Error::Invalid(format!(
        "{} '{}': tape lacks the state its backward needs",
        node.op.kind(),
        node.name
    ))
}

/// `(weight, bias)` gradient slices of a conv node, `None` when not tracked (frozen).
fn split_slots(slots: &mut [Vec<f32>]) -> (Option<&mut [f32]>, Option<&mut [f32]>) {
    match slots {
        [w, b, ..] => (Some(w.as_mut_slice()), Some(b.as_mut_slice())),
        [w] => (Some(w.as_mut_slice()), None),
        [] => (None, None),
    }
}

/// Gradient through a conv's fused epilogue.
fn through_epilogue(act: Activation, cache: &Cache, y: &Tensor, dy: Tensor) -> Tensor {
    match cache {
        Cache::PreActivation(pre) => layers::activation_backward(act, pre, y, dy),
        _ => dy,
    }
}

fn accumulate(slot: &mut Option<Tensor>, g: Tensor) {
    match slot {
        Some(acc) => layers::add_assign(acc, &g),
        None => *slot = Some(g),
    }
}
