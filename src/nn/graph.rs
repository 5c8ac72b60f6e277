//! The model graph: the one description of a network that inference (both backends) and
//! training share.
//!
//! A [`Graph`] is a list of [`Node`]s in topological order; each node applies an [`Op`] to the
//! outputs of earlier nodes. Parametric ops carry their weights. Model builders (`nn::models`)
//! emit the training-time form (conv → BatchNorm → activation as separate nodes); compiling for
//! inference runs [`Graph::fold_for_inference`], which folds BatchNorm into the preceding conv,
//! fuses activations into the conv epilogue and drops dropout.

use crate::error::{Error, Result};
use crate::tensor::{Shape, Tensor};

/// Index of a node in its graph.
pub type NodeId = usize;

/// Point-wise activation, used on its own or fused into a conv epilogue.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    /// Identity.
    None,
    /// `max(x, 0)`.
    Relu,
    /// `x` for `x ≥ 0`, `α·x` otherwise.
    LeakyRelu(f32),
    /// `1 / (1 + e^{−x})`.
    Sigmoid,
}

impl Activation {
    /// Applies the activation to one value.
    #[inline]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::None => x,
            Activation::Relu => x.max(0.0),
            Activation::LeakyRelu(a) => {
                if x >= 0.0 {
                    x
                } else {
                    a * x
                }
            }
            Activation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
        }
    }
}

/// 2-D convolution with PyTorch semantics (cross-correlation, zero padding).
///
/// `weight` has shape `[out_ch, in_ch / groups, kh, kw]`; `groups == in_ch == out_ch` is a
/// depthwise conv, `kh == kw == 1` a pointwise one.
#[derive(Clone, Debug, PartialEq)]
pub struct Conv2d {
    pub weight: Tensor,
    pub bias: Option<Vec<f32>>,
    pub stride: usize,
    pub padding: usize,
    pub groups: usize,
    /// Fused epilogue (set by [`Graph::fold_for_inference`], or directly by hand-built graphs).
    pub activation: Activation,
}

impl Conv2d {
    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.weight.shape()[0]
    }
    /// Input channels (`groups · weight.shape[1]`).
    pub fn in_channels(&self) -> usize {
        self.weight.shape()[1] * self.groups
    }
    /// Kernel `(kh, kw)`.
    pub fn kernel(&self) -> (usize, usize) {
        (self.weight.shape()[2], self.weight.shape()[3])
    }
    /// Output spatial size for an `h×w` input, or an error when the kernel does not fit.
    pub fn output_hw(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        let (kh, kw) = self.kernel();
        let (ph, pw) = (h + 2 * self.padding, w + 2 * self.padding);
        if ph < kh || pw < kw || self.stride == 0 {
            return Err(Error::Shape(format!(
                "conv2d: {kh}×{kw} kernel (padding {}, stride {}) does not fit a {h}×{w} input",
                self.padding, self.stride
            )));
        }
        Ok(((ph - kh) / self.stride + 1, (pw - kw) / self.stride + 1))
    }
}

/// Transposed 2-D convolution with PyTorch semantics (`nn.ConvTranspose2d`, groups = 1).
///
/// `weight` has shape `[in_ch, out_ch, kh, kw]`; output size is
/// `(h − 1)·stride − 2·padding + kh + output_padding`.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvTranspose2d {
    pub weight: Tensor,
    pub bias: Option<Vec<f32>>,
    pub stride: usize,
    pub padding: usize,
    pub output_padding: usize,
    pub activation: Activation,
}

impl ConvTranspose2d {
    /// Output spatial size for an `h×w` input.
    pub fn output_hw(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        let [_, _, kh, kw] = self.weight.shape();
        let oh = ((h - 1) * self.stride + kh + self.output_padding).checked_sub(2 * self.padding);
        let ow = ((w - 1) * self.stride + kw + self.output_padding).checked_sub(2 * self.padding);
        match (oh, ow) {
            (Some(oh), Some(ow)) if oh > 0 && ow > 0 => Ok((oh, ow)),
            _ => Err(Error::Shape(format!(
                "conv_transpose2d: padding {} too large for a {h}×{w} input",
                self.padding
            ))),
        }
    }
}

