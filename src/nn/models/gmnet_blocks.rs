//! Building blocks of GMNet (seed 001 §4.1.4; Zhou et al. 2021, `Jinfu0913/GMNet`
//! `toolbox/models/GMNet.py`), each named as the reference's `state_dict` under its module
//! path `p`:
//!
//! * [`fuse_block`], the dense part of the deep feature fusion (`Fuseblock` →
//!   `DenseFuseLayer` → `DenseLayer`);
//! * [`cmc`], the multi-scale context block (`CMC` with its `DilationConvB`s: per-axis padded
//!   1×k and k×1 convs as [`Op::ZeroPad2d`] + an unpadded conv, then a 3×3 conv of dilation k);
//! * [`lfe`], the shallow feature fusion (`LFE` with its `ChannelAttention`);
//! * [`decoder_without`], the decoder block without upsampling (`decoder_without`), and
//!   [`decoder`], the same followed by the ×2 bilinear align-corners upsampling.
//!
//! `nn::models::gmnet` assembles them; `tests/gmnet_blocks.rs` checks the blocks and
//! `tests/gmnet.rs` the whole model against the reference code.

use super::layers::{gain, Builder, RELU_GAIN};
use crate::nn::graph::{Activation, Conv2d, NodeId, Op, ResizeMode};
use crate::tensor::Tensor;
use rand_distr::{Distribution, Normal};

/// `BBasicConv2d`: `k×k` conv (no bias, padding `k/2`) `<p>.basicconv.0`, BatchNorm
/// `<p>.basicconv.1`, ReLU `<p>.basicconv.2`.
pub fn bbasic_conv(
    b: &mut Builder,
    p: &str,
    x: NodeId,
    in_ch: usize,
    out_ch: usize,
    k: usize,
) -> NodeId {
    let c = b.conv(
        &format!("{p}.basicconv.0"),
        x,
        in_ch,
        out_ch,
        k,
        1,
        1,
        false,
        RELU_GAIN,
    );
    let n = b.batch_norm(&format!("{p}.basicconv.1"), c, out_ch);
    b.act(&format!("{p}.basicconv.2"), n, Activation::Relu)
}

/// `DenseLayer(in_ch, out_ch, down_factor)` at `p`: `down` (1×1 with bias) to
/// `mid = out_ch / down_factor` channels, four 3×3 [`bbasic_conv`]s `denseblock.{0..3}`, block
/// `i` reading the concat of the earlier blocks' outputs and `down`, then `fuse` (3×3) on
/// `[x, last block]`.
fn dense_layer(
    b: &mut Builder,
    p: &str,
    x: NodeId,
    in_ch: usize,
    out_ch: usize,
    down_factor: usize,
) -> NodeId {
    let mid = out_ch / down_factor;
    let down = b.conv(&format!("{p}.down"), x, in_ch, mid, 1, 1, 1, true, 1.0);
    let mut outs: Vec<NodeId> = Vec::new();
    for i in 0..4 {
        let input = if outs.is_empty() {
            down
        } else {
            let mut parts = outs.clone();
            parts.push(down);
            b.op(&format!("{p}.denseblock.{i}.cat"), Op::Concat, parts)
        };
        let y = bbasic_conv(
            b,
            &format!("{p}.denseblock.{i}"),
            input,
            mid * (i + 1),
            mid,
            3,
        );
        outs.push(y);
    }
    let last = outs[3];
    let cat = b.op(&format!("{p}.cat"), Op::Concat, vec![x, last]);
    bbasic_conv(b, &format!("{p}.fuse"), cat, in_ch + mid, out_ch, 3)
}

/// `Fuseblock` at `p` on same-shaped RGB and thermal features (`in_ch` channels): the
/// reference's `DenseFuseLayer(in_ch, out_ch)` on `(r + t, r · t)`, i.e.
/// `feat = fuse_down_mul(r + t + r·t)`, `fuse_main(res_main(feat) + feat)`, with `res_main` a
/// `DenseLayer(in_ch, in_ch, in_ch / out_ch)` (down factor at least 1 where a narrow model has
/// `in_ch < out_ch`). GMNet uses `out_ch = 64` on layer2/3/4.
pub fn fuse_block(
    b: &mut Builder,
    p: &str,
    rgb: NodeId,
    thermal: NodeId,
    in_ch: usize,
    out_ch: usize,
) -> NodeId {
    let q = format!("{p}.dense");
    let sum = b.op(&format!("{p}.sum"), Op::Add, vec![rgb, thermal]);
    let prod = b.op(&format!("{p}.mul"), Op::BroadcastMul, vec![rgb, thermal]);
    let both = b.op(&format!("{q}.add"), Op::Add, vec![sum, prod]);
    let feat = bbasic_conv(b, &format!("{q}.fuse_down_mul"), both, in_ch, in_ch, 3);
    let res = dense_layer(
        b,
        &format!("{q}.res_main"),
        feat,
        in_ch,
        in_ch,
        (in_ch / out_ch).max(1),
    );
    let r = b.op(&format!("{q}.residual"), Op::Add, vec![res, feat]);
    bbasic_conv(b, &format!("{q}.fuse_main"), r, in_ch, out_ch, 3)
}

