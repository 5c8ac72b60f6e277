//! SA-Gate (seed 001 §4.1.6; Chen et al., ECCV 2020, "Bi-directional Cross-Modality Feature
//! Propagation with Separation-and-Aggregation Gate"; charlesCXK/RGBD_Semantic_Segmentation_PyTorch
//! `model/SA-Gate.nyu/{network,dual_resnet,net_util}.py`): a dual ResNet encoder whose two
//! streams (RGB and, in place of the original's HHA depth, thermal) are rectified and merged by
//! an SA-Gate after every layer, and a DeepLabV3+ head on the merged features.
//!
//! Graph (training form; names are the reference `DeepLab` module's `state_dict` keys):
//!
//! * inputs, in this order: `thermal` (1 channel), `rgb` (3 channels); values in [0, 1].
//! * `backbone` (`DualResNet` with `DualBasicBlock`s): stem `conv1` / `hha_conv1` (7×7/2;
//!   the thermal one takes 1 channel) → `bn1` / `hha_bn1` → ReLU → 3×3/2 max-pool per stream;
//!   `layer1 … layer4` of widths `w₀ … w₃`, block `layerL.i` holding both streams' BasicBlocks
//!   (`conv1`, `bn1`, `conv2`, `bn2`, `downsample.{0,1}` for RGB; the same with an `hha_`
//!   prefix for thermal). As `DeepLab._nostride_dilate` does, `layer4` keeps stride 1 and its
//!   3×3 convs are dilated `2, 4, 8, …` block by block (output stride 16).
//! * `backbone.sagates.L` after `layerL+1`: two feature-separation parts `fsp_rgb` (guide
//!   thermal, main RGB) and `fsp_hha` (guide RGB, main thermal), each
//!   `main + σ(fc.2(relu(fc.0(avgpool(cat(guide, main))))))·guide` with `fc.0` a linear layer
//!   `2c → c/16` and `fc.2` one `c/16 → c`; then the aggregation gate: 1×1 convs `gate_rgb`,
//!   `gate_hha` (`2c → 1`, bias) on `cat(rec_rgb, rec_hha)`, a softmax over the two maps,
//!   `merge = rgb·a_rgb + thermal·a_hha`; the streams go on as `relu((x + merge)/2)`.
//! * `head` (DeepLabV3+): `aspp` on `merge₃` — `map_convs.0` (1×1) and `map_convs.1…3`
//!   (3×3, dilations 6, 12, 18) to `h` channels each, concatenated, `map_bn` → LeakyReLU(0.01)
//!   → `red_conv` (1×1, `4h → h`), plus the image-pooling branch (global mean →
//!   `global_pooling_conv` → `global_pooling_bn` → LeakyReLU → `pool_red_conv`) broadcast-added,
//!   then `red_bn` → LeakyReLU; `reduce` (1×1 `w₀ → 48`, BN, ReLU) on `merge₀`; the ASPP output
//!   resized (bilinear, align corners) to `merge₀`'s size, concatenated with it, `last_conv`
//!   (3×3 `h + 48 → h`, BN, ReLU, 3×3 `h → h`, BN, ReLU, dropout 0.1) and `classify` (1×1,
//!   bias) to the one logit channel.
//! * `head.auxlayer` (`_FCNHead`, absent in SAGate18-1L): 3×3 `w₃ → w₃/4`, BN, ReLU, dropout
//!   0.1, 1×1 `w₃/4 → 1` (bias) on `merge₃`, for the auxiliary loss (weight 0.2).
//! * outputs: `pred` (output 0) and `aux` (output 1), both resized (bilinear, align corners)
//!   to the input size, as the reference's `forward`.
//!
//! Widths `[w₀, w₁, w₂, w₃, h]`, default `[32, 64, 128, 256, 256]`: half of torchvision's
//! ResNet widths and the reference head's 256 — the reading of Table 5.1's 9.82 / 9.67 /
//! 14.99 M that docs/models.md derives (torchvision widths give 28.5 M for SAGate18). Where
//! the reference differs from this graph: its `downsample` and `hha_downsample` are one shared
//! module (its `state_dict` lists both keys, so it loads; training here keeps them apart), and
//! its `Dropout2d` drops whole channels where [`Op::Dropout`] drops elements (training only).

use super::layers::{Builder, RELU_GAIN};
use super::mit::linear;
use super::resnet::{ResNetDepth, STEM_POOL};
use crate::nn::graph::{Activation, Graph, NodeId, Op, ResizeMode, SizeRef};