/// BatchNorm2d parameters (eval mode uses the running statistics).
#[derive(Clone, Debug, PartialEq)]
pub struct BatchNorm {
    pub gamma: Vec<f32>,
    pub beta: Vec<f32>,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
    pub eps: f32,
    pub momentum: f32,
}

impl BatchNorm {
    /// Per-channel `(scale, shift)` of the eval-mode affine map `y = scale·x + shift`.
    pub fn affine(&self) -> Vec<(f32, f32)> {
        (0..self.gamma.len())
            .map(|c| {
                let s = self.gamma[c] / (self.running_var[c] + self.eps).sqrt();
                (s, self.beta[c] - s * self.running_mean[c])
            })
            .collect()
    }
}

/// Interpolation mode of [`Op::Resize`] (PyTorch `F.interpolate`, `align_corners=False`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResizeMode {
    /// `src = floor(dst · in / out)` (PyTorch's `nearest`).
    Nearest,
    /// Half-pixel centres, `src = (dst + 0.5)·in/out − 0.5`, clamped at 0.
    Bilinear,
}

/// Target spatial size of a resize.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SizeRef {
    /// An explicit `(h, w)`.
    Fixed(usize, usize),
    /// The spatial size of another node's output (e.g. the network input).
    Like(NodeId),
    /// Integer upscaling factor.
    Scale(usize),
}

/// One operation of the graph.
#[derive(Clone, Debug, PartialEq)]
pub enum Op {
    /// A graph input with a fixed channel count; batch and spatial size are set at compile time.
    Input { channels: usize },
    /// Convolution (see [`Conv2d`]).
    Conv2d(Conv2d),
    /// Transposed convolution (see [`ConvTranspose2d`]).
    ConvTranspose2d(ConvTranspose2d),
    /// BatchNorm2d; folded into the preceding conv for inference.
    BatchNorm(BatchNorm),
    /// Point-wise activation.
    Activation(Activation),
    /// `y = scale·x + shift` on every element (input normalisation such as [0,255] → [−1,1]).
    Affine { scale: f32, shift: f32 },
    /// 2×2 max-pool with stride 2 (odd trailing row/column dropped, as PyTorch).
    MaxPool2x2,
    /// Spatial resize.
    Resize { mode: ResizeMode, size: SizeRef },
    /// Channel concatenation of all inputs (same n, h, w).
    Concat,
    /// Element-wise sum of two inputs of equal shape.
    Add,
    /// Softmax over the channel dimension.
    Softmax,
    /// Inverted dropout with keep probability `keep`; identity at inference.
    Dropout { keep: f32 },
}

impl Op {
    /// Short op name for messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Op::Input { .. } => "input",
            Op::Conv2d(_) => "conv2d",
            Op::ConvTranspose2d(_) => "conv_transpose2d",
            Op::BatchNorm(_) => "batch_norm",
            Op::Activation(_) => "activation",
            Op::Affine { .. } => "affine",
            Op::MaxPool2x2 => "max_pool2x2",
            Op::Resize { .. } => "resize",
            Op::Concat => "concat",
            Op::Add => "add",
            Op::Softmax => "softmax",
            Op::Dropout { .. } => "dropout",
        }
    }
}

/// A node: an op applied to earlier nodes' outputs, with the PyTorch module path of its
/// parameters (e.g. `enc_t.0.conv`) as its name.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    pub op: Op,
    pub inputs: Vec<NodeId>,
    pub name: String,
}

/// A network: nodes in topological order, its inputs and its outputs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Graph {
    pub nodes: Vec<Node>,
    pub inputs: Vec<NodeId>,
    pub outputs: Vec<NodeId>,
}

