//! ToolNet-C (seed 000 §III.A, Fig. 2(a)): a feature extractor 𝔽 cascaded with a light
//! pixel-wise segmentor 𝕊.
//!
//! Graph (training form), with node names equal to the PyTorch `state_dict` module paths:
//!
//! | nodes | op |
//! |---|---|
//! | `rgb` | input, 3 channels, values in [0, 255] |
//! | `scale` | affine `x/127.5 − 1` ([0,255] → [−1,1]) |
//! | `extractor.{i}.conv`, `.bn`, `.act` (i = 0…3) | 5×5 stride-2 conv (padding 2, no bias) → BatchNorm → LeakyReLU(0.2), widths `w_i` (default 64-128-256-512, DCGAN's discriminator); outputs 𝓗₁…𝓗₄ |
//! | `segmentor.{i}.cross`, `.cross_act` | 1×1 conv `w_i → w_i` (bias) → ReLU (𝓗ᵢ,₁) |
//! | `segmentor.{i}.reduce`, `.reduce_act` | 3×3 conv `w_i → 32` (bias, padding 1) → ReLU (𝓗ᵢ,₂) |
//! | `segmentor.{i}.resize` (i = 1…3) | nearest resize to 𝓗₁,₂'s size (half the input) |
//! | `segmentor.cat` | channel concat → 𝓗ₐ (128 channels) |
//! | `segmentor.dropout` | dropout, keep 0.8 (training only) |
//! | `segmentor.classifier` | 3×3 conv 128 → 2 (bias) |
//! | `segmentor.softmax` | softmax over channels → 𝓢 (output) |
//!
//! Output: `[n, 2, ⌈h/2⌉, ⌈w/2⌉]` class probabilities. **Channel 0 is the background, channel
//! 1 the instrument (foreground)**: the seed's "1st class is the background and 2nd class is the
//! foreground", and `S(I)₂` is the foreground confidence map the particle filter reads (eq. (4)).
//!
//! Choices where the seed is silent (documented in `docs/models.md` too):
//! * BatchNorm follows all four extractor convs (the text applies BN to 𝔽 without exception),
//!   and those convs carry no bias (BN makes it redundant; PyTorch's DCGAN does the same).
//! * Padding 2 on the 5×5 convs ("same" padding, as in DCGAN), so odd sizes round up.
//! * The only dropout layer sits on 𝓗ₐ, just before the last conv, whose weights the seed's
//!   max-norm constraint bounds (keep probability 0.8, §VI.B).
//! * The receptive field of 𝓗₄,₂ is 93×93 (61 after the four 5×5 stride-2 convs, +2·16 for the
//!   3×3 conv on a stride-16 map), which `receptive_field` recomputes from the graph in a test.

use super::layers::{Builder, RELU_GAIN};
use crate::nn::graph::{Activation, Graph, Op, ResizeMode};

/// Channels every segmentor branch reduces to (𝓗ᵢ,₂).
pub const BRANCH_CHANNELS: usize = 32;
/// Dropout keep probability (seed 000 §VI.B).
pub const DROPOUT_KEEP: f32 = 0.8;
/// LeakyReLU slope of the extractor (DCGAN's 0.2).
pub const LEAKY_SLOPE: f32 = 0.2;

/// Builds ToolNet-C with extractor widths `widths` (four values) and seeded initialisation.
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
    let mut features = Vec::with_capacity(widths.len());
    let mut in_ch = 3;
    for (i, &w) in widths.iter().enumerate() {
        h = b.conv_bn_act(
            &format!("extractor.{i}"),
            h,
            in_ch,
            w,
            5,
            2,
            Activation::LeakyRelu(LEAKY_SLOPE),
        );
        features.push((h, w));
        in_ch = w;
    }
    let mut branches = Vec::with_capacity(features.len());
    for (i, &(f, w)) in features.iter().enumerate() {
        let p = format!("segmentor.{i}");
        let c = b.conv(&format!("{p}.cross"), f, w, w, 1, 1, 1, true, RELU_GAIN);
        let c = b.act(&format!("{p}.cross_act"), c, Activation::Relu);
        let r = b.conv(
            &format!("{p}.reduce"),
            c,
            w,
            BRANCH_CHANNELS,
            3,
            1,
            1,
            true,
            RELU_GAIN,
        );
        let r = b.act(&format!("{p}.reduce_act"), r, Activation::Relu);
        let r = match branches.first() {
            Some(&first) => b.resize_like(&format!("{p}.resize"), r, first, ResizeMode::Nearest),
            None => r,
        };
        branches.push(r);
    }
    let cat = b.op("segmentor.cat", Op::Concat, branches.clone());
    let drop = b.op(
        "segmentor.dropout",
        Op::Dropout { keep: DROPOUT_KEEP },
        vec![cat],
    );
    let agg = BRANCH_CHANNELS * branches.len();
    let logits = b.conv("segmentor.classifier", drop, agg, 2, 3, 1, 1, true, 1.0);
    let out = b.op("segmentor.softmax", Op::Softmax, vec![logits]);
    b.finish(&[out])
}
