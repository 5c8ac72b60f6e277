//! ResNet-18 / ResNet-34 encoders (He et al., torchvision `resnet.py`) as graph pieces, with
//! torchvision's parameter names so a torchvision-derived `state_dict` loads after a plain
//! safetensors conversion.
//!
//! * stem: `conv1` (7×7/2, pad 3, no bias) → `bn1` → ReLU, then `maxpool` (3×3/2, pad 1);
//! * `layer1` … `layer4`: BasicBlocks (`[2, 2, 2, 2]` for ResNet-18, `[3, 4, 6, 3]` for
//!   ResNet-34) of widths `w₀ … w₃` (torchvision: 64, 128, 256, 512), the first block of
//!   layers 2–4 with stride 2;
//! * BasicBlock `layerL.i`: `conv1` (3×3, stride) → `bn1` → ReLU → `conv2` (3×3) → `bn2`,
//!   plus the shortcut — `downsample.0` (1×1 conv with the block's stride, no bias) →
//!   `downsample.1` (BatchNorm) when the stride or the width changes, the identity otherwise —
//!   then ReLU.
//!
//! Names are `<prefix><sep><torchvision path>`: RTFNet keeps the modules as attributes
//! `encoder_rgb_conv1`, `encoder_rgb_layer1` (prefix `encoder_rgb`, separator `_`), a model
//! holding a torchvision ResNet as a submodule would use `backbone` and `.`.

use super::layers::{Builder, RELU_GAIN};
use crate::backend::cpu::pool::PoolWindow;
use crate::nn::graph::{Activation, NodeId, Op};

/// Which ResNet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResNetDepth {
    /// ResNet-18: BasicBlocks `[2, 2, 2, 2]`.
    R18,
    /// ResNet-34: BasicBlocks `[3, 4, 6, 3]`.
    R34,
}

impl ResNetDepth {
    /// BasicBlocks per layer.
    pub fn blocks(self) -> [usize; 4] {
        match self {
            ResNetDepth::R18 => [2, 2, 2, 2],
            ResNetDepth::R34 => [3, 4, 6, 3],
        }
    }
}

/// torchvision's widths of `layer1 … layer4` (the stem has `layer1`'s width).
pub const RESNET_WIDTHS: [usize; 4] = [64, 128, 256, 512];

/// How an encoder's nodes are named: `<prefix><sep><torchvision path>`.
#[derive(Clone, Copy, Debug)]
pub struct ResNetNames<'a> {
    /// Module path of the encoder in the enclosing model.
    pub prefix: &'a str,
    /// Joins the prefix to the torchvision path (`_` for attributes, `.` for a submodule).
    pub sep: &'a str,
}

impl ResNetNames<'_> {
    /// The node name of torchvision module `path`.
    pub fn of(&self, path: &str) -> String {
        format!("{}{}{path}", self.prefix, self.sep)
    }
}

/// ResNet's stem pool: 3×3, stride 2, padding 1.
pub const STEM_POOL: PoolWindow = PoolWindow {
    kernel: 3,
    stride: 2,
    padding: 1,
};

/// `conv1` → `bn1` → ReLU of an `in_ch`-channel input, `width` output channels at half
/// resolution (the stem before its max-pool).
pub fn stem(b: &mut Builder, n: ResNetNames, x: NodeId, in_ch: usize, width: usize) -> NodeId {
    let c = b.conv(&n.of("conv1"), x, in_ch, width, 7, 2, 1, false, RELU_GAIN);
    let bn = b.batch_norm(&n.of("bn1"), c, width);
    b.act(&n.of("relu"), bn, Activation::Relu)
}

/// The stem's 3×3/2 max-pool.
pub fn stem_pool(b: &mut Builder, n: ResNetNames, x: NodeId) -> NodeId {
    b.op(&n.of("maxpool"), STEM_POOL.op(), vec![x])
}