impl Graph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a graph input with `channels` channels.
    pub fn input(&mut self, name: &str, channels: usize) -> NodeId {
        let id = self.push(name, Op::Input { channels }, vec![]);
        self.inputs.push(id);
        id
    }

    /// Appends `op` applied to `inputs` and returns its id.
    pub fn push(&mut self, name: &str, op: Op, inputs: Vec<NodeId>) -> NodeId {
        self.nodes.push(Node {
            op,
            inputs,
            name: name.to_string(),
        });
        self.nodes.len() - 1
    }

    /// Marks `id` as a graph output.
    pub fn output(&mut self, id: NodeId) {
        self.outputs.push(id);
    }

    /// Number of learnable parameters (conv weights and biases, BatchNorm γ and β).
    pub fn parameter_count(&self) -> usize {
        self.nodes
            .iter()
            .map(|n| match &n.op {
                Op::Conv2d(c) => c.weight.len() + c.bias.as_ref().map_or(0, Vec::len),
                Op::ConvTranspose2d(c) => c.weight.len() + c.bias.as_ref().map_or(0, Vec::len),
                Op::BatchNorm(b) => 2 * b.gamma.len(),
                _ => 0,
            })
            .sum()
    }

    /// Multiply-accumulate-based FLOPs (2 per MAC) of the convolutions for the given inputs.
    pub fn flops(&self, input_shapes: &[Shape]) -> Result<u64> {
        let shapes = self.infer_shapes(input_shapes)?;
        Ok(self
            .nodes
            .iter()
            .enumerate()
            .map(|(i, n)| match &n.op {
                Op::Conv2d(c) => {
                    let [b, oc, oh, ow] = shapes[i];
                    let [_, icg, kh, kw] = c.weight.shape();
                    2 * (b * oc * oh * ow * icg * kh * kw) as u64
                }
                Op::ConvTranspose2d(c) => {
                    let [b, _, ih, iw] = shapes[n.inputs[0]];
                    let [ic, oc, kh, kw] = c.weight.shape();
                    2 * (b * ic * ih * iw * oc * kh * kw) as u64
                }
                _ => 0,
            })
            .sum())
    }

    /// Output shape of every node for the given input shapes, checking every op's constraints.
    pub fn infer_shapes(&self, input_shapes: &[Shape]) -> Result<Vec<Shape>> {
        if input_shapes.len() != self.inputs.len() {
            return Err(Error::Shape(format!(
                "graph has {} inputs, {} shapes given",
                self.inputs.len(),
                input_shapes.len()
            )));
        }
        let mut shapes: Vec<Shape> = Vec::with_capacity(self.nodes.len());
        for (id, node) in self.nodes.iter().enumerate() {
            for &i in &node.inputs {
                if i >= id {
                    return Err(Error::Invalid(format!(
                        "node {id} ('{}') reads node {i}, which is not earlier",
                        node.name
                    )));
                }
            }
            let ins: Vec<Shape> = node.inputs.iter().map(|&i| shapes[i]).collect();
            let err =
                |msg: String| Error::Shape(format!("{} '{}': {msg}", node.op.kind(), node.name));
            let arity = |k: usize| -> Result<()> {
                if ins.len() == k {
                    Ok(())
                } else {
                    Err(err(format!("expects {k} input(s), has {}", ins.len())))
                }
            };
            let shape = match &node.op {
                Op::Input { channels } => {
                    let pos = self
                        .inputs
                        .iter()
                        .position(|&x| x == id)
                        .ok_or_else(|| err("input node not listed in graph inputs".into()))?;
                    let s = input_shapes[pos];
                    if s[1] != *channels {
                        return Err(err(format!(
                            "expects {channels} channels, input has shape {s:?}"
                        )));
                    }
                    s
                }
                Op::Conv2d(c) => {
                    arity(1)?;
                    let [n, ch, h, w] = ins[0];
                    if c.groups == 0 || ch != c.in_channels() || c.out_channels() % c.groups != 0 {
                        return Err(err(format!(
                            "weight {:?} with groups {} does not fit input {:?}",
                            c.weight.shape(),
                            c.groups,
                            ins[0]
                        )));
                    }
                    if let Some(b) = &c.bias {
                        if b.len() != c.out_channels() {
                            return Err(err(format!(
                                "bias has {} values for {} output channels",
                                b.len(),
                                c.out_channels()
                            )));
                        }
                    }
                    let (oh, ow) = c.output_hw(h, w).map_err(|e| err(e.to_string()))?;
                    [n, c.out_channels(), oh, ow]
                }
                Op::ConvTranspose2d(c) => {
                    arity(1)?;
                    let [n, ch, h, w] = ins[0];
                    let [ic, oc, _, _] = c.weight.shape();
                    if ch != ic {
                        return Err(err(format!(
                            "weight {:?} does not fit input {:?}",
                            c.weight.shape(),
                            ins[0]
                        )));
                    }
                    let (oh, ow) = c.output_hw(h, w).map_err(|e| err(e.to_string()))?;
                    [n, oc, oh, ow]
                }
                Op::BatchNorm(b) => {
                    arity(1)?;
                    if b.gamma.len() != ins[0][1] {
                        return Err(err(format!(
                            "{} channels of statistics for input {:?}",
                            b.gamma.len(),
                            ins[0]
                        )));
                    }
                    ins[0]
                }
                Op::Activation(_) | Op::Affine { .. } | Op::Softmax | Op::Dropout { .. } => {
                    arity(1)?;
                    ins[0]
                }
                Op::MaxPool2x2 => {
                    arity(1)?;
                    let [n, c, h, w] = ins[0];
                    if h < 2 || w < 2 {
                        return Err(err(format!("input {:?} smaller than 2×2", ins[0])));
                    }
                    [n, c, h / 2, w / 2]
                }
                Op::Resize { size, .. } => {
                    arity(1)?;
                    let [n, c, h, w] = ins[0];
                    let (oh, ow) = match *size {
                        SizeRef::Fixed(oh, ow) => (oh, ow),
                        SizeRef::Like(other) => {
                            let s = shapes.get(other).ok_or_else(|| {
                                err(format!(
                                    "size taken from node {other}, which is not earlier"
                                ))
                            })?;
                            (s[2], s[3])
                        }
                        SizeRef::Scale(f) => (h * f, w * f),
                    };
                    if oh == 0 || ow == 0 {
                        return Err(err("zero-sized target".into()));
                    }
                    [n, c, oh, ow]
                }
                Op::Concat => {
                    if ins.is_empty() {
                        return Err(err("no inputs".into()));
                    }
                    let [n, _, h, w] = ins[0];
                    if ins.iter().any(|s| s[0] != n || s[2] != h || s[3] != w) {
                        return Err(err(format!("inputs differ in n/h/w: {ins:?}")));
                    }
                    [n, ins.iter().map(|s| s[1]).sum(), h, w]
                }
                Op::Add => {
                    arity(2)?;
                    if ins[0] != ins[1] {
                        return Err(err(format!("shapes differ: {:?} vs {:?}", ins[0], ins[1])));
                    }
                    ins[0]
                }
            };
            if shape.contains(&0) {
                return Err(err(format!("zero-sized tensor {shape:?}")));
            }
            shapes.push(shape);
        }
        Ok(shapes)
    }

    /// The inference form of the graph: BatchNorm folded into the conv before it (Eq.
    /// `w' = w·γ/√(σ²+ε)`, `b' = (b − μ)·γ/√(σ²+ε) + β`), activations fused into the conv
    /// epilogue when the conv output has no other reader, dropout removed. Node ids change;
    /// inputs and outputs are remapped.
    pub fn fold_for_inference(&self) -> Graph {
        let readers = self.reader_counts();
        let mut out = Graph::new();
        // map[old] = new id that now produces old's value.
        let mut map: Vec<NodeId> = Vec::with_capacity(self.nodes.len());
        for (id, node) in self.nodes.iter().enumerate() {
            let inputs: Vec<NodeId> = node.inputs.iter().map(|&i| map[i]).collect();
            let src = inputs.first().copied();
            let fusable = |out: &Graph, s: NodeId, old_src: NodeId| {
                readers[old_src] == 1
                    && !self.outputs.contains(&old_src)
                    && matches!(&out.nodes[s].op, Op::Conv2d(c) if c.activation == Activation::None)
            };
            let new_id = match &node.op {
                Op::Dropout { .. } => inputs[0],
                Op::BatchNorm(bn) if fusable(&out, src.unwrap(), node.inputs[0]) => {
                    let s = src.unwrap();
                    if let Op::Conv2d(c) = &mut out.nodes[s].op {
                        fold_bn_into_conv(c, bn);
                    }
                    s
                }
                Op::Activation(a) if fusable(&out, src.unwrap(), node.inputs[0]) => {
                    let s = src.unwrap();
                    if let Op::Conv2d(c) = &mut out.nodes[s].op {
                        c.activation = *a;
                    }
                    s
                }
                Op::Input { .. } => {
                    let nid = out.push(&node.name, node.op.clone(), inputs);
                    out.inputs.push(nid);
                    nid
                }
                Op::Resize {
                    mode,
                    size: SizeRef::Like(other),
                } => out.push(
                    &node.name,
                    Op::Resize {
                        mode: *mode,
                        size: SizeRef::Like(map[*other]),
                    },
                    inputs,
                ),
                _ => out.push(&node.name, node.op.clone(), inputs),
            };
            map.push(new_id);
            let _ = id;
        }
        out.outputs = self.outputs.iter().map(|&o| map[o]).collect();
        out
    }

    /// How many nodes read each node's output (resize-size references excluded).
    fn reader_counts(&self) -> Vec<usize> {
        let mut counts = vec![0; self.nodes.len()];
        for n in &self.nodes {
            for &i in &n.inputs {
                counts[i] += 1;
            }
        }
        counts
    }
}

