//! SegFormer's Mix Transformer encoder (MiT-b0, MiT-b2; Xie et al. 2021), the backbone of CMX
//! (seed 001 §4.1.5), built from the token ops with **SegFormer's parameter names**, so a
//! checkpoint of `mix_transformer.py` (or CMX's `dual_segformer.py`) loads after a plain
//! safetensors conversion.
//!
//! Per stage `s = 1…4` (names relative to the encoder's prefix):
//!
//! * `patch_embed{s}`: overlapping patch embedding, `proj` (conv 7×7 stride 4 for stage 1,
//!   3×3 stride 2 after; padding `k/2`; bias) then `norm` (LayerNorm, ε 1e-5);
//! * `block{s}.{j}`: `depths[s]` transformer blocks, `x + attn(norm1(x))` then
//!   `x + mlp(norm2(x))` (LayerNorm ε 1e-6), with
//!   * `attn`: efficient self-attention with spatial reduction `R = sr_ratios[s]`: `q`
//!     (linear), for `R > 1` the keys and values are computed from `sr` (conv `R×R` stride `R`,
//!     bias) → `norm` (LayerNorm ε 1e-5), `kv` (linear to 2C), multi-head attention
//!     ([`Op::Attention`]), `proj` (linear);
//!   * `mlp`: Mix-FFN, `fc1` (linear to 4C) → `dwconv.dwconv` (depthwise 3×3, bias) → GELU →
//!     `fc2` (linear back to C);
//! * `norm{s}`: LayerNorm (ε 1e-6), the stage output.
//!
//! Tokens stay in the NCHW tensor (token `y·W + x` = pixel `(y, x)`), so the reshapes between
//! `B×N×C` and `B×C×H×W` of the reference are identities here. Every linear layer of MiT has a
//! bias (`qkv_bias=True` in SegFormer's `mit_b*`). Drop-path and dropout are identity at
//! inference and omitted.
//!
//! Initialisation (seeded, like the rest of the zoo): linear and conv weights normal with
//! variance `1/fan_in`, biases uniform in `±1/√fan_in`, LayerNorm `γ ∈ U(0.6, 1.4)`,
//! `β ∈ U(−0.2, 0.2)` (away from the identity so the tests exercise them). SegFormer's own
//! `trunc_normal(0.02)` init is for training from scratch and matters only there.

use super::layers::Builder;
use crate::nn::graph::{Activation, Conv2d, LayerNorm, NodeId, Op};
use crate::tensor::Tensor;
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// The hyper-parameters of one MiT variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MitSpec {
    /// Channels of each stage.
    pub embed_dims: [usize; 4],
    /// Attention heads of each stage.
    pub heads: [usize; 4],
    /// Transformer blocks per stage.
    pub depths: [usize; 4],
    /// Spatial-reduction ratio of each stage's attention.
    pub sr_ratios: [usize; 4],
    /// Mix-FFN hidden width / channels.
    pub mlp_ratio: usize,
}

/// MiT-b0 (SegFormer `mit_b0`).
pub const MIT_B0: MitSpec = MitSpec {
    embed_dims: [32, 64, 160, 256],
    heads: [1, 2, 5, 8],
    depths: [2, 2, 2, 2],
    sr_ratios: [8, 4, 2, 1],
    mlp_ratio: 4,
};

/// MiT-b2 (SegFormer `mit_b2`).
pub const MIT_B2: MitSpec = MitSpec {
    embed_dims: [64, 128, 320, 512],
    heads: [1, 2, 5, 8],
    depths: [3, 4, 6, 3],
    sr_ratios: [8, 4, 2, 1],
    mlp_ratio: 4,
};

/// LayerNorm ε of the blocks and stage norms (`partial(nn.LayerNorm, eps=1e-6)`).
pub const BLOCK_LN_EPS: f32 = 1e-6;
/// LayerNorm ε of the patch embeddings and the attention's `norm` (`nn.LayerNorm` default).
pub const DEFAULT_LN_EPS: f32 = 1e-5;

/// Smallest input side MiT accepts: stage 1 must leave at least `sr_ratios[0] = 8` tokens per
/// side for its spatial-reduction conv (`⌊(h − 1)/4⌋ + 1 ≥ 8`).
pub const MIN_SIZE: usize = 29;

/// A seeded conv with bias: weights `N(0, 1/fan_in)`, bias `U(±1/√fan_in)`.
#[allow(clippy::too_many_arguments)]
pub fn conv(
    b: &mut Builder,
    name: &str,
    x: NodeId,
    in_ch: usize,
    out_ch: usize,
    k: usize,
    stride: usize,
    padding: usize,
    groups: usize,
) -> NodeId {
    let c = seeded_conv(b, in_ch, out_ch, k, stride, padding, groups, true);
    b.op(name, Op::Conv2d(c), vec![x])
}