/// `LFE` at `p` on RGB features `x1` (`in_ch` channels) and thermal features `x2` of the same
/// size: `m = conv1(max_c(x2))` (7×7, 1 → 1, no bias), `o = x1·σ(m + x1) + m`, `tp` (1×1 with
/// bias, `in_ch → out_ch`), then the channel attention `ca`: `tp · σ(fc2(relu(fc1(max(tp)))))`
/// (`fc1`: `out_ch → out_ch/16`, at least 1, `fc2` back, no biases). GMNet uses `out_ch = 64`.
pub fn lfe(
    b: &mut Builder,
    p: &str,
    x1: NodeId,
    x2: NodeId,
    in_ch: usize,
    out_ch: usize,
) -> NodeId {
    let mx = b.op(&format!("{p}.max"), Op::ChannelMax, vec![x2]);
    let m = b.conv(&format!("{p}.conv1"), mx, 1, 1, 7, 1, 1, false, 1.0);
    let s = b.op(&format!("{p}.att_sum"), Op::BroadcastAdd, vec![m, x1]);
    let att = b.act(&format!("{p}.sigmoid"), s, Activation::Sigmoid);
    let g = b.op(&format!("{p}.att_mul"), Op::BroadcastMul, vec![x1, att]);
    let o = b.op(&format!("{p}.att_add"), Op::BroadcastAdd, vec![g, m]);
    let tp = b.conv(&format!("{p}.tp"), o, in_ch, out_ch, 1, 1, 1, true, 1.0);
    let hidden = (out_ch / 16).max(1);
    let pooled = b.op(&format!("{p}.ca.max_pool"), Op::GlobalMaxPool, vec![tp]);
    let f1 = b.conv(
        &format!("{p}.ca.fc1"),
        pooled,
        out_ch,
        hidden,
        1,
        1,
        1,
        false,
        RELU_GAIN,
    );
    let r = b.act(&format!("{p}.ca.relu1"), f1, Activation::Relu);
    let f2 = b.conv(
        &format!("{p}.ca.fc2"),
        r,
        hidden,
        out_ch,
        1,
        1,
        1,
        false,
        gain(Activation::Sigmoid),
    );
    let w = b.act(&format!("{p}.ca.sigmoid"), f2, Activation::Sigmoid);
    b.op(&format!("{p}.ca.mul"), Op::BroadcastMul, vec![tp, w])
}

/// `decoder_without` at `p` on `ch` channels: three blocks `block{1,2,3}` of a 3×3 conv (no
/// bias) `.0.conv` with BatchNorm `.0.bn` (the reference's `BasicConv2d`, whose ReLU is never
/// applied), a second BatchNorm `.1` and ReLU `.2`, then the residual `x3 + x`.
pub fn decoder_without(b: &mut Builder, p: &str, x: NodeId, ch: usize) -> NodeId {
    let mut y = x;
    for i in 1..=3 {
        let q = format!("{p}.block{i}");
        let c = b.conv(&format!("{q}.0.conv"), y, ch, ch, 3, 1, 1, false, RELU_GAIN);
        let n0 = b.batch_norm(&format!("{q}.0.bn"), c, ch);
        let n1 = b.batch_norm(&format!("{q}.1"), n0, ch);
        y = b.act(&format!("{q}.2"), n1, Activation::Relu);
    }
    b.op(&format!("{p}.residual"), Op::Add, vec![y, x])
}

/// `decoder` at `p` on `ch` channels: [`decoder_without`], then the ×2 bilinear upsampling
/// with `align_corners=True`, here to the size of `like` (the map it is merged with; the same
/// as ×2 at sides divisible by 32, and defined at any size).
pub fn decoder(b: &mut Builder, p: &str, x: NodeId, like: NodeId, ch: usize) -> NodeId {
    let y = decoder_without(b, p, x, ch);
    b.resize_like(
        &format!("{p}.upsample"),
        y,
        like,
        ResizeMode::BilinearAlignCorners,
    )
}

