//! CMX-b0 / CMX-b2 (seed 001 §4.1.5; Zhang et al., "CMX: Cross-Modal Fusion for RGB-X
//! Semantic Segmentation"), wired as the reference implementation
//! (huaaaliu/RGBX_Semantic_Segmentation: `models/encoders/dual_segformer.py`,
//! `models/net_utils.py`, `models/decoders/MLPDecoder.py`) with **its parameter names**, so a
//! CMX checkpoint converts with `scripts/convert_checkpoint.py` and loads unchanged.
//!
//! * inputs, in this order: `thermal` (1 channel), `rgb` (3 channels), values in [0, 1];
//! * two MiT encoders ([`super::mit`]): RGB `backbone.{patch_embed, block, norm}{s}` and
//!   thermal `backbone.extra_{patch_embed, block, norm}{s}`;
//! * after every stage `s = 0…3`, the feature rectify module `backbone.FRMs.{s}` (FRM)
//!   rectifies each stream with the other and feeds **both streams' next stage**:
//!   `x₁' = x₁ + λ_c·w_c¹·x₂ + λ_s·w_s¹·x₂`, `x₂' = x₂ + λ_c·w_c⁰·x₁ + λ_s·w_s⁰·x₁` with
//!   `λ_c = λ_s = ½`, channel weights `w_c = σ(mlp.2(ReLU(mlp.0([avg(x₁,x₂), max(x₁,x₂)]))))`
//!   (`channel_weights.mlp.{0, 2}`, linear 4C → 4C → 2C, bias) and spatial weights
//!   `w_s = σ(mlp.2(ReLU(mlp.0([x₁, x₂]))))` (`spatial_weights.mlp.{0, 2}`, 1×1 conv 2C → C → 2,
//!   bias);
//! * the feature fusion module `backbone.FFMs.{s}` (FFM) fuses the rectified pair into the
//!   stage's output: `cross` (CrossPath: `channel_proj{1,2}` linear C → 2C with bias, ReLU,
//!   halves `y, u`; `cross_attn.kv{1,2}` linear C → 2C **without** bias; each stream's `u` is
//!   the query of the other stream's channel context ([`Op::ChannelAttention`], `heads` of
//!   the stage); `end_proj{1,2}` linear 2C → C on `[y, v]`; `norm{1,2}` LayerNorm ε 1e-5 of
//!   the residual sum), then `channel_emb` (ChannelEmbed: `residual` 1×1 conv 2C → C, no
//!   bias; `channel_embed.{0, 1, 3}` 1×1 conv 2C → C, depthwise 3×3, 1×1 conv C → C, all with
//!   bias, ReLU `.2` after the depthwise, BatchNorm `.4`; `norm` BatchNorm of the sum; ε 1e-5);
//! * the MLP decoder `decode_head`: `linear_c{i}.proj` (linear Cᵢ → E, bias) per fused stage,
//!   bilinear resize of stages 2–4 to stage 1's size, concat `[c4, c3, c2, c1]`,
//!   `linear_fuse.0` (1×1 conv 4E → E, bias), `linear_fuse.1` (BatchNorm, ε 1e-3 as CMX's
//!   `init_weight` sets it from `C.bn_eps`), ReLU, `linear_pred` (1×1 conv E → 1, bias: one
//!   logit) and `upsample`, bilinear to the input size (`align_corners=False`).
//!
//! Widths (`--widths`): the four stage widths then the decoder width E, default
//! `[32, 64, 160, 256, 512]` (b0) and `[64, 128, 320, 512, 512]` (b2); E = 512 for both is
//! CMX's `C.decoder_embed_dim`, and it is the reading that gives seed 001 Table 5.1's counts
//! (CMX-b0 12 107 401 ≈ 12.11 M, CMX-b2 66 555 145 ≈ 66.56 M, equal to PyTorch's count of the
//! reference modules with a 1-channel `extra_patch_embed1`). Stage widths must divide into
//! the heads {1, 2, 5, 8}. The decoder's `Dropout2d(0.1)` is identity at inference and left
//! out (fusionseg's dropout is element-wise). Smallest input side 29 ([`super::mit::MIN_SIZE`]).

