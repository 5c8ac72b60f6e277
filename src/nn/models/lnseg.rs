//! LNSeg-S / LNSeg-S3 / LNSeg-S4 / LNSeg-ORI (seed 001 §4.1.2, Fig. 4.5): the UNet of
//! [`super::unet`] with the seed's LNSeg tweaks.
//!
//! * Downsampling by stride 2 in the first conv of each encoder level ≥ 1 instead of a
//!   max-pool; every conv block is a Triple 2D Convolution (`enc.{l}.convs.{0,1,2}`,
//!   `dec.{i}.convs.{0,1,2}`), widths {32, 64, 64, 128, 256}.
//! * Upsampling is nearest (`dec.{i}.resize`) followed by one conv unit (`dec.{i}.up`), and
//!   the skip is merged by element-wise addition (`dec.{i}.add`, `up + skip`) instead of
//!   concatenation.
//! * The last upsampling block is omitted: three decoder blocks end at level 1 (half
//!   resolution, 64 channels), the 1×1 `head` (64 → 1, bias) gives the logit there and
//!   `upsample` interpolates it to the input size. The seed does not name that interpolation;
//!   we choose **bilinear** (half-pixel centres), like the WNet output upsampling.
//! * Separable convs everywhere except the network's first conv and the 1×1 head, as UNet-S.
//!
//! Inputs as UNet-S: `thermal` (1), `rgb` (3) or `rgbt` (4, order R, G, B, thermal), values in
//! [0, 1]. Any `h, w ≥ 16`.
//!
//! LNSeg-ORI is "the original LNSeg model without any tweaks", "trained and evaluated on 16-bit
//! thermal data", in the seed on the full data set rather than the distilled one (§4.1.2,
//! Table 5.1). The architecture is LNSeg-S's — the seed gives no other — so here it differs
//! only in its input, `thermal16`: the sensor's 16-bit counts divided by 65535, without the
//! per-frame percentile stretch the benchmark models get (`detect::rgbt_input`). The first
//! conv and its BatchNorm absorb the fixed scale; what the model must learn on its own is the
//! frame-to-frame level.
//!
//! Parameter count: LNSeg-S 377 153 (Table 5.1: 0.35M, +7.8 %; LNSeg-ORI 0.36M, +4.8 %).
//! Triple convs in the decoder follow the text ("the Double 2D Convolution operation is
//! replaced with Triple"); double convs there would give 349 761.

use super::layers::{Builder, ConvKind};
use super::unet::{decoder, encoder, head, DecoderSpec, Downsample, EncoderSpec, Merge};
use crate::nn::graph::{Graph, ResizeMode};

/// Builds an LNSeg-S variant with `in_ch` input channels named `input_name`.
pub fn build(input_name: &str, in_ch: usize, widths: &[usize], seed: u64) -> Graph {
    let mut b = Builder::new(seed);
    let x = b.input(input_name, in_ch);
    let levels = encoder(
        &mut b,
        "enc",
        x,
        in_ch,
        widths,
        EncoderSpec {
            convs_per_level: 3,
            downsample: Downsample::StridedConv,
            kind: ConvKind::Separable,
        },
    );
    let (y, w) = decoder(
        &mut b,
        &levels,
        widths,
        DecoderSpec {
            blocks: widths.len() - 2,
            convs_per_block: 3,
            mode: ResizeMode::Nearest,
            merge: Merge::Add,
            kind: ConvKind::Separable,
        },
    );
    let logit = head(&mut b, y, w);
    let out = b.resize_like("upsample", logit, x, ResizeMode::Bilinear);
    b.finish(&[out])
}
