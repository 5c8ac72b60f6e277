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
//!
//! Option beyond the seed ([`OutputResolution::Full`], `train wnet --full-resolution`): the
//! decoder keeps its last upsampling block `dec.3` and the head gives the logit at the input's
//! resolution, as UNet-S does (no `upsample` node). The seed omits that block because at its
//! 640×512 "the performance is not significantly affected"; at this project's 160×128 the
//! half-resolution logit caps what the model can score on small objects (docs/models.md).

use super::layers::{Builder, ConvKind};
use super::unet::{decoder, encoder, head, DecoderSpec, Downsample, EncoderSpec, Merge};
use crate::nn::graph::{Graph, Op, ResizeMode};

/// Where the WNet decoder ends.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OutputResolution {
    /// The seed's WNet: the last upsampling block omitted, the logit at half resolution
    /// bilinearly interpolated to the input size.
    #[default]
    Half,
    /// Every upsampling block kept: the logit at the input's resolution, as UNet-S.
    Full,
}

impl OutputResolution {
    /// The weight-file metadata value of [`crate::nn::weights::META_OUTPUT_RESOLUTION`].
    pub fn name(self) -> &'static str {
        match self {
            OutputResolution::Half => "half",
            OutputResolution::Full => "full",
        }
    }

    /// Parses a metadata value (`half` or `full`).
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "half" => Some(OutputResolution::Half),
            "full" => Some(OutputResolution::Full),
            _ => None,
        }
    }
}

/// Builds a WNet variant with conv flavour `kind` and encoder widths `widths` (the seed's
/// half-resolution output).
pub fn build(kind: ConvKind, widths: &[usize], seed: u64) -> Graph {
    build_with(kind, widths, OutputResolution::Half, seed)
}

/// Builds a WNet variant whose decoder ends at `resolution`.
pub fn build_with(
    kind: ConvKind,
    widths: &[usize],
    resolution: OutputResolution,
    seed: u64,
) -> Graph {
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
            blocks: match resolution {
                OutputResolution::Half => widths.len() - 2,
                OutputResolution::Full => widths.len() - 1,
            },
            convs_per_block: 2,
            mode: ResizeMode::Bilinear,
            merge: Merge::Concat,
            kind,
        },
    );
    let logit = head(&mut b, y, w);
    let out = match resolution {
        OutputResolution::Half => b.resize_like("upsample", logit, t, ResizeMode::Bilinear),
        OutputResolution::Full => logit,
    };
    b.finish(&[out])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(g: &Graph) -> Vec<&str> {
        g.nodes.iter().map(|n| n.name.as_str()).collect()
    }

    #[test]
    fn full_resolution_keeps_the_last_upsampling_block_and_ends_at_the_input_size() {
        let widths = [32, 64, 64, 128, 256];
        let half = build(ConvKind::Separable, &widths, 0);
        let full = build_with(ConvKind::Separable, &widths, OutputResolution::Full, 0);
        assert_eq!(half.parameter_count(), 622_529);
        // + dec.3: up 64 → 32 (2 688), convs 64 → 32 (2 688) and 32 → 32 (1 376); head
        // 32 → 1 instead of 64 → 1 (−32). Still within 10 % of Table 5.1's 0.62M.
        assert_eq!(full.parameter_count(), 622_529 + 2_688 + 2_688 + 1_376 - 32);
        assert!(names(&half).contains(&"upsample") && !names(&half).contains(&"dec.3.cat"));
        assert!(names(&full).contains(&"dec.3.cat") && !names(&full).contains(&"upsample"));
        for (h, w) in [(48, 64), (33, 39)] {
            let inputs = [[2, 1, h, w], [2, 3, h, w]];
            for g in [&half, &full] {
                assert_eq!(g.infer_shapes(&inputs).unwrap()[g.outputs[0]], [2, 1, h, w]);
            }
            // The logit before any interpolation: half resolution against the input's.
            let head = |g: &Graph| g.nodes.iter().position(|n| n.name == "head").unwrap();
            assert_eq!(
                half.infer_shapes(&inputs).unwrap()[head(&half)],
                [2, 1, h / 2, w / 2]
            );
            assert_eq!(
                full.infer_shapes(&inputs).unwrap()[head(&full)],
                [2, 1, h, w]
            );
        }
    }

    #[test]
    fn output_resolution_names_round_trip() {
        for r in [OutputResolution::Half, OutputResolution::Full] {
            assert_eq!(OutputResolution::parse(r.name()), Some(r));
        }
        assert_eq!(OutputResolution::parse("quarter"), None);
        assert_eq!(OutputResolution::default(), OutputResolution::Half);
    }
}