use super::layers::Builder;
use super::mit::{self, MitSpec, DEFAULT_LN_EPS};
use crate::nn::graph::{Activation, Graph, NodeId, Op, ResizeMode};

/// FRM weights of the channel and spatial terms (`lambda_c`, `lambda_s`; both ½ in CMX).
pub const FRM_LAMBDA: f32 = 0.5;
/// BatchNorm ε of the decoder (`C.bn_eps` in CMX's config).
pub const DECODER_BN_EPS: f32 = 1e-3;

/// The default widths of a CMX variant: MiT's stage widths, then the decoder width 512.
pub fn default_widths(spec: &MitSpec) -> Vec<usize> {
    let mut w = spec.embed_dims.to_vec();
    w.push(512);
    w
}

/// Builds CMX over MiT variant `spec` with stage widths `widths[0..4]` and decoder width
/// `widths[4]`.
pub fn build(spec: &MitSpec, widths: &[usize], seed: u64) -> Graph {
    let spec = MitSpec {
        embed_dims: [widths[0], widths[1], widths[2], widths[3]],
        ..*spec
    };
    let mut b = Builder::new(seed);
    let thermal = b.input("thermal", 1);
    let rgb = b.input("rgb", 3);
    let mut cur = [(rgb, 3), (thermal, 1)];
    let mut fused = [0; 4];
    for (s, out) in fused.iter_mut().enumerate() {
        let dim = spec.embed_dims[s];
        let x_rgb = mit::stage(&mut b, "backbone.", s, cur[0].0, cur[0].1, &spec);
        let x_e = mit::stage(&mut b, "backbone.extra_", s, cur[1].0, cur[1].1, &spec);
        let (r, e) = rectify(&mut b, &format!("backbone.FRMs.{s}"), x_rgb, x_e, dim);
        *out = fuse(
            &mut b,
            &format!("backbone.FFMs.{s}"),
            r,
            e,
            dim,
            spec.heads[s],
        );
        cur = [(r, dim), (e, dim)];
    }
    let logit = decoder(&mut b, &fused, &spec.embed_dims, widths[4]);
    let out = b.resize_like("upsample", logit, rgb, ResizeMode::Bilinear);
    b.finish(&[out])
}

/// Feature rectify module `p` on the stage outputs `x1` (RGB) and `x2` (thermal), `dim`
/// channels each; returns the rectified pair (see the module docs).
pub(super) fn rectify(
    b: &mut Builder,
    p: &str,
    x1: NodeId,
    x2: NodeId,
    dim: usize,
) -> (NodeId, NodeId) {
    let x = b.op(&format!("{p}.cat"), Op::Concat, vec![x1, x2]);
    // Channel weights from the pooled pair.
    let cw = format!("{p}.channel_weights");
    let avg = b.op(&format!("{cw}.avg_pool"), Op::GlobalAvgPool, vec![x]);
    let max = b.op(&format!("{cw}.max_pool"), Op::GlobalMaxPool, vec![x]);
    let pooled = b.op(&format!("{cw}.cat"), Op::Concat, vec![avg, max]);
    let h = mit::linear(b, &format!("{cw}.mlp.0"), pooled, 4 * dim, 4 * dim, true);
    let h = b.act(&format!("{cw}.mlp.1"), h, Activation::Relu);
    let h = mit::linear(b, &format!("{cw}.mlp.2"), h, 4 * dim, 2 * dim, true);
    let wc = b.act(&format!("{cw}.mlp.3"), h, Activation::Sigmoid);
    // Spatial weights from the concatenated maps.
    let sw = format!("{p}.spatial_weights");
    let h = mit::conv(b, &format!("{sw}.mlp.0"), x, 2 * dim, dim, 1, 1, 0, 1);
    let h = b.act(&format!("{sw}.mlp.1"), h, Activation::Relu);
    let h = mit::conv(b, &format!("{sw}.mlp.2"), h, dim, 2, 1, 1, 0, 1);
    let ws = b.act(&format!("{sw}.mlp.3"), h, Activation::Sigmoid);
    // Stream 1 takes weights [1] applied to stream 2, and the other way round.
    let mut out = [0; 2];
    for (k, (this, other)) in [(x1, x2), (x2, x1)].into_iter().enumerate() {
        let i = 1 - k;
        let q = format!("{p}.out{}", k + 1);
        let c = slice(b, &format!("{q}.channel_weight"), wc, i * dim, dim);
        let s = slice(b, &format!("{q}.spatial_weight"), ws, i, 1);
        let gc = b.op(
            &format!("{q}.channel_term"),
            Op::BroadcastMul,
            vec![other, c],
        );
        let gs = b.op(
            &format!("{q}.spatial_term"),
            Op::BroadcastMul,
            vec![other, s],
        );
        let sum = b.op(&format!("{q}.terms"), Op::Add, vec![gc, gs]);
        let scaled = b.op(
            &format!("{q}.lambda"),
            Op::Affine {
                scale: FRM_LAMBDA,
                shift: 0.0,
            },
            vec![sum],
        );
        out[k] = b.op(&format!("{q}.add"), Op::Add, vec![this, scaled]);
    }
    (out[0], out[1])
}