/// A `kh×kw` conv without bias and padding at `name` (Kaiming-normal weights, variance
/// `gain / fan_in`, as [`Builder::conv`]).
fn rect_conv(
    b: &mut Builder,
    name: &str,
    x: NodeId,
    (in_ch, out_ch): (usize, usize),
    (kh, kw): (usize, usize),
    gain: f32,
) -> NodeId {
    let fan_in = in_ch * kh * kw;
    let normal = Normal::new(0.0f32, (gain / fan_in as f32).sqrt()).expect("positive std");
    let data: Vec<f32> = (0..out_ch * fan_in)
        .map(|_| normal.sample(b.rng()))
        .collect();
    let weight = Tensor::new([out_ch, in_ch, kh, kw], data).expect("sized by shape");
    let op = Op::Conv2d(Conv2d {
        weight,
        bias: None,
        stride: 1,
        padding: 0,
        groups: 1,
        activation: Activation::None,
        dilation: 1,
    });
    b.op(name, op, vec![x])
}

/// `DilationConvB(in_ch, out_ch, k, k)` at `p`: `cov.0` = conv 1×k (padding (0, (k−1)/2)) +
/// BN, `cov.1` = conv k×1 (padding ((k−1)/2, 0)) + BN, `cov.2` = conv 3×3 of dilation k
/// (padding k) + BN (the reference's `BasicConv2d`, whose ReLU is never applied).
fn dilation_conv(
    b: &mut Builder,
    p: &str,
    x: NodeId,
    in_ch: usize,
    out_ch: usize,
    k: usize,
) -> NodeId {
    let h = (k - 1) / 2;
    let q = format!("{p}.cov");
    let pad0 = b.op(
        &format!("{q}.0.pad"),
        Op::ZeroPad2d {
            left: h,
            right: h,
            top: 0,
            bottom: 0,
        },
        vec![x],
    );
    let c0 = rect_conv(
        b,
        &format!("{q}.0.conv"),
        pad0,
        (in_ch, out_ch),
        (1, k),
        1.0,
    );
    let n0 = b.batch_norm(&format!("{q}.0.bn"), c0, out_ch);
    let pad1 = b.op(
        &format!("{q}.1.pad"),
        Op::ZeroPad2d {
            left: 0,
            right: 0,
            top: h,
            bottom: h,
        },
        vec![n0],
    );
    let c1 = rect_conv(
        b,
        &format!("{q}.1.conv"),
        pad1,
        (out_ch, out_ch),
        (k, 1),
        1.0,
    );
    let n1 = b.batch_norm(&format!("{q}.1.bn"), c1, out_ch);
    let c2 = b.conv(
        &format!("{q}.2.conv"),
        n1,
        out_ch,
        out_ch,
        3,
        1,
        1,
        false,
        1.0,
    );
    if let Op::Conv2d(c) = &mut b.graph.nodes[c2].op {
        c.dilation = k;
        c.padding = k;
    }
    b.batch_norm(&format!("{q}.2.bn"), c2, out_ch)
}

/// `CMC(ch)` at `p`: `down` (1×1 with bias) to `mid = ch/4` (at least 1) channels, three
/// [`dilation_conv`]s `denseblock.{0,1,2}` with k = 3, 5, 7, block `i` reading the concat of
/// the earlier blocks' outputs and `down`, then `fuse` ([`bbasic_conv`] 3×3) on
/// `[x, last block]` back to `ch`.
pub fn cmc(b: &mut Builder, p: &str, x: NodeId, ch: usize) -> NodeId {
    let mid = (ch / 4).max(1);
    let down = b.conv(&format!("{p}.down"), x, ch, mid, 1, 1, 1, true, 1.0);
    let mut outs: Vec<NodeId> = Vec::new();
    for i in 0..3 {
        let input = if outs.is_empty() {
            down
        } else {
            let mut parts = outs.clone();
            parts.push(down);
            b.op(&format!("{p}.denseblock.{i}.cat"), Op::Concat, parts)
        };
        let y = dilation_conv(
            b,
            &format!("{p}.denseblock.{i}"),
            input,
            mid * (i + 1),
            mid,
            2 * i + 3,
        );
        outs.push(y);
    }
    let cat = b.op(&format!("{p}.cat"), Op::Concat, vec![x, outs[2]]);
    bbasic_conv(b, &format!("{p}.fuse"), cat, ch + mid, ch, 3)
}