/// Folds eval-mode BatchNorm into a conv's weights and bias.
fn fold_bn_into_conv(conv: &mut Conv2d, bn: &BatchNorm) {
    let affine = bn.affine();
    let oc = conv.out_channels();
    let per_out = conv.weight.len() / oc;
    let w = conv.weight.data_mut();
    let mut bias = conv.bias.take().unwrap_or_else(|| vec![0.0; oc]);
    for (o, &(s, t)) in affine.iter().enumerate() {
        for v in &mut w[o * per_out..(o + 1) * per_out] {
            *v *= s;
        }
        bias[o] = bias[o] * s + t;
    }
    conv.bias = Some(bias);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn conv(oc: usize, ic: usize, k: usize, stride: usize, pad: usize) -> Op {
        Op::Conv2d(Conv2d {
            weight: Tensor::random([oc, ic, k, k], 3, -1.0, 1.0),
            bias: None,
            stride,
            padding: pad,
            groups: 1,
            activation: Activation::None,
        })
    }

    #[test]
    fn shapes_follow_pytorch_formulas() {
        let mut g = Graph::new();
        let x = g.input("x", 3);
        let c = g.push("c", conv(8, 3, 5, 2, 2), vec![x]);
        let p = g.push("p", Op::MaxPool2x2, vec![c]);
        let r = g.push(
            "r",
            Op::Resize {
                mode: ResizeMode::Nearest,
                size: SizeRef::Like(x),
            },
            vec![p],
        );
        g.output(r);
        let s = g.infer_shapes(&[[2, 3, 17, 23]]).unwrap();
        assert_eq!(s[c], [2, 8, 9, 12]);
        assert_eq!(s[p], [2, 8, 4, 6]);
        assert_eq!(s[r], [2, 8, 17, 23]);
        assert!(g.infer_shapes(&[[2, 4, 17, 23]]).is_err());
        assert!(g.infer_shapes(&[[1, 3, 1, 1]]).is_err());
    }

    #[test]
    fn folding_removes_bn_activation_and_dropout() {
        let mut g = Graph::new();
        let x = g.input("x", 2);
        let c = g.push("c", conv(4, 2, 3, 1, 1), vec![x]);
        let b = g.push(
            "bn",
            Op::BatchNorm(BatchNorm {
                gamma: vec![1.5, 0.5, 2.0, 1.0],
                beta: vec![0.1, -0.2, 0.3, 0.0],
                running_mean: vec![0.5, -0.5, 0.0, 1.0],
                running_var: vec![2.0, 0.5, 1.0, 4.0],
                eps: 1e-5,
                momentum: 0.1,
            }),
            vec![c],
        );
        let a = g.push("a", Op::Activation(Activation::LeakyRelu(0.2)), vec![b]);
        let d = g.push("d", Op::Dropout { keep: 0.8 }, vec![a]);
        g.output(d);
        let f = g.fold_for_inference();
        assert_eq!(f.nodes.len(), 2);
        match &f.nodes[1].op {
            Op::Conv2d(c) => {
                assert_eq!(c.activation, Activation::LeakyRelu(0.2));
                let s0 = 1.5 / (2.0f32 + 1e-5).sqrt();
                assert!((c.bias.as_ref().unwrap()[0] - (0.1 - s0 * 0.5)).abs() < 1e-6);
            }
            other => panic!("expected conv, got {other:?}"),
        }
        assert_eq!(f.outputs, vec![1]);
        assert_eq!(g.parameter_count(), 4 * 2 * 9 + 8);
    }
}