/// Feature fusion module `p` (CrossPath then ChannelEmbed) of the rectified pair; returns the
/// fused `dim`-channel map.
pub(super) fn fuse(
    b: &mut Builder,
    p: &str,
    x1: NodeId,
    x2: NodeId,
    dim: usize,
    heads: usize,
) -> NodeId {
    let c = format!("{p}.cross");
    let mut halves = [(0, 0); 2];
    let mut kvs = [0; 2];
    for (k, x) in [x1, x2].into_iter().enumerate() {
        let j = k + 1;
        let h = mit::linear(b, &format!("{c}.channel_proj{j}"), x, dim, 2 * dim, true);
        let h = b.act(&format!("{c}.act{j}"), h, Activation::Relu);
        let y = slice(b, &format!("{c}.y{j}"), h, 0, dim);
        let u = slice(b, &format!("{c}.u{j}"), h, dim, dim);
        kvs[k] = mit::linear(b, &format!("{c}.cross_attn.kv{j}"), u, dim, 2 * dim, false);
        halves[k] = (y, u);
    }
    let mut streams = [0; 2];
    for (k, x) in [x1, x2].into_iter().enumerate() {
        let j = k + 1;
        let (y, u) = halves[k];
        // Stream 1's queries meet stream 2's context and vice versa.
        let v = b.op(
            &format!("{c}.cross_attn.attend{j}"),
            Op::ChannelAttention { heads },
            vec![u, kvs[1 - k]],
        );
        let yv = b.op(&format!("{c}.cat{j}"), Op::Concat, vec![y, v]);
        let e = mit::linear(b, &format!("{c}.end_proj{j}"), yv, 2 * dim, dim, true);
        let r = b.op(&format!("{c}.add{j}"), Op::Add, vec![x, e]);
        streams[k] = mit::layer_norm(b, &format!("{c}.norm{j}"), r, dim, DEFAULT_LN_EPS);
    }
    let merge = b.op(&format!("{p}.merge"), Op::Concat, streams.to_vec());
    let ce = format!("{p}.channel_emb");
    let res = mit::conv_no_bias(b, &format!("{ce}.residual"), merge, 2 * dim, dim);
    let e = mit::conv(
        b,
        &format!("{ce}.channel_embed.0"),
        merge,
        2 * dim,
        dim,
        1,
        1,
        0,
        1,
    );
    let e = mit::conv(
        b,
        &format!("{ce}.channel_embed.1"),
        e,
        dim,
        dim,
        3,
        1,
        1,
        dim,
    );
    let e = b.act(&format!("{ce}.channel_embed.2"), e, Activation::Relu);
    let e = mit::conv(b, &format!("{ce}.channel_embed.3"), e, dim, dim, 1, 1, 0, 1);
    let e = b.batch_norm(&format!("{ce}.channel_embed.4"), e, dim);
    let sum = b.op(&format!("{ce}.add"), Op::Add, vec![res, e]);
    b.batch_norm(&format!("{ce}.norm"), sum, dim)
}

