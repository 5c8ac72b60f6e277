//! UNet-S / UNet-S3 / UNet-S4 (seed 001 §4.1.1, Fig. 4.1), and the encoder and decoder pieces
//! the LNSeg and WNet builders reuse ("both encoders are taken from the UNet implementation").
//!
//! UNet graph (training form; names are PyTorch `state_dict` module paths):
//!
//! * input `thermal` (UNet-S, 1 channel), `rgb` (UNet-S3, 3) or `rgbt` (UNet-S4, 4 channels in
//!   the order **R, G, B, thermal**: the seed's input fusion "adds the other modality as an
//!   additional channel to the input RGB image"); values in [0, 1].
//! * encoder `enc.{l}` for levels l = 0…4 with widths {32, 64, 64, 128, 256}: level 0 is
//!   `enc.0.convs.{0,1}`; levels ≥ 1 are `enc.{l}.pool` (2×2 max-pool) then
//!   `enc.{l}.convs.{0,1}` (Double 2D Convolution).
//! * decoder `dec.{i}` for i = 0…3, deepest first, to level t = 3 − i: `dec.{i}.resize`
//!   (bilinear, to the skip's size: ×2 when the size divides by 16) → `dec.{i}.up` (one conv
//!   unit `w_{t+1} → w_t`) → `dec.{i}.cat` (concat `[skip, up]`) → `dec.{i}.convs.{0,1}`
//!   (`2·w_t → w_t → w_t`).
//! * `head`: 1×1 conv `32 → 1` with bias: one logit channel at full resolution (apply a
//!   sigmoid for the confidence; the seed trains with BCE-with-logits).
//!
//! A conv unit `<p>` is either dense (`<p>.conv`, no bias) or separable (`<p>.dw` depthwise
//! 3×3 then `<p>.pw` pointwise 1×1, no biases), followed by `<p>.bn` and `<p>.act` (ReLU).
//! "Separable convolutions everywhere besides the first and last one": the first conv of the
//! network (`enc.0.convs.0`) is dense and the last one is the 1×1 `head`.
//!
//! Sizes: any `h, w ≥ 16` (four 2×2 pools); sizes that are not multiples of 16 work because
//! each upsampling resizes to its skip's exact size (PyTorch:
//! `F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)`).
//!
//! Parameter count: UNet-S 286 241 (seed 001 Table 5.1: 0.29M); UNet-S4 287 105 (0.29M).

use super::layers::{Builder, ConvKind};
use crate::nn::graph::{Graph, NodeId, Op, ResizeMode};

/// How an encoder level ≥ 1 halves the resolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Downsample {
    /// A 2×2 max-pool (`enc.{l}.pool`) before the level's convs (UNet, WNet).
    MaxPool,
    /// Stride 2 in the level's first conv (LNSeg).
    StridedConv,
}

/// Shape of one encoder.
#[derive(Clone, Copy, Debug)]
pub struct EncoderSpec {
    /// Conv units per level (2 = Double 2D Convolution, 3 = Triple).
    pub convs_per_level: usize,
    /// How levels ≥ 1 downsample.
    pub downsample: Downsample,
    /// Flavour of every conv unit except the network's very first one (always dense).
    pub kind: ConvKind,
}

/// Appends an encoder named `prefix` on `x` (`in_ch` channels) and returns each level's output,
/// shallowest first.
pub fn encoder(
    b: &mut Builder,
    prefix: &str,
    x: NodeId,
    in_ch: usize,
    widths: &[usize],
    spec: EncoderSpec,
) -> Vec<NodeId> {
    let mut levels = Vec::with_capacity(widths.len());
    let mut h = x;
    let mut ic = in_ch;
    for (l, &w) in widths.iter().enumerate() {
        h = encoder_level(b, prefix, l, h, ic, w, spec);
        levels.push(h);
        ic = w;
    }
    levels
}

