//! WNet-S / WNet-NS / WNet-S-DP (seed 001 §4.1.1, Fig. 4.4): a double-encoder UNet whose
//! thermal and RGB encoders are fused by element-wise addition at every level.
//!
//! Graph (training form; names are PyTorch `state_dict` module paths):
//!
//! * inputs, in this order: `thermal` (1 channel), `rgb` (3 channels); values in [0, 1].
//! * encoders `enc_t.{l}` (thermal) and `enc_rgb.{l}` (RGB), l = 0…4: 2×2 max-pool
//!   (`.pool`, levels ≥ 1) then three conv units `.convs.{0,1,2}`; widths {32, 64, 64, 128,
//!   256} (WNet-S, WNet-NS) or {32, 64, 128, 256, 512} (WNet-S-DP).
//! * fusion `fuse.{l}`: `enc_t.{l} + enc_rgb.{l}` (the F block is an addition, so the UNet
//!   decoder with concatenation is used unchanged).
//! * decoder `dec.{i}`, i = 0…2, exactly the UNet-S decoder over the fused levels (bilinear
//!   resize to the skip, one conv unit `dec.{i}.up`, concat `[skip, up]`, two conv units
//!   `dec.{i}.convs.{0,1}`), **without the last upsampling block**: it ends at half
//!   resolution; the 1×1 `head` (w₁ → 1, bias) gives one logit channel and `upsample`
//!   (bilinear) interpolates it to the input size.
//! * conv units separable (WNet-S, WNet-S-DP) except each encoder's first conv and the head;
//!   all dense in WNet-NS.
//!
//! Choice (documented because the text is ambiguous): the encoders use **three** conv units
//! per level, while the decoder and UNet-S use two. This is the reading that reproduces seed
//! 001 Table 5.1 for all three models at once: WNet-S 622 529 (0.62M), WNet-NS 5 207 105
//! (5.17M), WNet-S-DP 2 255 297 (2.25M). With two-unit encoders they would be 0.43M, 3.56M and
//! 1.54M. Any `h, w ≥ 16`.

use super::layers::{Builder, ConvKind};
use super::unet::{decoder, encoder, head, DecoderSpec, Downsample, EncoderSpec, Merge};
use crate::nn::graph::{Graph, Op, ResizeMode};

/// Builds a WNet variant with conv flavour `kind` and encoder widths `widths`.
pub fn build(kind: ConvKind, widths: &[usize], seed: u64) -> Graph {
    let mut b = Builder::new(seed);
    let t = b.input("thermal", 1);
    let rgb = b.input("rgb", 3);
    let spec = EncoderSpec {
        convs_per_level: 3,
        downsample: Downsample::MaxPool,
        kind,
    };
    let lt = encoder(&mut b, "enc_t", t, 1, widths, spec);
    let lr = encoder(&mut b, "enc_rgb", rgb, 3, widths, spec);
    let fused: Vec<_> = lt
        .iter()
        .zip(&lr)
        .enumerate()
        .map(|(l, (&a, &c))| b.op(&format!("fuse.{l}"), Op::Add, vec![a, c]))
        .collect();
    let (y, w) = decoder(
        &mut b,
        &fused,
        widths,
        DecoderSpec {
            blocks: widths.len() - 2,
            convs_per_block: 2,
            mode: ResizeMode::Bilinear,
            merge: Merge::Concat,
            kind,
        },
    );
    let logit = head(&mut b, y, w);
    let out = b.resize_like("upsample", logit, t, ResizeMode::Bilinear);
    b.finish(&[out])
}