/// Output classes (seed 001 has one foreground class).
const N_CLASS: usize = 1;
/// FilterLayer's channel reduction.
const REDUCTION: usize = 16;
/// Channels of the head's low-level `reduce` branch.
const LOW_LEVEL: usize = 48;
/// ASPP dilation rates (the reference `Head` passes `[6, 12, 18]`).
const ASPP_RATES: [usize; 3] = [6, 12, 18];
/// Slope of the ASPP's `nn.LeakyReLU()` (PyTorch default).
const ASPP_SLOPE: f32 = 0.01;
/// Keep probability of the head's dropouts (`Dropout2d(0.1)`, `Dropout(0.1)`).
const KEEP: f32 = 0.9;

/// Node name of the auxiliary output (graph output 1 of SAGate18 / SAGate34).
pub const AUX_OUTPUT: &str = "aux";

/// Default widths `[w₀, w₁, w₂, w₃, h]` (see the module docs).
pub const DEFAULT_WIDTHS: [usize; 5] = [32, 64, 128, 256, 256];

/// Sets the dilation of conv node `id` and pads it to keep the size (`padding = dilation` for a
/// 3×3 kernel), as the reference's `_nostride_dilate` and ASPP do.
fn dilate(b: &mut Builder, id: NodeId, dilation: usize) {
    if let Op::Conv2d(c) = &mut b.graph.nodes[id].op {
        c.dilation = dilation;
        c.padding = dilation * (c.kernel().0 / 2);
    }
}

/// How one `DualBasicBlock` runs: stride and dilation of its 3×3 convs, and whether it has a
/// `downsample` shortcut (decided, as in the reference, before layer4 loses its stride).
#[derive(Clone, Copy)]
struct BlockGeometry {
    stride: usize,
    dilation: usize,
    downsample: bool,
}

/// One stream of a `DualBasicBlock`: `{p}.{s}conv1 … {s}downsample` with `s` = "" (RGB) or
/// "hha_" (thermal).
fn basic_block_stream(
    b: &mut Builder,
    (p, s): (&str, &str),
    x: NodeId,
    in_ch: usize,
    out_ch: usize,
    geo: BlockGeometry,
) -> NodeId {
    let BlockGeometry {
        stride, dilation, ..
    } = geo;
    let c1 = b.conv(
        &format!("{p}.{s}conv1"),
        x,
        in_ch,
        out_ch,
        3,
        stride,
        1,
        false,
        RELU_GAIN,
    );
    dilate(b, c1, dilation);
    let b1 = b.batch_norm(&format!("{p}.{s}bn1"), c1, out_ch);
    let r1 = b.act(&format!("{p}.{s}relu1"), b1, Activation::Relu);
    let c2 = b.conv(
        &format!("{p}.{s}conv2"),
        r1,
        out_ch,
        out_ch,
        3,
        1,
        1,
        false,
        1.0,
    );
    dilate(b, c2, dilation);
    let b2 = b.batch_norm(&format!("{p}.{s}bn2"), c2, out_ch);
    let shortcut = if geo.downsample {
        let d = b.conv(
            &format!("{p}.{s}downsample.0"),
            x,
            in_ch,
            out_ch,
            1,
            stride,
            1,
            false,
            1.0,
        );
        b.batch_norm(&format!("{p}.{s}downsample.1"), d, out_ch)
    } else {
        x
    };
    let sum = b.op(&format!("{p}.{s}add"), Op::Add, vec![b2, shortcut]);
    b.act(&format!("{p}.{s}relu"), sum, Activation::Relu)
}

/// Feature separation part `p` (`FSP`): `main + filter(cat(guide, main))·guide`.
fn fsp(b: &mut Builder, p: &str, guide: NodeId, main: NodeId, c: usize) -> NodeId {
    let hidden = (c / REDUCTION).max(1);
    let cat = b.op(&format!("{p}.cat"), Op::Concat, vec![guide, main]);
    let pool = b.op(
        &format!("{p}.filter.avg_pool"),
        Op::GlobalAvgPool,
        vec![cat],
    );
    let f0 = linear(b, &format!("{p}.filter.fc.0"), pool, 2 * c, hidden, true);
    let f1 = b.act(&format!("{p}.filter.fc.1"), f0, Activation::Relu);
    let f2 = linear(b, &format!("{p}.filter.fc.2"), f1, hidden, c, true);
    let w = b.act(&format!("{p}.filter.fc.3"), f2, Activation::Sigmoid);
    let g = b.op(&format!("{p}.mul"), Op::BroadcastMul, vec![guide, w]);
    b.op(&format!("{p}.add"), Op::Add, vec![main, g])
}

