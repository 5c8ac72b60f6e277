//! [`CpuPlan`]: a graph compiled for the CPU backend and fixed input shapes.
//!
//! Compilation validates the graph and its shapes ([`Graph::infer_shapes`]), folds it for
//! inference (BatchNorm into convs, activations into conv epilogues, dropout removed), and
//! assigns each node's output to a buffer slot with the shared liveness pass
//! ([`Liveness`]): a slot is returned to the free list after the
//! last node that reads it, and later nodes reuse free slots (best fit, grown at compile time).
//! Every slot and the convolution scratch are allocated once, at compile time. Graph outputs
//! are computed straight into the tensors `run` returns (no copy out of a slot), and graph
//! inputs are read in place.

use super::channel_max;
use super::conv::{self, ConvScratch};
use super::gating;
use super::ops;
use super::optimal_transport;
use super::pool;
use super::transformer;
use super::zero_pad;
use crate::backend::Plan;
use crate::error::{Error, Result};
use crate::nn::graph::{Graph, Op};
use crate::nn::liveness::Liveness;
use crate::tensor::{Shape, Tensor};

/// A compiled graph for the CPU backend.
#[derive(Debug)]
pub struct CpuPlan {
    graph: Graph,
    shapes: Vec<Shape>,
    input_shapes: Vec<Shape>,
    output_shapes: Vec<Shape>,
    /// Where each node's output lives.
    storage: Vec<Storage>,
    /// Number of distinct computed graph-output nodes.
    fresh_count: usize,
    buffers: Vec<Vec<f32>>,
    scratch: ConvScratch,
    /// For a pointwise conv fused with the depthwise conv feeding it (`conv::separable_into`):
    /// that depthwise node, which is then never run on its own.
    fused_depthwise: Vec<Option<usize>>,
}

/// Where a node's value lives during a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Storage {
    /// Graph input `k`, read in place from the caller's tensor.
    Input(usize),
    /// Intermediate buffer slot `s`, shared over time with other nodes.
    Slot(usize),
    /// Graph output: a fresh buffer per run (index `j`), handed to the caller.
    Output(usize),
}

