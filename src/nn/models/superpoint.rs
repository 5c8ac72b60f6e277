//! SuperPoint (DeTone, Malisiewicz and Rabinovich, "SuperPoint: self-supervised interest point
//! detection and description", CVPRW 2018), the learned keypoint detector and descriptor that
//! seed 001 §3.4.2 (Fig. 3.18) pairs with SuperGlue for RGB–thermal correspondences.
//!
//! The Magic Leap architecture, with its `state_dict` names, so that the public checkpoint
//! (`superpoint_v1.pth`) loads after `scripts/convert_checkpoint.py`:
//!
//! | nodes | op |
//! |---|---|
//! | `image` | input, 1 channel, grey values in [0, 1] |
//! | `conv1a`, `conv1b` | 3×3 conv 1 → 64 → 64 (bias, padding 1), each followed by ReLU (`…​.relu`) |
//! | `pool1`, `pool2`, `pool3` | 2×2 max-pool after blocks 1–3 |
//! | `conv2a`, `conv2b`; `conv3a`, `conv3b`; `conv4a`, `conv4b` | 3×3 conv + ReLU, widths 64, 128, 128 |
//! | `convPa` → `convPb` | detector head: 3×3 conv 128 → 256 + ReLU, 1×1 conv 256 → 65 |
//! | `convPb.softmax` | softmax over the 65 channels (64 cells of an 8×8 block + the dustbin): output 0 |
//! | `convDa` → `convDb` | descriptor head: 3×3 conv 128 → 256 + ReLU, 1×1 conv 256 → 256: output 1 |
//!
//! Both outputs are at 1/8 of the input size (`⌊h/8⌋ × ⌊w/8⌋`; inputs whose sides are not
//! multiples of 8 lose the trailing rows and columns, as in the reference). The keypoint
//! extraction (dustbin dropped, depth-to-space, NMS, border removal, top-k) and the descriptor
//! sampling run on the host: [`crate::align::superpoint`].

use super::layers::{Builder, RELU_GAIN};
use crate::nn::graph::{Activation, Graph, NodeId, Op};

/// Cell size: the detector's 65 channels are the 8×8 pixels of a cell plus a dustbin.
pub const CELL: usize = 8;
/// Descriptor length.
pub const DESCRIPTOR_DIM: usize = 256;

/// The encoder's widths `(c1, c2, c3, c4)` and the heads' width `c5`, as in Magic Leap's code.
const WIDTHS: [usize; 5] = [64, 64, 128, 128, 256];

/// Builds SuperPoint with seeded initialisation (outputs: detector probabilities
/// `[n, 65, h/8, w/8]`, raw descriptors `[n, 256, h/8, w/8]`).
pub fn build(seed: u64) -> Graph {
    let mut b = Builder::new(seed);
    let [c1, c2, c3, c4, c5] = WIDTHS;
    let mut x = b.input("image", 1);
    let blocks = [("1", 1, c1), ("2", c1, c2), ("3", c2, c3), ("4", c3, c4)];
    for (i, &(name, in_ch, width)) in blocks.iter().enumerate() {
        x = conv_relu(&mut b, &format!("conv{name}a"), x, in_ch, width, 3);
        x = conv_relu(&mut b, &format!("conv{name}b"), x, width, width, 3);
        if i < 3 {
            x = b.op(&format!("pool{name}"), Op::MaxPool2x2, vec![x]);
        }
    }
    let p = conv_relu(&mut b, "convPa", x, c4, c5, 3);
    let logits = b.conv("convPb", p, c5, CELL * CELL + 1, 1, 1, 1, true, 1.0);
    let prob = b.op("convPb.softmax", Op::Softmax, vec![logits]);
    let d = conv_relu(&mut b, "convDa", x, c4, c5, 3);
    let desc = b.conv("convDb", d, c5, DESCRIPTOR_DIM, 1, 1, 1, true, 1.0);
    b.finish(&[prob, desc])
}

fn conv_relu(
    b: &mut Builder,
    name: &str,
    x: NodeId,
    in_ch: usize,
    out_ch: usize,
    k: usize,
) -> NodeId {
    let c = b.conv(name, x, in_ch, out_ch, k, 1, 1, true, RELU_GAIN);
    b.act(&format!("{name}.relu"), c, Activation::Relu)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn has_the_reference_parameter_count_and_output_shapes() {
        let g = build(1);
        // Magic Leap's SuperPointNet: 1,300,865 parameters.
        assert_eq!(g.parameter_count(), 1_300_865);
        let shapes = g.infer_shapes(&[[1, 1, 60, 83]]).unwrap();
        assert_eq!(shapes[g.outputs[0]], [1, 65, 7, 10]);
        assert_eq!(shapes[g.outputs[1]], [1, 256, 7, 10]);
    }
}