/// SA-Gate `p` on the streams `(rgb, hha)` of `c` channels: returns the two streams going on
/// and the merged feature.
fn sa_gate(b: &mut Builder, p: &str, rgb: NodeId, hha: NodeId, c: usize) -> [NodeId; 3] {
    let rec_rgb = fsp(b, &format!("{p}.fsp_rgb"), hha, rgb, c);
    let rec_hha = fsp(b, &format!("{p}.fsp_hha"), rgb, hha, c);
    let cat = b.op(&format!("{p}.cat"), Op::Concat, vec![rec_rgb, rec_hha]);
    let gl = b.conv(&format!("{p}.gate_rgb"), cat, 2 * c, 1, 1, 1, 1, true, 1.0);
    let gr = b.conv(&format!("{p}.gate_hha"), cat, 2 * c, 1, 1, 1, 1, true, 1.0);
    let both = b.op(&format!("{p}.attention"), Op::Concat, vec![gl, gr]);
    let att = b.op(&format!("{p}.softmax"), Op::Softmax, vec![both]);
    let al = b.op(
        &format!("{p}.attention_l"),
        Op::Slice { start: 0, len: 1 },
        vec![att],
    );
    let ar = b.op(
        &format!("{p}.attention_r"),
        Op::Slice { start: 1, len: 1 },
        vec![att],
    );
    let ml = b.op(&format!("{p}.merge_l"), Op::BroadcastMul, vec![rgb, al]);
    let mr = b.op(&format!("{p}.merge_r"), Op::BroadcastMul, vec![hha, ar]);
    let merge = b.op(&format!("{p}.merge"), Op::Add, vec![ml, mr]);
    let mut out = |name: &str, x: NodeId| {
        let s = b.op(&format!("{p}.{name}_sum"), Op::Add, vec![x, merge]);
        let h = b.op(
            &format!("{p}.{name}_half"),
            Op::Affine {
                scale: 0.5,
                shift: 0.0,
            },
            vec![s],
        );
        b.act(&format!("{p}.{name}_relu"), h, Activation::Relu)
    };
    let rgb_out = out("rgb_out", rgb);
    let hha_out = out("hha_out", hha);
    [rgb_out, hha_out, merge]
}

/// Dual ResNet encoder with SA-Gates: the merged features of the four layers.
fn backbone(
    b: &mut Builder,
    depth: ResNetDepth,
    widths: &[usize],
    thermal: NodeId,
    rgb: NodeId,
) -> [NodeId; 4] {
    let w0 = widths[0];
    let mut stem = |s: &str, x: NodeId, in_ch: usize| {
        let c = b.conv(
            &format!("backbone.{s}conv1"),
            x,
            in_ch,
            w0,
            7,
            2,
            1,
            false,
            RELU_GAIN,
        );
        let n = b.batch_norm(&format!("backbone.{s}bn1"), c, w0);
        let r = b.act(&format!("backbone.{s}relu"), n, Activation::Relu);
        b.op(&format!("backbone.{s}maxpool"), STEM_POOL.op(), vec![r])
    };
    let mut x_rgb = stem("", rgb, 3);
    let mut x_hha = stem("hha_", thermal, 1);
    let mut merges = [0; 4];
    let mut ic = w0;
    for (l, &w) in widths[..4].iter().enumerate() {
        let last = l == 3;
        for i in 0..depth.blocks()[l] {
            let p = format!("backbone.layer{}.{i}", l + 1);
            let in_ch = if i == 0 { ic } else { w };
            // torchvision's stride 2 on the first block of layers 2–4 (with a downsample);
            // layer4 as `_nostride_dilate` leaves it: stride 1, dilation 2, 4, 8, … per block.
            let first_stride = if i == 0 && l > 0 { 2 } else { 1 };
            let geo = BlockGeometry {
                stride: if last { 1 } else { first_stride },
                dilation: if last { 2 << i } else { 1 },
                downsample: i == 0 && (first_stride != 1 || in_ch != w),
            };
            x_rgb = basic_block_stream(b, (&p, ""), x_rgb, in_ch, w, geo);
            x_hha = basic_block_stream(b, (&p, "hha_"), x_hha, in_ch, w, geo);
        }
        let [r, h, m] = sa_gate(b, &format!("backbone.sagates.{l}"), x_rgb, x_hha, w);
        (x_rgb, x_hha, merges[l]) = (r, h, m);
        ic = w;
    }
    merges
}

/// Dense conv `name` (no bias) → BatchNorm `bn` → activation `act_name`.
#[allow(clippy::too_many_arguments)]
fn conv_bn_act(
    b: &mut Builder,
    (conv, bn, act_name): (&str, &str, &str),
    x: NodeId,
    in_ch: usize,
    out_ch: usize,
    k: usize,
    act: Activation,
) -> NodeId {
    let c = b.conv(
        conv,
        x,
        in_ch,
        out_ch,
        k,
        1,
        1,
        false,
        super::layers::gain(act),
    );
    let n = b.batch_norm(bn, c, out_ch);
    b.act(act_name, n, act)
}