impl CpuPlan {
    /// Compiles `graph` (training or inference form) for inputs of exactly `input_shapes`.
    pub fn new(graph: &Graph, input_shapes: &[Shape]) -> Result<Self> {
        // The training form is checked first, so a malformed graph is refused before folding.
        graph.infer_shapes(input_shapes)?;
        let graph = graph.fold_for_inference()?;
        let shapes = graph.infer_shapes(input_shapes)?;
        let n = graph.nodes.len();
        let fused_depthwise = separable_pairs(&graph);
        let absorbed: Vec<bool> = (0..n).map(|i| fused_depthwise.contains(&Some(i))).collect();
        // What node `id` reads: its inputs, and a fused depthwise node's input.
        let reads = |id: usize| -> Vec<usize> {
            let mut r = graph.nodes[id].inputs.clone();
            r.extend(fused_depthwise[id].map(|d| graph.nodes[d].inputs[0]));
            r
        };
        let liveness = Liveness::with_reads(&graph, false, reads);
        let mut storage: Vec<Storage> = Vec::with_capacity(n);
        let mut fresh_count = 0;
        let mut sizes: Vec<usize> = Vec::new();
        let mut free: Vec<usize> = Vec::new();
        for (id, node) in graph.nodes.iter().enumerate() {
            if matches!(node.op, Op::Input { .. }) {
                let k = graph.inputs.iter().position(|&i| i == id).ok_or_else(|| {
                    Error::Invalid(format!("input node {id} '{}' not a graph input", node.name))
                })?;
                storage.push(Storage::Input(k));
            } else if graph.outputs.contains(&id) {
                storage.push(Storage::Output(fresh_count));
                fresh_count += 1;
            } else {
                // An absorbed depthwise node is never written: its slot needs no room.
                let need: usize = if absorbed[id] {
                    0
                } else {
                    shapes[id].iter().product()
                };
                // Best fit: the smallest free slot that is large enough, else the largest.
                let pick = free
                    .iter()
                    .enumerate()
                    .filter(|&(_, &s)| sizes[s] >= need)
                    .min_by_key(|&(_, &s)| sizes[s])
                    .or_else(|| free.iter().enumerate().max_by_key(|&(_, &s)| sizes[s]))
                    .map(|(k, _)| k);
                let s = match pick {
                    Some(k) => free.swap_remove(k),
                    None => {
                        sizes.push(0);
                        sizes.len() - 1
                    }
                };
                sizes[s] = sizes[s].max(need);
                storage.push(Storage::Slot(s));
            }
            // Release the slots whose last reader is this node (and dead values at once).
            for &j in liveness.released_after(id) {
                if let Storage::Slot(s) = storage[j] {
                    free.push(s);
                }
            }
        }
        let buffers = sizes.iter().map(|&s| vec![0.0f32; s]).collect();
        let mut scratch = ConvScratch::new();
        for (id, node) in graph.nodes.iter().enumerate() {
            let xs = node.inputs.first().map(|&i| shapes[i]);
            match (&node.op, xs) {
                (Op::Conv2d(pw), Some(_)) if fused_depthwise[id].is_some() => {
                    let d = &graph.nodes[fused_depthwise[id].unwrap_or_default()];
                    if let Op::Conv2d(dw) = &d.op {
                        scratch.reserve_separable(shapes[d.inputs[0]], dw, pw);
                    }
                }
                (Op::Conv2d(c) | Op::Linear(c), Some(xs)) => scratch.reserve_conv2d(xs, c),
                (Op::ConvTranspose2d(c), Some(xs)) => scratch.reserve_conv_transpose2d(xs, c),
                _ => {}
            }
        }
        let output_shapes = graph.outputs.iter().map(|&o| shapes[o]).collect();
        Ok(Self {
            input_shapes: input_shapes.to_vec(),
            output_shapes,
            graph,
            shapes,
            storage,
            fresh_count,
            buffers,
            scratch,
            fused_depthwise,
        })
    }

    /// The folded (inference-form) graph the plan runs.
    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    /// Number of intermediate buffers (fewer than nodes when liveness lets them be reused).
    pub fn buffer_count(&self) -> usize {
        self.buffers.len()
    }

    /// Total `f32`s held by the intermediate buffers.
    pub fn buffer_floats(&self) -> usize {
        self.buffers.iter().map(Vec::len).sum()
    }

    /// Total `f32`s held by the convolution scratch (im2col) buffers.
    pub fn scratch_floats(&self) -> usize {
        self.scratch.capacity()
    }
}

/// For each node, the depthwise conv it absorbs: a pointwise conv whose only input is a
/// depthwise conv read by nothing else and not a graph output ([`conv::separable_pair`]).
fn separable_pairs(graph: &Graph) -> Vec<Option<usize>> {
    let readers = graph.reader_counts();
    graph
        .nodes
        .iter()
        .map(|node| match (&node.op, node.inputs.as_slice()) {
            (Op::Conv2d(pw), &[d]) => match &graph.nodes[d].op {
                Op::Conv2d(dw)
                    if readers[d] == 1
                        && !graph.outputs.contains(&d)
                        && conv::separable_pair(dw, pw) =>
                {
                    Some(d)
                }
                _ => None,
            },
            _ => None,
        })
        .collect()
}

impl Plan for CpuPlan {
    fn input_shapes(&self) -> &[Shape] {
        &self.input_shapes
    }

    fn output_shapes(&self) -> &[Shape] {
        &self.output_shapes
    }