/// A seeded 1×1 conv without bias, weights `N(0, 1/fan_in)` (e.g. CMX's ChannelEmbed
/// `residual`).
pub fn conv_no_bias(b: &mut Builder, name: &str, x: NodeId, in_ch: usize, out_ch: usize) -> NodeId {
    let c = seeded_conv(b, in_ch, out_ch, 1, 1, 0, 1, false);
    b.op(name, Op::Conv2d(c), vec![x])
}

/// A seeded linear layer `in_f → out_f` (see [`Op::Linear`]).
pub fn linear(
    b: &mut Builder,
    name: &str,
    x: NodeId,
    in_f: usize,
    out_f: usize,
    bias: bool,
) -> NodeId {
    let c = seeded_conv(b, in_f, out_f, 1, 1, 0, 1, bias);
    b.op(name, Op::Linear(c), vec![x])
}

/// A seeded LayerNorm over `ch` channels.
pub fn layer_norm(b: &mut Builder, name: &str, x: NodeId, ch: usize, eps: f32) -> NodeId {
    let rng = b.rng();
    let gamma = (0..ch).map(|_| rng.random_range(0.6..1.4)).collect();
    let beta = (0..ch).map(|_| rng.random_range(-0.2..0.2)).collect();
    b.op(name, Op::LayerNorm(LayerNorm { gamma, beta, eps }), vec![x])
}

#[allow(clippy::too_many_arguments)]
fn seeded_conv(
    b: &mut Builder,
    in_ch: usize,
    out_ch: usize,
    k: usize,
    stride: usize,
    padding: usize,
    groups: usize,
    bias: bool,
) -> Conv2d {
    let fan_in = in_ch / groups * k * k;
    let rng = b.rng();
    let normal = Normal::new(0.0f32, (1.0 / fan_in as f32).sqrt()).expect("positive std");
    let data: Vec<f32> = (0..out_ch * fan_in).map(|_| normal.sample(rng)).collect();
    let bound = 1.0 / (fan_in as f32).sqrt();
    let bias = bias.then(|| {
        (0..out_ch)
            .map(|_| rng.random_range(-bound..bound))
            .collect()
    });
    Conv2d {
        weight: Tensor::new([out_ch, in_ch / groups, k, k], data).expect("sized by shape"),
        bias,
        stride,
        padding,
        groups,
        activation: Activation::None,
        dilation: 1,
    }
}

/// SegFormer's efficient self-attention `<p>.{q, sr, norm, kv, proj}` on tokens `x` of `dim`
/// channels (see the module docs).
pub fn attention(
    b: &mut Builder,
    p: &str,
    x: NodeId,
    dim: usize,
    heads: usize,
    sr: usize,
) -> NodeId {
    let q = linear(b, &format!("{p}.q"), x, dim, dim, true);
    let src = if sr > 1 {
        let r = conv(b, &format!("{p}.sr"), x, dim, dim, sr, sr, 0, 1);
        layer_norm(b, &format!("{p}.norm"), r, dim, DEFAULT_LN_EPS)
    } else {
        x
    };
    let kv = linear(b, &format!("{p}.kv"), src, dim, 2 * dim, true);
    let a = b.op(&format!("{p}.attend"), Op::Attention { heads }, vec![q, kv]);
    linear(b, &format!("{p}.proj"), a, dim, dim, true)
}

/// Mix-FFN `<p>.{fc1, dwconv.dwconv, act, fc2}` with `hidden` channels.
pub fn mix_ffn(b: &mut Builder, p: &str, x: NodeId, dim: usize, hidden: usize) -> NodeId {
    let h = linear(b, &format!("{p}.fc1"), x, dim, hidden, true);
    let d = conv(
        b,
        &format!("{p}.dwconv.dwconv"),
        h,
        hidden,
        hidden,
        3,
        1,
        1,
        hidden,
    );
    let a = b.op(&format!("{p}.act"), Op::Gelu, vec![d]);
    linear(b, &format!("{p}.fc2"), a, hidden, dim, true)
}

/// One transformer block `<p>.{norm1, attn, norm2, mlp}` with its two residual sums.
pub fn block(
    b: &mut Builder,
    p: &str,
    x: NodeId,
    dim: usize,
    heads: usize,
    sr: usize,
    mlp_ratio: usize,
) -> NodeId {
    let n1 = layer_norm(b, &format!("{p}.norm1"), x, dim, BLOCK_LN_EPS);
    let a = attention(b, &format!("{p}.attn"), n1, dim, heads, sr);
    let x = b.op(&format!("{p}.add1"), Op::Add, vec![x, a]);
    let n2 = layer_norm(b, &format!("{p}.norm2"), x, dim, BLOCK_LN_EPS);
    let m = mix_ffn(b, &format!("{p}.mlp"), n2, dim, dim * mlp_ratio);
    b.op(&format!("{p}.add2"), Op::Add, vec![x, m])
}