/// CMX's MLP decoder `decode_head` over the four fused stages (`dims` channels) with
/// embedding width `embed`; returns the one-channel logit map at stage 1's size.
pub(super) fn decoder(
    b: &mut Builder,
    fused: &[NodeId; 4],
    dims: &[usize; 4],
    embed: usize,
) -> NodeId {
    let p = "decode_head";
    let mut parts = Vec::with_capacity(4);
    for i in (0..4).rev() {
        let name = format!("{p}.linear_c{}", i + 1);
        let t = mit::linear(b, &format!("{name}.proj"), fused[i], dims[i], embed, true);
        parts.push(if i == 0 {
            t
        } else {
            b.resize_like(&format!("{name}.resize"), t, fused[0], ResizeMode::Bilinear)
        });
    }
    let cat = b.op(&format!("{p}.cat"), Op::Concat, parts);
    let f = mit::conv(
        b,
        &format!("{p}.linear_fuse.0"),
        cat,
        4 * embed,
        embed,
        1,
        1,
        0,
        1,
    );
    let f = b.batch_norm(&format!("{p}.linear_fuse.1"), f, embed);
    if let Op::BatchNorm(bn) = &mut b.graph.nodes[f].op {
        bn.eps = DECODER_BN_EPS;
    }
    let f = b.act(&format!("{p}.linear_fuse.2"), f, Activation::Relu);
    mit::conv(b, &format!("{p}.linear_pred"), f, embed, 1, 1, 1, 0, 1)
}

/// Channels `start..start + len` of `x`.
fn slice(b: &mut Builder, name: &str, x: NodeId, start: usize, len: usize) -> NodeId {
    b.op(name, Op::Slice { start, len }, vec![x])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::models::mit::MIT_B0;

    #[test]
    fn names_follow_the_reference() {
        let g = build(&MIT_B0, &[8, 8, 10, 16, 16], 0);
        let keys: Vec<String> = crate::nn::weights::named_tensors(&g)
            .into_iter()
            .map(|t| t.name)
            .collect();
        for k in [
            "backbone.patch_embed1.proj.weight",
            "backbone.extra_patch_embed1.proj.weight",
            "backbone.extra_block4.1.attn.kv.weight",
            "backbone.extra_norm4.bias",
            "backbone.FRMs.0.channel_weights.mlp.0.weight",
            "backbone.FRMs.3.spatial_weights.mlp.2.bias",
            "backbone.FFMs.0.cross.channel_proj1.weight",
            "backbone.FFMs.1.cross.cross_attn.kv2.weight",
            "backbone.FFMs.2.cross.end_proj2.bias",
            "backbone.FFMs.3.cross.norm1.weight",
            "backbone.FFMs.0.channel_emb.residual.weight",
            "backbone.FFMs.0.channel_emb.channel_embed.4.running_var",
            "decode_head.linear_c4.proj.weight",
            "decode_head.linear_fuse.1.weight",
            "decode_head.linear_pred.bias",
        ] {
            assert!(keys.iter().any(|x| x == k), "missing {k}");
        }
        // kv of the cross attention and the ChannelEmbed residual have no bias.
        for k in [
            "backbone.FFMs.0.cross.cross_attn.kv1.bias",
            "backbone.FFMs.0.channel_emb.residual.bias",
        ] {
            assert!(!keys.iter().any(|x| x == k), "unexpected {k}");
        }
    }
}