    fn run(&mut self, inputs: &[&Tensor]) -> Result<Vec<Tensor>> {
        if inputs.len() != self.input_shapes.len() {
            return Err(Error::Shape(format!(
                "plan run: {} inputs given, the plan was compiled for {} ({:?})",
                inputs.len(),
                self.input_shapes.len(),
                self.input_shapes
            )));
        }
        for (k, (t, &want)) in inputs.iter().zip(&self.input_shapes).enumerate() {
            if t.shape() != want {
                let name = &self.graph.nodes[self.graph.inputs[k]].name;
                return Err(Error::Shape(format!(
                    "plan run: input {k} ('{name}') has shape {:?}, the plan was compiled for {want:?}",
                    t.shape()
                )));
            }
        }
        let mut scratch = std::mem::take(&mut self.scratch);
        let mut fresh: Vec<Vec<f32>> = Vec::with_capacity(self.fresh_count);
        for id in 0..self.graph.nodes.len() {
            if self.fused_depthwise.contains(&Some(id)) {
                continue;
            }
            let len: usize = self.shapes[id].iter().product();
            match self.storage[id] {
                Storage::Input(_) => {}
                Storage::Slot(s) => {
                    // The slot is taken out so the node can read the other slots meanwhile;
                    // liveness guarantees it is none of the node's inputs.
                    let mut out = std::mem::take(&mut self.buffers[s]);
                    self.exec(id, inputs, &fresh, &mut out[..len], &mut scratch);
                    self.buffers[s] = out;
                }
                Storage::Output(j) => {
                    debug_assert_eq!(j, fresh.len());
                    let mut out = vec![0.0f32; len];
                    self.exec(id, inputs, &fresh, &mut out, &mut scratch);
                    fresh.push(out);
                }
            }
        }
        self.scratch = scratch;
        let mut fresh: Vec<Option<Vec<f32>>> = fresh.into_iter().map(Some).collect();
        let mut result = Vec::with_capacity(self.graph.outputs.len());
        for &o in &self.graph.outputs {
            let data = match self.storage[o] {
                Storage::Output(j) => match fresh[j].take() {
                    Some(v) => v,
                    // The same node listed twice among the outputs.
                    None => result
                        .iter()
                        .zip(&self.graph.outputs)
                        .find(|&(_, &prev)| prev == o)
                        .map(|(t, _): (&Tensor, _)| t.data().to_vec())
                        .expect("an earlier output holds this node"),
                },
                _ => self.value(o, inputs, &[]).to_vec(),
            };
            result.push(Tensor::new(self.shapes[o], data)?);
        }
        Ok(result)
    }
}

