//! GMNet (seed 001 §4.1.4; Zhou et al., IEEE TIP 2021, "GMNet: Graded-Feature Multilabel-Learning
//! Network for RGB-Thermal Urban Scene Semantic Segmentation"; `Jinfu0913/GMNet`
//! `toolbox/models/GMNet.py`) on ResNet-18/34 encoders, in the reading of docs/models.md
//! ("GMNet"): the semantic and binary outputs, the boundary branch removed (seed Fig. 4.6), and
//! GMNet18-1L the semantic output alone.
//!
//! Graph (training form; names are the reference's `state_dict` keys):
//!
//! * inputs, in this order: `thermal` (1 channel), `rgb` (3 channels); values in [0, 1];
//! * `encoder_thermal_*`, `encoder_rgb_*`: two ResNets ([`super::resnet`], RTFNet's names)
//!   of widths `w₀ … w₃`, no fusion inside; `rₗ`, `tₗ` = layer `l` (H/4 … H/32);
//! * deep fusion, levels 3–5: `densefuse{1,2,3}` ([`fuse_block`]) on `(r₂, t₂)`, `(r₃, t₃)`,
//!   `(r₄, t₄)` to `f` channels, `in{1,2,3}` and `gc{1,2,3}` ([`cmc`]),
//!   `gcₗ = gcₗ(inₗ(densefuseₗ) + tp_{l+2}(r_{l+1}))` with `tp{3,4,5}` 1×1 convs (bias)
//!   `w₁, w₂, w₃ → f`;
//! * decoder: `de3 = decoder3(gc1 + decoder4(gc2 + decoder5(gc3)))` (H/4),
//!   `out1 = decoder2(de3)` (H/2) ([`decoder`]: ×2 bilinear align-corners after each);
//! * output 0 (semantic, Lovász hinge): `classfier1.0` (1×1, `f → 1`, no bias), `classfier1.1`
//!   ×2 → H×W;
//! * output 1 (binary, BCE with logits; not in GMNet18-1L):
//!   `ss2 = lfe2(r₁, t₁) + upmid(densefuse1)` ([`lfe`], H/4),
//!   `md(upsample(ss2 · decoder2_withoutup(de3)))` ([`decoder_without`]), `classfier2.0`
//!   (1×1, no bias), `classfier2.1` ×2 → H×W.
//!
//! Every ×2 resizes to the exact size of the map it is merged with (the reference's
//! `scale_factor=2` at sides divisible by 32), so any size from 16 up works.
//!
//! Widths `[w₀, w₁, w₂, w₃, f]`, default `[64, 128, 256, 512, 64]` (torchvision's ResNet and
//! the reference's 64-channel fusion).

use super::gmnet_blocks::{cmc, decoder, decoder_without, fuse_block, lfe};
use super::layers::Builder;
use super::resnet::{layer, stem, stem_pool, ResNetDepth, ResNetNames};
use crate::nn::graph::{Graph, NodeId, Op, ResizeMode};

/// Output classes of the semantic and binary heads (seed 001 has one foreground class).
const N_CLASS: usize = 1;

/// Default widths `[w₀, w₁, w₂, w₃, f]` (see the module docs).
pub const DEFAULT_WIDTHS: [usize; 5] = [64, 128, 256, 512, 64];

/// Node name of the binary output (graph output 1 of GMNet18 / GMNet34).
pub const BINARY_OUTPUT: &str = "classfier2.1";

/// One ResNet encoder: the stem (H/2) and layers 1–4.
fn encoder(
    b: &mut Builder,
    n: ResNetNames,
    depth: ResNetDepth,
    x: NodeId,
    in_ch: usize,
    widths: &[usize],
) -> [NodeId; 5] {
    let s = stem(b, n, x, in_ch, widths[0]);
    let mut y = stem_pool(b, n, s);
    let mut feats = [s; 5];
    let mut ic = widths[0];
    for (l, &w) in widths[..4].iter().enumerate() {
        y = layer(b, n, l + 1, depth, y, ic, w);
        feats[l + 1] = y;
        ic = w;
    }
    feats
}

/// A 1×1 head `name.0` (`f → 1`, no bias) and its upsampling `name.1` to the size of `like`.
fn classifier(b: &mut Builder, name: &str, x: NodeId, like: NodeId, f: usize) -> NodeId {
    let c = b.conv(&format!("{name}.0"), x, f, N_CLASS, 1, 1, 1, false, 1.0);
    b.resize_like(
        &format!("{name}.1"),
        c,
        like,
        ResizeMode::BilinearAlignCorners,
    )
}

/// Builds GMNet over a ResNet of `depth` with widths `[w₀, w₁, w₂, w₃, f]`; `binary` adds the
/// binary head (graph output 1). `seed` fixes every initial value.
pub fn build(depth: ResNetDepth, widths: &[usize], binary: bool, seed: u64) -> Graph {
    let mut b = Builder::new(seed);
    let thermal = b.input("thermal", 1);
    let rgb = b.input("rgb", 3);
    let nt = ResNetNames {
        prefix: "encoder_thermal",
        sep: "_",
    };
    let nr = ResNetNames {
        prefix: "encoder_rgb",
        sep: "_",
    };
    let t = encoder(&mut b, nt, depth, thermal, 1, widths);
    let r = encoder(&mut b, nr, depth, rgb, 3, widths);
    let f = widths[4];
    // Levels 3–5 (layer2, layer3, layer4): densefuse, in, tp, gc.
    let mut df = [0; 3];
    let mut gc = [0; 3];
    for l in 0..3 {
        let (rl, tl, c) = (r[l + 2], t[l + 2], widths[l + 1]);
        df[l] = fuse_block(&mut b, &format!("densefuse{}", l + 1), rl, tl, c, f);
        let i = cmc(&mut b, &format!("in{}", l + 1), df[l], f);
        let tp = b.conv(&format!("tp{}", l + 3), rl, c, f, 1, 1, 1, true, 1.0);
        let s = b.op(&format!("gc{}.input", l + 1), Op::Add, vec![i, tp]);
        gc[l] = cmc(&mut b, &format!("gc{}", l + 1), s, f);
    }
    let d5 = decoder(&mut b, "decoder5", gc[2], gc[1], f);
    let s4 = b.op("decoder4.input", Op::Add, vec![gc[1], d5]);
    let d4 = decoder(&mut b, "decoder4", s4, gc[0], f);
    let s3 = b.op("decoder3.input", Op::Add, vec![gc[0], d4]);
    let de3 = decoder(&mut b, "decoder3", s3, r[1], f);
    let out1 = decoder(&mut b, "decoder2", de3, r[0], f);
    let mut outputs = vec![classifier(&mut b, "classfier1", out1, thermal, f)];
    if binary {
        let l2 = lfe(&mut b, "lfe2", r[1], t[1], widths[0], f);
        let up = b.resize_like("upmid", df[0], r[1], ResizeMode::BilinearAlignCorners);
        let ss2 = b.op("ss2", Op::Add, vec![l2, up]);
        let dw = decoder_without(&mut b, "decoder2_withoutup", de3, f);
        let m = b.op("binary_attention", Op::BroadcastMul, vec![ss2, dw]);
        let up = b.resize_like("upsample", m, r[0], ResizeMode::BilinearAlignCorners);
        let out2 = decoder_without(&mut b, "md", up, f);
        outputs.push(classifier(&mut b, "classfier2", out2, thermal, f));
    }
    b.finish(&outputs)
}