/// Appends level `l` (`width` channels) of encoder `prefix` on `h` (`in_ch` channels: the
/// input for level 0, the previous level's output otherwise) and returns the level's output.
pub fn encoder_level(
    b: &mut Builder,
    prefix: &str,
    l: usize,
    mut h: NodeId,
    in_ch: usize,
    width: usize,
    spec: EncoderSpec,
) -> NodeId {
    let (first_stride, first_kind) = if l == 0 {
        (1, ConvKind::Normal)
    } else {
        match spec.downsample {
            Downsample::MaxPool => {
                h = b.op(&format!("{prefix}.{l}.pool"), Op::MaxPool2x2, vec![h]);
                (1, spec.kind)
            }
            Downsample::StridedConv => (2, spec.kind),
        }
    };
    b.block(
        &format!("{prefix}.{l}.convs"),
        h,
        in_ch,
        width,
        spec.convs_per_level,
        first_stride,
        first_kind,
        spec.kind,
    )
}

/// How a decoder block merges the upsampled map with its skip.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Merge {
    /// `dec.{i}.cat`: concat `[skip, up]`, then convs `2·w → w` (UNet, WNet).
    Concat,
    /// `dec.{i}.add`: element-wise `up + skip`, then convs `w → w` (LNSeg).
    Add,
}

/// Shape of one decoder.
#[derive(Clone, Copy, Debug)]
pub struct DecoderSpec {
    /// Upsampling blocks (4 = back to level 0; 3 = the last one omitted).
    pub blocks: usize,
    /// Conv units after the merge.
    pub convs_per_block: usize,
    /// Interpolation of the upsampling.
    pub mode: ResizeMode,
    /// Skip merge.
    pub merge: Merge,
    /// Conv flavour.
    pub kind: ConvKind,
}

/// Appends a decoder `dec.*` over encoder levels `skips` (shallowest first; the deepest is the
/// decoder's input) and returns its output and that output's width.
pub fn decoder(
    b: &mut Builder,
    skips: &[NodeId],
    widths: &[usize],
    spec: DecoderSpec,
) -> (NodeId, usize) {
    let deepest = skips.len() - 1;
    let mut x = skips[deepest];
    let mut t = deepest;
    for i in 0..spec.blocks {
        t = deepest - 1 - i;
        let p = format!("dec.{i}");
        let up = b.resize_like(&format!("{p}.resize"), x, skips[t], spec.mode);
        let up = b.unit(
            &format!("{p}.up"),
            up,
            widths[t + 1],
            widths[t],
            1,
            spec.kind,
        );
        let (merged, in_ch) = match spec.merge {
            Merge::Concat => (
                b.op(&format!("{p}.cat"), Op::Concat, vec![skips[t], up]),
                2 * widths[t],
            ),
            Merge::Add => (
                b.op(&format!("{p}.add"), Op::Add, vec![up, skips[t]]),
                widths[t],
            ),
        };
        x = b.block(
            &format!("{p}.convs"),
            merged,
            in_ch,
            widths[t],
            spec.convs_per_block,
            1,
            spec.kind,
            spec.kind,
        );
    }
    (x, widths[t])
}

/// Appends the 1×1 `head` conv (`in_ch → 1`, with bias) producing the logit channel.
pub fn head(b: &mut Builder, x: NodeId, in_ch: usize) -> NodeId {
    b.conv("head", x, in_ch, 1, 1, 1, 1, true, 1.0)
}

/// Builds a UNet-S variant with `in_ch` input channels named `input_name`.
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
            convs_per_level: 2,
            downsample: Downsample::MaxPool,
            kind: ConvKind::Separable,
        },
    );
    let (y, w) = decoder(
        &mut b,
        &levels,
        widths,
        DecoderSpec {
            blocks: widths.len() - 1,
            convs_per_block: 2,
            mode: ResizeMode::Bilinear,
            merge: Merge::Concat,
            kind: ConvKind::Separable,
        },
    );
    let out = head(&mut b, y, w);
    b.finish(&[out])
}