/// One BasicBlock `<layer>.<i>` (`in_ch → out_ch`, `stride` on its first conv and shortcut).
pub fn basic_block(
    b: &mut Builder,
    p: &str,
    x: NodeId,
    in_ch: usize,
    out_ch: usize,
    stride: usize,
) -> NodeId {
    let c1 = b.conv(
        &format!("{p}.conv1"),
        x,
        in_ch,
        out_ch,
        3,
        stride,
        1,
        false,
        RELU_GAIN,
    );
    let b1 = b.batch_norm(&format!("{p}.bn1"), c1, out_ch);
    let r1 = b.act(&format!("{p}.relu1"), b1, Activation::Relu);
    // The residual branch's last conv feeds a sum, not a ReLU: gain 1 keeps the sum's scale.
    let c2 = b.conv(
        &format!("{p}.conv2"),
        r1,
        out_ch,
        out_ch,
        3,
        1,
        1,
        false,
        1.0,
    );
    let b2 = b.batch_norm(&format!("{p}.bn2"), c2, out_ch);
    let shortcut = if stride != 1 || in_ch != out_ch {
        let d = b.conv(
            &format!("{p}.downsample.0"),
            x,
            in_ch,
            out_ch,
            1,
            stride,
            1,
            false,
            1.0,
        );
        b.batch_norm(&format!("{p}.downsample.1"), d, out_ch)
    } else {
        x
    };
    let sum = b.op(&format!("{p}.add"), Op::Add, vec![b2, shortcut]);
    b.act(&format!("{p}.relu"), sum, Activation::Relu)
}

/// `layer<l>` (l = 1…4) of `depth`: its BasicBlocks from `in_ch` to `out_ch`, the first with
/// `stride`.
pub fn layer(
    b: &mut Builder,
    n: ResNetNames,
    l: usize,
    depth: ResNetDepth,
    mut x: NodeId,
    in_ch: usize,
    out_ch: usize,
) -> NodeId {
    let stride = if l == 1 { 1 } else { 2 };
    for i in 0..depth.blocks()[l - 1] {
        let (ic, s) = if i == 0 { (in_ch, stride) } else { (out_ch, 1) };
        x = basic_block(b, &n.of(&format!("layer{l}.{i}")), x, ic, out_ch, s);
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::weights::named_tensors;

    /// torchvision `resnet18()` has 11 689 512 parameters, 513 000 of them in `fc`.
    #[test]
    fn resnet18_and_34_match_torchvision_counts_and_names() {
        for (depth, want) in [
            (ResNetDepth::R18, 11_689_512 - 513_000),
            (ResNetDepth::R34, 21_797_672 - 513_000),
        ] {
            let mut b = Builder::new(1);
            let x = b.input("x", 3);
            let n = ResNetNames {
                prefix: "backbone",
                sep: ".",
            };
            let s = stem(&mut b, n, x, 3, 64);
            let mut y = stem_pool(&mut b, n, s);
            let mut ic = 64;
            for (l, &w) in RESNET_WIDTHS.iter().enumerate() {
                y = layer(&mut b, n, l + 1, depth, y, ic, w);
                ic = w;
            }
            let g = b.finish(&[y]);
            let ts = named_tensors(&g);
            let learnable: usize = g
                .nodes
                .iter()
                .flat_map(|nd| nd.op.learnable_slots())
                .map(|s| s.data.len())
                .sum();
            assert_eq!(learnable, want, "{depth:?}");
            let names: Vec<&str> = ts.iter().map(|t| t.name.as_str()).collect();
            for key in [
                "backbone.conv1.weight",
                "backbone.bn1.running_var",
                "backbone.layer1.0.conv1.weight",
                "backbone.layer2.0.downsample.0.weight",
                "backbone.layer2.0.downsample.1.bias",
                "backbone.layer4.1.bn2.weight",
            ] {
                assert!(names.contains(&key), "{depth:?}: no {key}");
            }
            assert!(!names
                .iter()
                .any(|k| k.starts_with("backbone.layer1.0.downsample")));
            let s = g.infer_shapes(&[[1, 3, 64, 96]]).unwrap();
            assert_eq!(s[*g.outputs.first().unwrap()], [1, 512, 2, 3]);
        }
    }
}
