//! The WNet × CMX crossovers of seed 001 §4.1.5: WNet-MLP, WNet-CMX and WNet-CX. Each keeps
//! WNet-S's two separable encoders (`enc_t.*`, `enc_rgb.*`, widths {32, 64, 64, 128, 256},
//! three conv units per level, see [`super::wnet`]) and takes one or both of CMX's pieces
//! ([`super::cmx`]):
//!
//! * **WNet-MLP**: WNet-S's addition fusion (`fuse.{l}`) with CMX's MLP decoder (the seed calls
//!   it "the MLP encoder from CMX"; §4.1.5 names MLP the CMX head) in place of the UNet decoder;
//! * **WNet-CX**: CMX's fusion strategies with WNet's decoder: after every level `l` the feature
//!   rectify module `FRMs.{l}` rectifies each stream with the other and feeds both streams'
//!   next level (as CMX does between its MiT stages), and the feature fusion module `FFMs.{l}`
//!   fuses the rectified pair into the level the decoder reads;
//! * **WNet-CMX**: both, CMX's fusion and the MLP decoder.
//!
//! FRM and FFM are CMX's modules unchanged (same sub-module names under `FRMs.{l}` /
//! `FFMs.{l}`), with `max(1, C/32)` attention heads rounded down to a divisor of C, CMX's own
//! rule (MiT-b0: C = 32, 64, 160, 256 → 1, 2, 5, 8 heads). The MLP decoder `decode_head`
//! reads levels 1–4 (the four levels below full resolution, as CMX's reads its four stages),
//! so like every WNet it ends at half resolution, and `upsample` interpolates its logit to the
//! input size; with the UNet decoder the graph ends as WNet-S does (`dec.*`, `head`,
//! `upsample`).
//!
//! The seed gives no code for these; what it fixes is the parameter count. The MLP decoder's
//! width E is the sixth width, default **256**: it gives WNet-MLP 886 465 (Table 5.1: 0.88 M)
//! where CMX's 512 would give 1.81 M. With FRM + FFM on all five levels, WNet-CX has
//! 4 560 427 (4.51 M) and WNet-CMX 4 824 363 (4.95 M); the seed's own gap between the two
//! (0.44 M) is larger than the MLP decoder's difference to the UNet decoder at any E that keeps
//! WNet-MLP at 0.88 M, so both readings stay within 3 % instead of matching exactly.
//! Inputs `thermal` (1 channel) and `rgb` (3), values in [0, 1]; any `h, w ≥ 16`.

use super::cmx;
use super::layers::{Builder, ConvKind};
use super::unet::{decoder, encoder_level, head, DecoderSpec, Downsample, EncoderSpec, Merge};
use crate::nn::graph::{Graph, NodeId, Op, ResizeMode};

/// How the two encoders' levels are fused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fusion {
    /// WNet's element-wise addition `fuse.{l}`; the encoders stay independent.
    Add,
    /// CMX's FRM between the encoders and FFM into the decoder at every level.
    Cmx,
}

/// Which decoder reads the fused levels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decoder {
    /// WNet-S's UNet decoder (`dec.*`, `head`), without the last upsampling block.
    Unet,
    /// CMX's MLP decoder `decode_head` over levels 1–4 with the embedding width given last.
    Mlp,
}

/// Default MLP-decoder width E of WNet-MLP and WNet-CMX (see the module docs).
pub const MLP_EMBED: usize = 256;

/// Widths a crossover takes: the five encoder widths, then E when the decoder is the MLP.
pub fn default_widths(decoder: Decoder) -> Vec<usize> {
    let mut w = vec![32, 64, 64, 128, 256];
    if decoder == Decoder::Mlp {
        w.push(MLP_EMBED);
    }
    w
}

/// Attention heads of the FFM at `c` channels: `max(1, c/32)` rounded down to a divisor of `c`.
pub fn heads(c: usize) -> usize {
    (1..=(c / 32).max(1))
        .rev()
        .find(|&h| c.is_multiple_of(h))
        .unwrap_or(1)
}

