//! A graph's structure as JSON (ops, attributes, parameter shapes and wiring; no values), so
//! that peer tools — the PyTorch training peer under `benches/` — rebuild exactly the network
//! the engine runs.

use super::graph::{Activation, Graph, Op, ResizeMode, SizeRef};
use serde_json::{json, Value};

fn activation(a: Activation) -> Value {
    match a {
        Activation::None => json!("none"),
        Activation::Relu => json!("relu"),
        Activation::LeakyRelu(s) => json!({ "leaky_relu": s }),
        Activation::Sigmoid => json!("sigmoid"),
        Activation::Tanh => json!("tanh"),
    }
}

fn op(op: &Op) -> Value {
    match op {
        Op::Input { channels } => json!({ "channels": channels }),
        Op::Conv2d(c) => json!({
            "weight": c.weight.shape(), "bias": c.bias.is_some(), "stride": c.stride,
            "padding": c.padding, "groups": c.groups, "activation": activation(c.activation),
            "dilation": c.dilation,
        }),
        Op::ConvTranspose2d(c) => json!({
            "weight": c.weight.shape(), "bias": c.bias.is_some(), "stride": c.stride,
            "padding": c.padding, "output_padding": c.output_padding,
            "activation": activation(c.activation),
        }),
        Op::BatchNorm(b) => {
            json!({ "channels": b.channels(), "eps": b.eps, "momentum": b.momentum })
        }
        Op::Activation(a) => json!({ "activation": activation(*a) }),
        Op::Affine { scale, shift } => json!({ "scale": scale, "shift": shift }),
        Op::Resize { mode, size } => json!({
            "mode": match mode {
                ResizeMode::Nearest => "nearest",
                ResizeMode::Bilinear => "bilinear",
                ResizeMode::BilinearAlignCorners => "bilinear_align_corners",
            },
            "size": match *size {
                SizeRef::Fixed(h, w) => json!({ "fixed": [h, w] }),
                SizeRef::Like(n) => json!({ "like": n }),
                SizeRef::Scale(f) => json!({ "scale": f }),
            },
        }),
        Op::Dropout { keep } => json!({ "keep": keep }),
        Op::MaxPool2x2 | Op::Concat | Op::Add | Op::Softmax => json!({}),
        Op::Linear(c) => json!({
            "weight": [c.out_channels(), c.in_channels()], "bias": c.bias.is_some(),
        }),
        Op::LayerNorm(ln) => json!({ "channels": ln.channels(), "eps": ln.eps }),
        Op::Gelu => json!({}),
        Op::Attention { heads } | Op::ChannelAttention { heads } => json!({ "heads": heads }),
        Op::Slice { start, len } => json!({ "start": start, "len": len }),
        Op::GlobalAvgPool | Op::GlobalMaxPool | Op::BroadcastMul | Op::BroadcastAdd => json!({}),
        Op::MaxPool2d {
            kernel,
            stride,
            padding,
        } => json!({ "kernel": kernel, "stride": stride, "padding": padding }),
        Op::ChannelMax => json!({}),
        Op::ZeroPad2d {
            left,
            right,
            top,
            bottom,
        } => json!({ "left": left, "right": right, "top": top, "bottom": bottom }),
        Op::OptimalTransport(ot) => {
            json!({ "bin_score": ot.bin_score, "iterations": ot.iterations })
        }
    }
}

impl Graph {
    /// The graph's structure: `{"inputs": [ids], "outputs": [ids], "nodes": [{"name", "op",
    /// "inputs", "attrs"}]}`, node ids being positions in `nodes`.
    pub fn describe(&self) -> Value {
        let nodes: Vec<Value> = self
            .nodes
            .iter()
            .map(|n| {
                json!({ "name": n.name, "op": n.op.kind(), "inputs": n.inputs, "attrs": op(&n.op) })
            })
            .collect();
        json!({ "inputs": self.inputs, "outputs": self.outputs, "nodes": nodes })
    }
}

#[cfg(test)]
mod tests {
    use crate::nn::models::{ModelConfig, ModelKind};

    #[test]
    fn every_node_is_described_with_its_wiring() {
        let g = ModelKind::WNetS.build(&ModelConfig::seeded(0)).unwrap();
        let d = g.describe();
        let nodes = d["nodes"].as_array().unwrap();
        assert_eq!(nodes.len(), g.nodes.len());
        for (n, v) in g.nodes.iter().zip(nodes) {
            assert_eq!(v["name"], n.name.as_str());
            assert_eq!(v["op"], n.op.kind());
            assert_eq!(v["inputs"].as_array().unwrap().len(), n.inputs.len());
        }
        assert_eq!(d["inputs"].as_array().unwrap().len(), 2);
    }
}