/// Stage `s` (0-based) of encoder `prefix` (`""`, `"backbone."`, `"backbone.extra_"`, …) on
/// `x` of `in_ch` channels: `{prefix}patch_embed{s+1}`, `{prefix}block{s+1}.*`,
/// `{prefix}norm{s+1}`. Returns the stage output (`embed_dims[s]` channels).
pub fn stage(
    b: &mut Builder,
    prefix: &str,
    s: usize,
    x: NodeId,
    in_ch: usize,
    spec: &MitSpec,
) -> NodeId {
    let dim = spec.embed_dims[s];
    let (k, stride) = if s == 0 { (7, 4) } else { (3, 2) };
    let pe = format!("{prefix}patch_embed{}", s + 1);
    let proj = conv(b, &format!("{pe}.proj"), x, in_ch, dim, k, stride, k / 2, 1);
    let mut t = layer_norm(b, &format!("{pe}.norm"), proj, dim, DEFAULT_LN_EPS);
    for j in 0..spec.depths[s] {
        let p = format!("{prefix}block{}.{j}", s + 1);
        t = block(
            b,
            &p,
            t,
            dim,
            spec.heads[s],
            spec.sr_ratios[s],
            spec.mlp_ratio,
        );
    }
    layer_norm(b, &format!("{prefix}norm{}", s + 1), t, dim, BLOCK_LN_EPS)
}

/// The whole four-stage encoder `prefix` on `x` (`in_ch` channels): the four stage outputs
/// at strides 4, 8, 16 and 32.
pub fn encoder(
    b: &mut Builder,
    prefix: &str,
    x: NodeId,
    in_ch: usize,
    spec: &MitSpec,
) -> [NodeId; 4] {
    let mut outs = [0; 4];
    let mut cur = (x, in_ch);
    for (s, o) in outs.iter_mut().enumerate() {
        *o = stage(b, prefix, s, cur.0, cur.1, spec);
        cur = (*o, spec.embed_dims[s]);
    }
    outs
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encoder_graph(spec: &MitSpec, in_ch: usize) -> crate::nn::graph::Graph {
        let mut b = Builder::new(0);
        let x = b.input("rgb", in_ch);
        let outs = encoder(&mut b, "", x, in_ch, spec);
        b.finish(&outs)
    }

    #[test]
    fn encoder_parameter_counts_match_segformer() {
        // PyTorch's count of SegFormer's `mit_b0` / `mit_b2` (no classification head; the module of
        // tests/mit_golden.rs): 3 319 392 and 24 196 288 for 3 input channels (paper: 3.4M, 24.2M).
        assert_eq!(encoder_graph(&MIT_B0, 3).parameter_count(), 3_319_392);
        assert_eq!(encoder_graph(&MIT_B2, 3).parameter_count(), 24_196_288);
    }

    #[test]
    fn names_follow_segformer() {
        let g = encoder_graph(&MIT_B0, 3);
        let keys: Vec<String> = g
            .nodes
            .iter()
            .flat_map(|n| {
                n.op.slots()
                    .into_iter()
                    .map(move |s| format!("{}.{}", n.name, s.suffix))
            })
            .collect();
        for k in [
            "patch_embed1.proj.weight",
            "patch_embed1.norm.bias",
            "block1.0.norm1.weight",
            "block1.0.attn.q.weight",
            "block1.0.attn.kv.bias",
            "block1.0.attn.sr.weight",
            "block1.0.attn.norm.weight",
            "block1.0.attn.proj.weight",
            "block1.1.mlp.fc1.weight",
            "block1.1.mlp.dwconv.dwconv.weight",
            "block1.1.mlp.fc2.bias",
            "norm1.weight",
            "patch_embed4.proj.weight",
            "block4.1.attn.kv.weight",
            "norm4.bias",
        ] {
            assert!(keys.iter().any(|x| x == k), "missing {k}");
        }
        // Stage 4 has no spatial reduction.
        assert!(!keys.iter().any(|k| k.starts_with("block4.0.attn.sr")));
        let shapes = g.infer_shapes(&[[1, 3, 64, 96]]).unwrap();
        let out = |name: &str| shapes[g.nodes.iter().position(|n| n.name == name).unwrap()];
        assert_eq!(out("norm1"), [1, 32, 16, 24]);
        assert_eq!(out("norm4"), [1, 256, 2, 3]);
        assert_eq!(out("block1.0.attn.kv"), [1, 64, 2, 3]);
    }
}
