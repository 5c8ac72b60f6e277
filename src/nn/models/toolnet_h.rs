//! ToolNet-H [14] (Garcia-Peraza-Herrera et al., "ToolNet: holistically-nested real-time
//! segmentation of robotic surgical tools", IROS 2017), the seed-000 baseline: a
//! holistically-nested network (HED-style) whose side outputs at every scale are fused into the
//! prediction, trained with a loss at each scale (see `train::toolnet_h`).
//!
//! Graph (training form), node names = PyTorch `state_dict` module paths:
//!
//! | nodes | op |
//! |---|---|
//! | `rgb` | input, 3 channels, values in [0, 255] |
//! | `scale` | affine `x/127.5 − 1` ([0,255] → [−1,1], as ToolNet-C) |
//! | `stages.{s}.pool` (s = 1…3) | 2×2 max-pool |
//! | `stages.{s}.{j}.conv`, `.bn`, `.act` (j = 0, 1) | 3×3 conv (no bias) → BatchNorm → ReLU, width `w_s` (default 16-32-64-128) |
//! | `side.{s}` | 1×1 conv `w_s → 2` (bias): the side output's logits at scale s |
//! | `side.{s}.resize` | bilinear resize of the logits to stage 1's size (half the input) |
//! | `fuse.cat` | channel concat of the 4 resized side outputs (8 channels) |
//! | `fuse` | 1×1 conv 8 → 2 (bias): the learnt fusion of the side outputs |
//! | `fuse.softmax` | softmax over channels → the prediction (output) |
//!
//! Output: `[n, 2, ⌊h/2⌋, ⌊w/2⌋]` class probabilities, channel 1 = instrument, like ToolNet-C's
//! (half the input: the size the particle filter reads, seed 000 §V).
//!
//! Choices where [14] or the seed are silent or our graph ops differ (also in docs/models.md):
//! * ReLU instead of [14]'s PReLU (a learnt slope is not one of the graph's ops); BatchNorm after
//!   every 3×3 conv, as the other models here.
//! * The fused prediction is at half resolution (not full), as the fusion needs; side output 0
//!   (full resolution) is resized down, the others up.
//! * The multi-scale loss: during training the side logits also pass through a softmax
//!   (`side.{s}.softmax`, added by [`with_side_outputs`]) and each is compared with the mask at
//!   its own scale; the deployed graph has the fused output only.

use super::layers::Builder;
use crate::nn::graph::{Activation, Graph, NodeId, Op, ResizeMode};

/// Number of scales (stages, side outputs).
pub const SCALES: usize = 4;

/// Builds ToolNet-H with stage widths `widths` (four values) and seeded initialisation.
pub fn build(widths: &[usize], seed: u64) -> Graph {
    let mut b = Builder::new(seed);
    let x = b.input("rgb", 3);
    let mut h = b.op(
        "scale",
        Op::Affine {
            scale: 1.0 / 127.5,
            shift: -1.0,
        },
        vec![x],
    );
    let mut in_ch = 3;
    let mut sides: Vec<NodeId> = Vec::with_capacity(widths.len());
    let mut half: Option<NodeId> = None;
    for (s, &w) in widths.iter().enumerate() {
        if s > 0 {
            h = b.op(&format!("stages.{s}.pool"), Op::MaxPool2x2, vec![h]);
            half.get_or_insert(h);
        }
        for j in 0..2 {
            let ic = if j == 0 { in_ch } else { w };
            h = b.conv_bn_act(&format!("stages.{s}.{j}"), h, ic, w, 3, 1, Activation::Relu);
        }
        in_ch = w;
        sides.push(b.conv(&format!("side.{s}"), h, w, 2, 1, 1, 1, true, 1.0));
    }
    let half = half.expect("at least two stages");
    let resized: Vec<NodeId> = sides
        .iter()
        .enumerate()
        .map(|(s, &side)| {
            b.resize_like(
                &format!("side.{s}.resize"),
                side,
                half,
                ResizeMode::Bilinear,
            )
        })
        .collect();
    let cat = b.op("fuse.cat", Op::Concat, resized);
    let fused = b.conv("fuse", cat, 2 * sides.len(), 2, 1, 1, 1, true, 1.0);
    let out = b.op("fuse.softmax", Op::Softmax, vec![fused]);
    b.finish(&[out])
}

/// The training form with the multi-scale loss: `graph` (a ToolNet-H) plus a softmax on every
/// side output (`side.{s}.softmax`), appended as extra outputs after the fused prediction.
/// Returns `None` when `graph` has no `side.{s}` nodes.
pub fn with_side_outputs(graph: &Graph) -> Option<Graph> {
    let mut g = graph.clone();
    for s in 0..SCALES {
        let id = g.nodes.iter().position(|n| n.name == format!("side.{s}"))?;
        let sm = g.push(&format!("side.{s}.softmax"), Op::Softmax, vec![id]);
        g.output(sm);
    }
    Some(g)
}

/// The deployed form of a graph from [`with_side_outputs`]: the side softmaxes and their outputs
/// removed (they are the last nodes), parameters unchanged.
pub fn without_side_outputs(mut graph: Graph) -> Graph {
    while graph
        .nodes
        .last()
        .is_some_and(|n| n.name.starts_with("side.") && n.name.ends_with(".softmax"))
    {
        graph.nodes.pop();
    }
    let n = graph.nodes.len();
    graph.outputs.retain(|&o| o < n);
    graph
}