/// DeepLabV3+'s ASPP on `x` (`c` channels) to `h` channels.
fn aspp(b: &mut Builder, x: NodeId, c: usize, h: usize) -> NodeId {
    let leaky = Activation::LeakyRelu(ASPP_SLOPE);
    let g = super::layers::gain(leaky);
    let mut maps = vec![b.conv("head.aspp.map_convs.0", x, c, h, 1, 1, 1, false, g)];
    for (k, &rate) in ASPP_RATES.iter().enumerate() {
        let m = b.conv(
            &format!("head.aspp.map_convs.{}", k + 1),
            x,
            c,
            h,
            3,
            1,
            1,
            false,
            g,
        );
        dilate(b, m, rate);
        maps.push(m);
    }
    let cat = b.op("head.aspp.cat", Op::Concat, maps);
    let bn = b.batch_norm("head.aspp.map_bn", cat, 4 * h);
    let a = b.act("head.aspp.map_act", bn, leaky);
    let red = b.conv("head.aspp.red_conv", a, 4 * h, h, 1, 1, 1, false, 1.0);
    let pool = b.op("head.aspp.global_pool", Op::GlobalAvgPool, vec![x]);
    let pc = b.conv(
        "head.aspp.global_pooling_conv",
        pool,
        c,
        h,
        1,
        1,
        1,
        false,
        g,
    );
    let pb = b.batch_norm("head.aspp.global_pooling_bn", pc, h);
    let pa = b.act("head.aspp.global_pooling_act", pb, leaky);
    let pr = b.conv("head.aspp.pool_red_conv", pa, h, h, 1, 1, 1, false, 1.0);
    let sum = b.op("head.aspp.pool_add", Op::BroadcastAdd, vec![red, pr]);
    let rb = b.batch_norm("head.aspp.red_bn", sum, h);
    b.act("head.aspp.red_act", rb, leaky)
}

/// Builds SA-Gate over a ResNet of `depth` with widths `[w₀, w₁, w₂, w₃, h]`; `aux` adds the
/// auxiliary head (graph output 1). `seed` fixes every initial value.
pub fn build(depth: ResNetDepth, widths: &[usize], aux: bool, seed: u64) -> Graph {
    let mut b = Builder::new(seed);
    let thermal = b.input("thermal", 1);
    let rgb = b.input("rgb", 3);
    let merges = backbone(&mut b, depth, widths, thermal, rgb);
    let (w0, w3, h) = (widths[0], widths[3], widths[4]);
    let f = aspp(&mut b, merges[3], w3, h);
    let relu = Activation::Relu;
    let low = conv_bn_act(
        &mut b,
        ("head.reduce.0", "head.reduce.1", "head.reduce.2"),
        merges[0],
        w0,
        LOW_LEVEL,
        1,
        relu,
    );
    let up = b.resize_like(
        "head.upsample",
        f,
        merges[0],
        ResizeMode::BilinearAlignCorners,
    );
    let cat = b.op("head.cat", Op::Concat, vec![up, low]);
    let l0 = conv_bn_act(
        &mut b,
        ("head.last_conv.0", "head.last_conv.1", "head.last_conv.2"),
        cat,
        h + LOW_LEVEL,
        h,
        3,
        relu,
    );
    let l1 = conv_bn_act(
        &mut b,
        ("head.last_conv.3", "head.last_conv.4", "head.last_conv.5"),
        l0,
        h,
        h,
        3,
        relu,
    );
    let drop = b.op("head.last_conv.6", Op::Dropout { keep: KEEP }, vec![l1]);
    let logit = b.conv("head.classify", drop, h, N_CLASS, 1, 1, 1, true, 1.0);
    let resize = Op::Resize {
        mode: ResizeMode::BilinearAlignCorners,
        size: SizeRef::Like(thermal),
    };
    let pred = b.op("pred", resize.clone(), vec![logit]);
    let mut outputs = vec![pred];
    if aux {
        let inter = (w3 / 4).max(1);
        let a = conv_bn_act(
            &mut b,
            (
                "head.auxlayer.block.0",
                "head.auxlayer.block.1",
                "head.auxlayer.block.2",
            ),
            merges[3],
            w3,
            inter,
            3,
            relu,
        );
        let d = b.op("head.auxlayer.block.3", Op::Dropout { keep: KEEP }, vec![a]);
        let al = b.conv(
            "head.auxlayer.block.4",
            d,
            inter,
            N_CLASS,
            1,
            1,
            1,
            true,
            1.0,
        );
        outputs.push(b.op(AUX_OUTPUT, resize, vec![al]));
    }
    b.finish(&outputs)
}