/// Builds the crossover with `fusion` and `decoder` (widths as [`default_widths`]).
pub fn build(fusion: Fusion, decoder_kind: Decoder, widths: &[usize], seed: u64) -> Graph {
    let enc_widths = &widths[..5];
    let mut b = Builder::new(seed);
    let thermal = b.input("thermal", 1);
    let rgb = b.input("rgb", 3);
    let spec = EncoderSpec {
        convs_per_level: 3,
        downsample: Downsample::MaxPool,
        kind: ConvKind::Separable,
    };
    let (mut t, mut r) = (thermal, rgb);
    let (mut t_ch, mut r_ch) = (1, 3);
    let mut fused = Vec::with_capacity(enc_widths.len());
    for (l, &w) in enc_widths.iter().enumerate() {
        let lt = encoder_level(&mut b, "enc_t", l, t, t_ch, w, spec);
        let lr = encoder_level(&mut b, "enc_rgb", l, r, r_ch, w, spec);
        let level = match fusion {
            Fusion::Add => {
                (t, r) = (lt, lr);
                b.op(&format!("fuse.{l}"), Op::Add, vec![lt, lr])
            }
            Fusion::Cmx => {
                let (rr, rt) = cmx::rectify(&mut b, &format!("FRMs.{l}"), lr, lt, w);
                (t, r) = (rt, rr);
                cmx::fuse(&mut b, &format!("FFMs.{l}"), rr, rt, w, heads(w))
            }
        };
        fused.push(level);
        (t_ch, r_ch) = (w, w);
    }
    let logit = match decoder_kind {
        Decoder::Unet => {
            let (y, w) = decoder(
                &mut b,
                &fused,
                enc_widths,
                DecoderSpec {
                    blocks: enc_widths.len() - 2,
                    convs_per_block: 2,
                    mode: ResizeMode::Bilinear,
                    merge: Merge::Concat,
                    kind: ConvKind::Separable,
                },
            );
            head(&mut b, y, w)
        }
        Decoder::Mlp => {
            let levels: [NodeId; 4] = fused[1..].try_into().expect("five encoder levels");
            let dims: [usize; 4] = enc_widths[1..].try_into().expect("five encoder widths");
            cmx::decoder(&mut b, &levels, &dims, widths[5])
        }
    };
    let out = b.resize_like("upsample", logit, thermal, ResizeMode::Bilinear);
    b.finish(&[out])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heads_divide_the_width() {
        assert_eq!(
            [32, 64, 128, 160, 256, 4, 40].map(heads),
            [1, 2, 4, 5, 8, 1, 1]
        );
    }

    #[test]
    fn crossovers_take_the_pieces_they_are_named_for() {
        let names = |f, d| {
            let g = build(f, d, &[4, 8, 8, 12, 16, 8][..default_widths(d).len()], 0);
            crate::nn::weights::named_tensors(&g)
                .into_iter()
                .map(|t| t.name)
                .collect::<Vec<_>>()
        };
        let has = |keys: &[String], p: &str| keys.iter().any(|k| k.starts_with(p));
        let mlp = names(Fusion::Add, Decoder::Mlp);
        let cx = names(Fusion::Cmx, Decoder::Unet);
        let cmx = names(Fusion::Cmx, Decoder::Mlp);
        assert!(has(&mlp, "decode_head.linear_c4.") && !has(&mlp, "decode_head.linear_c5."));
        assert!(!has(&mlp, "FRMs.") && !has(&mlp, "dec.") && !has(&mlp, "head."));
        assert!(has(&cx, "FRMs.4.channel_weights.") && has(&cx, "FFMs.4.cross."));
        assert!(has(&cx, "dec.2.") && has(&cx, "head.") && !has(&cx, "decode_head."));
        assert!(has(&cmx, "FFMs.0.channel_emb.") && has(&cmx, "decode_head.linear_pred."));
        for keys in [&mlp, &cx, &cmx] {
            assert!(has(keys, "enc_t.4.convs.2.") && has(keys, "enc_rgb.0.convs.0."));
        }
    }
}