impl CpuPlan {
    /// The current value of node `id` (a graph input or an intermediate buffer).
    fn value<'a>(&'a self, id: usize, inputs: &[&'a Tensor], fresh: &'a [Vec<f32>]) -> &'a [f32] {
        let len: usize = self.shapes[id].iter().product();
        match self.storage[id] {
            Storage::Input(k) => inputs[k].data(),
            Storage::Slot(s) => &self.buffers[s][..len],
            Storage::Output(j) => &fresh[j],
        }
    }

    /// Runs node `id` into `out` (its output buffer, taken out of `self.buffers`).
    fn exec(
        &self,
        id: usize,
        inputs: &[&Tensor],
        fresh: &[Vec<f32>],
        out: &mut [f32],
        scratch: &mut ConvScratch,
    ) {
        let value = |i: usize| self.value(i, inputs, fresh);
        let node = &self.graph.nodes[id];
        let src = node.inputs.first().copied();
        let xs = src.map(|i| self.shapes[i]);
        match &node.op {
            Op::Input { .. } => {}
            Op::Conv2d(pw) if self.fused_depthwise[id].is_some() => {
                let d = &self.graph.nodes[self.fused_depthwise[id].unwrap_or_default()];
                if let Op::Conv2d(dw) = &d.op {
                    let x = d.inputs[0];
                    conv::separable_into(value(x), self.shapes[x], dw, pw, out, scratch);
                }
            }
            Op::Conv2d(c) => {
                let x = value(src.unwrap());
                conv::conv2d_into(x, xs.unwrap(), c, out, scratch);
            }
            Op::ConvTranspose2d(c) => {
                let x = value(src.unwrap());
                conv::conv_transpose2d_into(x, xs.unwrap(), c, out, scratch);
            }
            Op::BatchNorm(bn) => ops::batch_norm_into(value(src.unwrap()), xs.unwrap(), bn, out),
            Op::Activation(a) => ops::activation_into(value(src.unwrap()), *a, out),
            Op::Affine { scale, shift } => {
                ops::affine_into(value(src.unwrap()), *scale, *shift, out)
            }
            Op::MaxPool2x2 => ops::max_pool2x2_into(value(src.unwrap()), xs.unwrap(), out),
            Op::Resize { mode, .. } => {
                let os = self.shapes[id];
                ops::resize_into(value(src.unwrap()), xs.unwrap(), *mode, out, os)
            }
            Op::Concat => {
                let parts: Vec<(&[f32], Shape)> = node
                    .inputs
                    .iter()
                    .map(|&i| (value(i), self.shapes[i]))
                    .collect();
                ops::concat_into(&parts, out);
            }
            Op::Add => {
                let a = value(node.inputs[0]);
                let b = value(node.inputs[1]);
                ops::add_into(a, b, out);
            }
            Op::Softmax => ops::softmax_channels_into(value(src.unwrap()), xs.unwrap(), out),
            Op::Dropout { .. } => out.copy_from_slice(value(src.unwrap())),
            Op::Linear(c) => {
                let x = value(src.unwrap());
                conv::conv2d_into(x, xs.unwrap(), c, out, scratch);
            }
            Op::LayerNorm(ln) => {
                transformer::layer_norm_into(value(src.unwrap()), xs.unwrap(), ln, out)
            }
            Op::Gelu => transformer::gelu_into(value(src.unwrap()), out),
            Op::Attention { heads } => {
                let kv = node.inputs[1];
                let (qv, kvv) = (value(node.inputs[0]), value(kv));
                transformer::attention_into(qv, xs.unwrap(), kvv, self.shapes[kv], *heads, out)
            }
            Op::Slice { start, .. } => {
                transformer::slice_into(value(src.unwrap()), xs.unwrap(), *start, out)
            }
            Op::ChannelAttention { heads } => {
                let kv = node.inputs[1];
                let (qv, kvv) = (value(node.inputs[0]), value(kv));
                let kvs = self.shapes[kv];
                transformer::channel_attention_into(qv, xs.unwrap(), kvv, kvs, *heads, out)
            }
            Op::GlobalAvgPool => {
                gating::global_avg_pool_into(value(src.unwrap()), xs.unwrap(), out)
            }
            Op::GlobalMaxPool => {
                gating::global_max_pool_into(value(src.unwrap()), xs.unwrap(), out);
            }
            Op::BroadcastMul | Op::BroadcastAdd => {
                let kind = match node.op {
                    Op::BroadcastMul => gating::BroadcastKind::Mul,
                    _ => gating::BroadcastKind::Add,
                };
                let (a, b) = (node.inputs[0], node.inputs[1]);
                let (sa, sb) = (self.shapes[a], self.shapes[b]);
                gating::broadcast_into(kind, value(a), sa, value(b), sb, out, self.shapes[id]);
            }
            &Op::MaxPool2d {
                kernel,
                stride,
                padding,
            } => {
                let win = pool::PoolWindow {
                    kernel,
                    stride,
                    padding,
                };
                let (x, os) = (value(src.unwrap()), self.shapes[id]);
                pool::max_pool2d_into(x, xs.unwrap(), win, out, None, os);
            }
            Op::ChannelMax => {
                channel_max::channel_max_into(value(src.unwrap()), xs.unwrap(), out);
            }
            &Op::ZeroPad2d {
                left,
                right,
                top,
                bottom,
            } => {
                let pads = zero_pad::Pads {
                    left,
                    right,
                    top,
                    bottom,
                };
                zero_pad::zero_pad2d_into(value(src.unwrap()), xs.unwrap(), pads, out);
            }
            Op::OptimalTransport(ot) => {
                let (a, b) = (node.inputs[0], node.inputs[1]);
                let (sa, sb) = (self.shapes[a], self.shapes[b]);
                optimal_transport::optimal_transport_into(value(a), sa, value(b), sb, ot, out);
            }
        }
    }
}
