//! RTFNet18 (seed 001 §4.1.3; Sun et al., RA-L 2019, `yuxiangsun/RTFNet` `model/RTFNet.py`):
//! two ResNet-18 encoders, thermal fused one-way into RGB by addition after the stem and after
//! every layer, and a decoder of five upsampling stages without skip connections.
//!
//! Graph (training form; names are the original's `state_dict` keys):
//!
//! * inputs, in this order: `thermal` (1 channel), `rgb` (3 channels); values in [0, 1].
//! * encoders `encoder_thermal_*` and `encoder_rgb_*`: torchvision ResNet-18 with the
//!   original's attribute names (`encoder_rgb_conv1`, `encoder_rgb_bn1`,
//!   `encoder_rgb_layer1.0.conv1`, …; see [`super::resnet`]); the thermal `conv1` takes one
//!   channel (§4.1.3; the original initialises it with the mean of the RGB filters).
//! * fusion as the original's `forward`: `rgb = relu(bn1(conv1(rgb))) + thermal_stem`, then both
//!   streams are max-pooled on their own; after `layer1 … layer3` `rgb = rgb + thermal`; after
//!   `layer4` `fuse = rgb + thermal`.
//! * decoder `deconv1 … deconv5`: each two `TransBottleneck`s, `inplanes → inplanes` then
//!   `inplanes → planes` with stride 2; planes `w₃/2, w₃/4, w₃/8, w₃/16` (256, 128, 64, 32)
//!   and `n_class = 1` for `deconv5`. A TransBottleneck `deconvK.i` is `conv1` (1×1) →
//!   `bn1` → ReLU → `conv2` (3×3) → `bn2` → ReLU → `conv3` → `bn3`, plus the residual, then
//!   ReLU; `conv3` is a 2×2/2 transposed conv in the upsampling block (a 3×3 conv otherwise),
//!   whose residual is `upsample.0` (2×2/2 transposed conv) → `upsample.1` (BatchNorm).
//! * `output_conv`: the extra output layer §4.1.3 adds because the original ends in a ReLU —
//!   a 1×1 conv with bias, 1 → 1 channel, giving the logit.
//! * `resize`: bilinear to the input size. The original needs sides divisible by 32 (five
//!   halvings, five doublings); then this is the identity, otherwise the decoder's
//!   `32·⌈h/32⌉ × 32·⌈w/32⌉` map is interpolated to `h × w`.
//!
//! Widths: `w₀ … w₃` of the ResNet layers (default torchvision's 64, 128, 256, 512). Default
//! parameters: 30 993 143 (Table 5.1: 31.00 M).

use super::layers::{Builder, RELU_GAIN};
use super::resnet::{layer, stem, stem_pool, ResNetDepth, ResNetNames};
use crate::nn::graph::{Activation, Graph, NodeId, Op, ResizeMode};

/// Output classes of the decoder (`n_class`; seed 001 has one foreground class).
const N_CLASS: usize = 1;

/// One `TransBottleneck` `p` (`in_ch → planes`); `upsample` makes it the stride-2 block with
/// the transposed-conv residual.
fn trans_bottleneck(
    b: &mut Builder,
    p: &str,
    x: NodeId,
    in_ch: usize,
    planes: usize,
    upsample: bool,
) -> NodeId {
    let c1 = b.conv(
        &format!("{p}.conv1"),
        x,
        in_ch,
        planes,
        1,
        1,
        1,
        false,
        RELU_GAIN,
    );
    let b1 = b.batch_norm(&format!("{p}.bn1"), c1, planes);
    let r1 = b.act(&format!("{p}.relu1"), b1, Activation::Relu);
    let c2 = b.conv(
        &format!("{p}.conv2"),
        r1,
        planes,
        planes,
        3,
        1,
        1,
        false,
        RELU_GAIN,
    );
    let b2 = b.batch_norm(&format!("{p}.bn2"), c2, planes);
    let r2 = b.act(&format!("{p}.relu2"), b2, Activation::Relu);
    let (c3, residual) = if upsample {
        let c3 = b.conv_transpose(&format!("{p}.conv3"), r2, planes, planes, 2, 2, 1.0);
        let u = b.conv_transpose(&format!("{p}.upsample.0"), x, in_ch, planes, 2, 2, 1.0);
        (c3, b.batch_norm(&format!("{p}.upsample.1"), u, planes))
    } else {
        let c3 = b.conv(
            &format!("{p}.conv3"),
            r2,
            planes,
            planes,
            3,
            1,
            1,
            false,
            1.0,
        );
        (c3, x)
    };
    let b3 = b.batch_norm(&format!("{p}.bn3"), c3, planes);
    let sum = b.op(&format!("{p}.add"), Op::Add, vec![b3, residual]);
    b.act(&format!("{p}.relu"), sum, Activation::Relu)
}

/// Builds RTFNet with a ResNet of `depth` and layer widths `widths` (4 values).
pub fn build(depth: ResNetDepth, widths: &[usize], seed: u64) -> Graph {
    let mut b = Builder::new(seed);
    let t = b.input("thermal", 1);
    let rgb = b.input("rgb", 3);
    let nt = ResNetNames {
        prefix: "encoder_thermal",
        sep: "_",
    };
    let nr = ResNetNames {
        prefix: "encoder_rgb",
        sep: "_",
    };
    let st = stem(&mut b, nt, t, 1, widths[0]);
    let sr = stem(&mut b, nr, rgb, 3, widths[0]);
    let fused = b.op("fuse.stem", Op::Add, vec![sr, st]);
    let mut r = stem_pool(&mut b, nr, fused);
    let mut th = stem_pool(&mut b, nt, st);
    let mut ic = widths[0];
    for (l, &w) in widths.iter().enumerate() {
        r = layer(&mut b, nr, l + 1, depth, r, ic, w);
        th = layer(&mut b, nt, l + 1, depth, th, ic, w);
        r = b.op(&format!("fuse.layer{}", l + 1), Op::Add, vec![r, th]);
        ic = w;
    }
    let mut x = r;
    let mut inplanes = widths[3];
    for k in 1..=5 {
        let planes = if k == 5 {
            N_CLASS
        } else {
            (inplanes / 2).max(1)
        };
        x = trans_bottleneck(
            &mut b,
            &format!("deconv{k}.0"),
            x,
            inplanes,
            inplanes,
            false,
        );
        x = trans_bottleneck(&mut b, &format!("deconv{k}.1"), x, inplanes, planes, true);
        inplanes = planes;
    }
    let logit = b.conv("output_conv", x, N_CLASS, 1, 1, 1, 1, true, 1.0);
    let out = b.resize_like("resize", logit, t, ResizeMode::Bilinear);
    b.finish(&[out])
}
