//! The model graph: the one description of a network that inference (both backends) and
//! training share.
//!
//! A [`Graph`] is a list of [`Node`]s in topological order; each node applies an [`Op`] to the
//! outputs of earlier nodes. Parametric ops carry their weights. Model builders (`nn::models`)
//! emit the training-time form (conv → BatchNorm → activation as separate nodes); compiling for
//! inference runs [`Graph::fold_for_inference`], which folds BatchNorm into the preceding conv,
//! fuses activations into the conv epilogue and drops dropout.

use crate::error::{Error, Result};
use crate::tensor::Shape;

pub use super::op::LayerNorm;
pub use super::op::OptimalTransport;
pub use super::op::{
    Activation, Arity, BatchNorm, Conv2d, ConvTranspose2d, NodeId, Op, ResizeMode, SizeRef, Slot,
    SlotMut, SlotRef, SlotRole,
};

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
            .flat_map(|n| n.op.learnable_slots())
            .map(|s| s.data.len())
            .sum()
    }

    /// FLOPs (2 per multiply-accumulate) of the convolutions for the given inputs; an error
    /// when the count does not fit 64 bits.
    pub fn flops(&self, input_shapes: &[Shape]) -> Result<u64> {
        let shapes = self.infer_shapes(input_shapes)?;
        self.nodes.iter().enumerate().try_fold(0u64, |acc, (i, n)| {
            let ins: Vec<Shape> = n.inputs.iter().map(|&k| shapes[k]).collect();
            n.op.flops(&ins, shapes[i])
                .and_then(|f| acc.checked_add(f))
                .ok_or_else(|| {
                    Error::Shape(format!(
                        "FLOP count of inputs {input_shapes:?} overflows 64 bits"
                    ))
                })
        })
    }

    /// Checks the graph's structure and every op's own parameters, without input shapes: each
    /// node reads only earlier nodes, with the op's arity; a size reference points at an
    /// earlier node; the graph inputs are exactly its input nodes; the outputs exist. Every
    /// consumer of a graph (folding, both backends, the trainer) runs this first.
    pub fn validate(&self) -> Result<()> {
        for (id, node) in self.nodes.iter().enumerate() {
            let err = |msg: String| {
                Error::Invalid(format!(
                    "node {id} ({} '{}'): {msg}",
                    node.op.kind(),
                    node.name
                ))
            };
            if let Some(&i) = node.inputs.iter().find(|&&i| i >= id) {
                return Err(err(format!("reads node {i}, which is not earlier")));
            }
            let n = node.inputs.len();
            match node.op.arity() {
                Arity::Exactly(k) if n != k => {
                    return Err(err(format!("expects {k} input(s), has {n}")))
                }
                Arity::AtLeastOne if n == 0 => return Err(err("has no inputs".into())),
                _ => {}
            }
            if let Op::Resize {
                size: SizeRef::Like(other),
                ..
            } = node.op
            {
                if other >= id {
                    return Err(err(format!(
                        "size taken from node {other}, which is not earlier"
                    )));
                }
            }
            let listed = self.inputs.contains(&id);
            match (&node.op, listed) {
                (Op::Input { .. }, false) => {
                    return Err(err("input node not listed in graph inputs".into()))
                }
                (Op::Input { .. }, true) | (_, false) => {}
                (_, true) => return Err(err("listed as a graph input but is not one".into())),
            }
            node.op.validate().map_err(err)?;
        }
        let mut seen = std::collections::HashSet::new();
        if let Some(&dup) = self.inputs.iter().find(|&&i| !seen.insert(i)) {
            return Err(Error::Invalid(format!(
                "graph input node {dup} listed twice"
            )));
        }
        if let Some(&o) = self.outputs.iter().find(|&&o| o >= self.nodes.len()) {
            return Err(Error::Invalid(format!(
                "graph output {o} does not exist ({} nodes)",
                self.nodes.len()
            )));
        }
        Ok(())
    }

    /// Output shape of every node for the given input shapes: [`Graph::validate`], then each
    /// op's shape rule ([`Op::output_shape`]).
    pub fn infer_shapes(&self, input_shapes: &[Shape]) -> Result<Vec<Shape>> {
        self.validate()?;
        if input_shapes.len() != self.inputs.len() {
            return Err(Error::Shape(format!(
                "graph has {} inputs, {} shapes given",
                self.inputs.len(),
                input_shapes.len()
            )));
        }
        let mut shapes: Vec<Shape> = Vec::with_capacity(self.nodes.len());
        for (id, node) in self.nodes.iter().enumerate() {
            let err =
                |msg: String| Error::Shape(format!("{} '{}': {msg}", node.op.kind(), node.name));
            let shape = match &node.op {
                Op::Input { channels } => {
                    let pos = self.inputs.iter().position(|&x| x == id).unwrap_or(0);
                    let s = input_shapes[pos];
                    if s[1] != *channels {
                        return Err(err(format!(
                            "expects {channels} channels, input has shape {s:?}"
                        )));
                    }
                    if s.contains(&0) {
                        return Err(err(format!("zero-sized input {s:?}")));
                    }
                    s
                }
                op => {
                    let ins: Vec<Shape> = node.inputs.iter().map(|&i| shapes[i]).collect();
                    let like = match op {
                        Op::Resize {
                            size: SizeRef::Like(other),
                            ..
                        } => Some(shapes[*other]),
                        _ => None,
                    };
                    op.output_shape(&ins, like).map_err(|e| match e {
                        Error::Shape(m) | Error::Invalid(m) => err(m),
                        other => other,
                    })?
                }
            };
            shapes.push(shape);
        }
        Ok(shapes)
    }

    /// The inference form of the graph: BatchNorm folded into the conv before it (eq.
    /// `w' = w·γ/√(σ²+ε)`, `b' = (b − μ)·γ/√(σ²+ε) + β`), activations fused into the conv
    /// epilogue when the conv output has no other reader, dropout removed, and nodes no graph
    /// output depends on ([`Graph::needed_nodes`]) dropped. Node ids change; inputs and outputs
    /// are remapped. Runs [`Graph::validate`] first; a BatchNorm whose channel count differs
    /// from its conv's is an error, not a partial fold.
    pub fn fold_for_inference(&self) -> Result<Graph> {
        self.validate()?;
        let needed = self.needed_nodes();
        // Readers among the needed nodes only: a conv whose other reader is dropped still
        // takes its activation.
        let mut readers = vec![0; self.nodes.len()];
        for (n, _) in self.nodes.iter().zip(&needed).filter(|(_, &k)| k) {
            for &i in &n.inputs {
                readers[i] += 1;
            }
        }
        let mut out = Graph::new();
        // map[old] = new id that now produces old's value (unused for a dropped node).
        let mut map: Vec<NodeId> = Vec::with_capacity(self.nodes.len());
        for (node, &needed) in self.nodes.iter().zip(&needed) {
            if !needed {
                map.push(NodeId::MAX);
                continue;
            }
            let inputs: Vec<NodeId> = node.inputs.iter().map(|&i| map[i]).collect();
            // The conv (in the folded graph) this node can merge into, if any.
            let fuse_target = match (&node.op, inputs.first()) {
                (Op::BatchNorm(_) | Op::Activation(_), Some(&s))
                    if readers[node.inputs[0]] == 1
                        && !self.outputs.contains(&node.inputs[0])
                        && matches!(&out.nodes[s].op,
                            Op::Conv2d(c) if c.activation == Activation::None) =>
                {
                    Some(s)
                }
                _ => None,
            };
            let new_id = match (&node.op, fuse_target) {
                (Op::Dropout { .. }, _) => inputs[0],
                (Op::BatchNorm(bn), Some(s)) => {
                    if let Op::Conv2d(c) = &mut out.nodes[s].op {
                        fold_bn_into_conv(c, bn).map_err(|m| {
                            Error::Invalid(format!("batch_norm '{}': {m}", node.name))
                        })?;
                    }
                    s
                }
                (Op::Activation(a), Some(s)) => {
                    if let Op::Conv2d(c) = &mut out.nodes[s].op {
                        c.activation = *a;
                    }
                    s
                }
                (Op::Input { .. }, _) => {
                    let nid = out.push(&node.name, node.op.clone(), inputs);
                    out.inputs.push(nid);
                    nid
                }
                (
                    Op::Resize {
                        mode,
                        size: SizeRef::Like(other),
                    },
                    _,
                ) => out.push(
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
        }
        out.outputs = self.outputs.iter().map(|&o| map[o]).collect();
        Ok(out)
    }

    /// Which nodes a graph output depends on, through inputs or a resize's size reference;
    /// graph inputs always count (their positions are part of the plan's signature).
    pub fn needed_nodes(&self) -> Vec<bool> {
        let mut needed = vec![false; self.nodes.len()];
        for &i in self.outputs.iter().chain(&self.inputs) {
            needed[i] = true;
        }
        for (id, node) in self.nodes.iter().enumerate().rev() {
            if !needed[id] {
                continue;
            }
            for &i in &node.inputs {
                needed[i] = true;
            }
            if let Op::Resize {
                size: SizeRef::Like(other),
                ..
            } = node.op
            {
                needed[other] = true;
            }
        }
        needed
    }

    /// How many nodes read each node's output (resize-size references excluded).
    pub fn reader_counts(&self) -> Vec<usize> {
        let mut counts = vec![0; self.nodes.len()];
        for n in &self.nodes {
            for &i in &n.inputs {
                counts[i] += 1;
            }
        }
        counts
    }
}

/// Folds eval-mode BatchNorm into a conv's weights and bias; the channel counts must agree.
fn fold_bn_into_conv(conv: &mut Conv2d, bn: &BatchNorm) -> std::result::Result<(), String> {
    let oc = conv.out_channels();
    if bn.channels() != oc {
        return Err(format!(
            "{} channels of statistics after a conv with {oc} output channels",
            bn.channels()
        ));
    }
    let affine = bn.affine();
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
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    fn conv(oc: usize, ic: usize, k: usize, stride: usize, pad: usize) -> Op {
        Op::Conv2d(Conv2d {
            weight: Tensor::random([oc, ic, k, k], 3, -1.0, 1.0),
            bias: None,
            stride,
            padding: pad,
            groups: 1,
            activation: Activation::None,
            dilation: 1,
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
        let f = g.fold_for_inference().unwrap();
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

    #[test]
    fn folding_drops_nodes_no_output_depends_on() {
        // WNet's half-resolution form has such a node: the full-resolution fusion add.
        let mut g = Graph::new();
        let x = g.input("x", 2);
        g.input("unused", 1);
        let c = g.push("c", conv(4, 2, 3, 1, 1), vec![x]);
        let dead = g.push("dead", Op::Add, vec![c, c]);
        g.push("dead_too", Op::MaxPool2x2, vec![dead]);
        let shape_only = g.push("shape_only", conv(3, 2, 1, 1, 0), vec![x]);
        let a = g.push("a", Op::Activation(Activation::Relu), vec![c]);
        let r = g.push(
            "r",
            Op::Resize {
                mode: ResizeMode::Nearest,
                size: SizeRef::Like(shape_only),
            },
            vec![a],
        );
        g.output(r);
        assert_eq!(
            g.needed_nodes(),
            [true, true, true, false, false, true, true, true]
        );
        let f = g.fold_for_inference().unwrap();
        let names: Vec<&str> = f.nodes.iter().map(|n| n.name.as_str()).collect();
        // The relu fuses into `c`: its dropped reader `dead` does not count.
        assert_eq!(names, ["x", "unused", "c", "shape_only", "r"]);
        assert!(matches!(&f.nodes[2].op, Op::Conv2d(c) if c.activation == Activation::Relu));
        assert_eq!(f.nodes[4].inputs, [2]);
        assert_eq!(f.inputs, [0, 1]);
        assert_eq!(f.outputs, [4]);
        let shapes = f.infer_shapes(&[[1, 2, 9, 7], [1, 1, 9, 7]]).unwrap();
        assert_eq!(shapes[4], [1, 4, 9, 7]);
    }

    fn bn(channels: usize) -> Op {
        Op::BatchNorm(BatchNorm::identity(channels))
    }

    #[test]
    fn a_node_reading_a_later_node_is_an_error_before_folding() {
        let mut g = Graph::new();
        let x = g.input("x", 2);
        let a = g.push("a", Op::Activation(Activation::Relu), vec![x + 2]);
        g.push("b", Op::Activation(Activation::Relu), vec![x]);
        g.output(a);
        let e = g.fold_for_inference().unwrap_err().to_string();
        assert!(e.contains("reads node 2, which is not earlier"), "{e}");
        assert!(g.infer_shapes(&[[1, 2, 4, 4]]).is_err());
    }

    #[test]
    fn batch_norm_of_another_width_than_its_conv_is_refused_whole() {
        for channels in [3, 5] {
            let mut g = Graph::new();
            let x = g.input("x", 2);
            let c = g.push("c", conv(4, 2, 3, 1, 1), vec![x]);
            let b = g.push("bn", bn(channels), vec![c]);
            g.output(b);
            let e = g.fold_for_inference().unwrap_err().to_string();
            assert!(
                e.contains(&format!(
                    "{channels} channels of statistics after a conv with 4"
                )),
                "{e}"
            );
            let e = g.infer_shapes(&[[1, 2, 6, 6]]).unwrap_err().to_string();
            assert!(e.contains("channels of statistics"), "{e}");
        }
    }

    #[test]
    fn validation_names_the_node_and_the_rule() {
        let mut g = Graph::new();
        let x = g.input("x", 2);
        let t = g.push(
            "up",
            Op::ConvTranspose2d(ConvTranspose2d {
                weight: Tensor::zeros([2, 3, 2, 2]),
                bias: Some(vec![0.0; 2]),
                stride: 2,
                padding: 0,
                output_padding: 0,
                activation: Activation::None,
            }),
            vec![x],
        );
        g.output(t);
        let e = g.validate().unwrap_err().to_string();
        assert!(
            e.contains("conv_transpose2d 'up'") && e.contains("bias has 2 values"),
            "{e}"
        );

        let mut g = Graph::new();
        let x = g.input("x", 2);
        let s = g.push("sum", Op::Add, vec![x]);
        g.output(s);
        let e = g.validate().unwrap_err().to_string();
        assert!(
            e.contains("add 'sum'") && e.contains("expects 2 input(s), has 1"),
            "{e}"
        );

        let mut g = Graph::new();
        let x = g.input("x", 2);
        g.output(x + 1);
        assert!(g
            .validate()
            .unwrap_err()
            .to_string()
            .contains("does not exist"));
    }
}
