//! WNet-S2L (seed 001 §4.1.6): WNet-S with SA-Gate's auxiliary output, trained with two losses
//! (the main and the auxiliary output against the same mask, weights [1, 0.2]).
//!
//! Graph: [`super::wnet`]'s WNet-S unchanged (`upsample` is output 0), plus the auxiliary head
//! on the deepest fused level `fuse.{L−1}` as output 1. SA-Gate's head is `_FCNHead`
//! (charlesCXK/RGBD_Semantic_Segmentation_PyTorch, `model/SA-Gate.nyu/network.py`): 3×3 conv
//! `c → c/4` (no bias) → BatchNorm → ReLU → Dropout(0.1) → 1×1 conv `c/4 → classes` (bias),
//! interpolated to the input size. In WNet-S's flavour the 3×3 conv is a separable unit like
//! every other WNet-S unit:
//!
//! * `aux.unit.{dw,pw,bn,act}`: separable unit `w₄ → w₄/4` (256 → 64);
//! * `aux.dropout` (p = 0.1, keep 0.9), `aux.conv` (1×1, 64 → 1, bias), `aux.upsample`
//!   (bilinear to the input size).
//!
//! Default parameters 641 410 (WNet-S's 622 529 plus the head's 18 881; Table 5.1: 0.64 M). A
//! dense 3×3 conv in the head would give 0.77 M, outside Table 5.1's figure; that is why the
//! separable reading is the one built.

use super::layers::{Builder, ConvKind};
use super::wnet;
use crate::nn::graph::{Graph, Op, ResizeMode};

/// Keep probability of the auxiliary head's dropout (SA-Gate's `nn.Dropout(0.1)`).
const AUX_KEEP: f32 = 0.9;

/// Node name of the auxiliary output (graph output 1).
pub const AUX_OUTPUT: &str = "aux.upsample";

/// Builds WNet-S2L with WNet-S encoder widths `widths`; `seed` fixes every initial value.
pub fn build(widths: &[usize], seed: u64) -> Graph {
    let mut b = Builder::new(seed.wrapping_add(0x5A6A_7E00));
    b.graph = wnet::build(ConvKind::Separable, widths, seed);
    let deepest = format!("fuse.{}", widths.len() - 1);
    let thermal = b.graph.inputs[0];
    let x = b
        .graph
        .nodes
        .iter()
        .position(|n| n.name == deepest)
        .expect("WNet-S names its deepest fused level fuse.{L-1}");
    let c = widths[widths.len() - 1];
    let inter = (c / 4).max(1);
    let u = b.unit("aux.unit", x, c, inter, 1, ConvKind::Separable);
    let d = b.op("aux.dropout", Op::Dropout { keep: AUX_KEEP }, vec![u]);
    let logit = b.conv("aux.conv", d, inter, 1, 1, 1, 1, true, 1.0);
    let aux = b.resize_like(AUX_OUTPUT, logit, thermal, ResizeMode::Bilinear);
    b.finish(&[aux])
}
