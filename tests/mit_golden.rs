//! The MiT-b0 encoder (SegFormer's Mix Transformer, the CMX-b0 backbone; seed 001 §4.1.5)
//! against a PyTorch reference on fixed weights, strict loading of a SegFormer-named state
//! dict, and CPU–GPU parity of the whole encoder at an odd size.
//!
//! `tests/data/mit_b0_golden.safetensors` (46 KB: the input and the four stage outputs) was
//! written once by the script below (`python gen.py tests/data/mit_b0_golden.safetensors`,
//! PyTorch 2.16 on the CPU). The weights are not stored: both sides compute them from the
//! key's position `t` in byte-sorted key order, `v_i = sin(1.3·i + 0.7·t)` divided by
//! `√fan_in` for ≥ 2-D tensors, `1 + 0.2·v` for 1-D `.weight` (LayerNorm γ), `0.1·v` for
//! biases. The module names are SegFormer's, so the same keys load a converted checkpoint.
//!
//! ```python
//! # Generates tests/data/mit_b0_golden.safetensors: SegFormer's MiT-b0 encoder (module names
//! # and forward of NVlabs/SegFormer mix_transformer.py, written out here) on deterministic
//! # weights and a fixed 1×3×33×41 input; saves the input and the four stage outputs.
//! import math, sys
//! import torch, torch.nn as nn, torch.nn.functional as F
//! from safetensors.torch import save_file
//!
//! class DWConv(nn.Module):
//!     def __init__(s, dim):
//!         super().__init__(); s.dwconv = nn.Conv2d(dim, dim, 3, 1, 1, bias=True, groups=dim)
//!     def forward(s, x, H, W):
//!         B, N, C = x.shape
//!         x = s.dwconv(x.transpose(1, 2).reshape(B, C, H, W))
//!         return x.flatten(2).transpose(1, 2)
//!
//! class Mlp(nn.Module):
//!     def __init__(s, dim, hidden):
//!         super().__init__()
//!         s.fc1 = nn.Linear(dim, hidden); s.dwconv = DWConv(hidden); s.act = nn.GELU()
//!         s.fc2 = nn.Linear(hidden, dim)
//!     def forward(s, x, H, W):
//!         return s.fc2(s.act(s.dwconv(s.fc1(x), H, W)))
//!
//! class Attention(nn.Module):
//!     def __init__(s, dim, heads, sr):
//!         super().__init__()
//!         s.heads, s.sr_ratio, s.scale = heads, sr, (dim // heads) ** -0.5
//!         s.q = nn.Linear(dim, dim, bias=True); s.kv = nn.Linear(dim, 2 * dim, bias=True)
//!         s.proj = nn.Linear(dim, dim)
//!         if sr > 1:
//!             s.sr = nn.Conv2d(dim, dim, sr, sr); s.norm = nn.LayerNorm(dim)
//!     def forward(s, x, H, W):
//!         B, N, C = x.shape
//!         q = s.q(x).reshape(B, N, s.heads, C // s.heads).permute(0, 2, 1, 3)
//!         if s.sr_ratio > 1:
//!             x_ = s.sr(x.permute(0, 2, 1).reshape(B, C, H, W)).reshape(B, C, -1).permute(0, 2, 1)
//!             x_ = s.norm(x_)
//!         else:
//!             x_ = x
//!         kv = s.kv(x_).reshape(B, -1, 2, s.heads, C // s.heads).permute(2, 0, 3, 1, 4)
//!         k, v = kv[0], kv[1]
//!         attn = ((q @ k.transpose(-2, -1)) * s.scale).softmax(dim=-1)
//!         return s.proj((attn @ v).transpose(1, 2).reshape(B, N, C))
//!
//! class Block(nn.Module):
//!     def __init__(s, dim, heads, sr):
//!         super().__init__()
//!         s.norm1 = nn.LayerNorm(dim, eps=1e-6); s.attn = Attention(dim, heads, sr)
//!         s.norm2 = nn.LayerNorm(dim, eps=1e-6); s.mlp = Mlp(dim, 4 * dim)
//!     def forward(s, x, H, W):
//!         x = x + s.attn(s.norm1(x), H, W)
//!         return x + s.mlp(s.norm2(x), H, W)
//!
//! class PatchEmbed(nn.Module):
//!     def __init__(s, k, stride, cin, dim):
//!         super().__init__()
//!         s.proj = nn.Conv2d(cin, dim, k, stride, k // 2); s.norm = nn.LayerNorm(dim)
//!     def forward(s, x):
//!         x = s.proj(x); _, _, H, W = x.shape
//!         return s.norm(x.flatten(2).transpose(1, 2)), H, W
//!
//! class MiT(nn.Module):
//!     def __init__(s, dims=(32, 64, 160, 256), heads=(1, 2, 5, 8), depths=(2, 2, 2, 2), srs=(8, 4, 2, 1)):
//!         super().__init__()
//!         cin = 3
//!         for i in range(4):
//!             k, st = (7, 4) if i == 0 else (3, 2)
//!             setattr(s, f"patch_embed{i+1}", PatchEmbed(k, st, cin, dims[i]))
//!             setattr(s, f"block{i+1}", nn.ModuleList([Block(dims[i], heads[i], srs[i]) for _ in range(depths[i])]))
//!             setattr(s, f"norm{i+1}", nn.LayerNorm(dims[i], eps=1e-6))
//!             cin = dims[i]
//!     def forward(s, x):
//!         B, outs = x.shape[0], []
//!         for i in range(4):
//!             x, H, W = getattr(s, f"patch_embed{i+1}")(x)
//!             for blk in getattr(s, f"block{i+1}"):
//!                 x = blk(x, H, W)
//!             x = getattr(s, f"norm{i+1}")(x).reshape(B, H, W, -1).permute(0, 3, 1, 2).contiguous()
//!             outs.append(x)
//!         return outs
//!
//! def fixed(key, t, shape):
//!     # The k-th key in byte order: value i = sin(1.3·i + 0.7·k) scaled by the tensor's role.
//!     n = math.prod(shape)
//!     v = torch.sin(1.3 * torch.arange(n, dtype=torch.float64) + 0.7 * t)
//!     if len(shape) >= 2:
//!         v = v / math.sqrt(math.prod(shape[1:]))
//!     elif key.endswith(".weight"):
//!         v = 1.0 + 0.2 * v
//!     else:
//!         v = 0.1 * v
//!     return v.reshape(shape).float()
//!
//! m = MiT().eval()
//! sd = m.state_dict()
//! keys = sorted(sd.keys())
//! m.load_state_dict({k: fixed(k, t, tuple(sd[k].shape)) for t, k in enumerate(keys)})
//! i = torch.arange(3 * 33 * 41, dtype=torch.float64)
//! x = (0.5 * torch.sin(0.37 * i) + 0.25 * torch.cos(0.11 * i)).reshape(1, 3, 33, 41).float()
//! with torch.no_grad():
//!     outs = m(x)
//! save_file({"input": x, **{f"stage{s+1}": o.contiguous() for s, o in enumerate(outs)}},
//!           sys.argv[1])
//! print(len(keys), "tensors;", [tuple(o.shape) for o in outs])
//! ```

use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::{Backend, Plan};
use fusionseg::nn::graph::Graph;
use fusionseg::nn::models::layers::Builder;
use fusionseg::nn::models::mit::{encoder, MitSpec, MIT_B0, MIT_B2};
use fusionseg::nn::models::{ModelConfig, ModelKind};
use fusionseg::nn::weights::{self, NamedTensor, Precision};
use fusionseg::{Error, Tensor};
use safetensors::SafeTensors;
use std::collections::BTreeMap;

mod common;
use common::backends::Tolerance;
use common::gpu;

/// MiT-b0's four stages on the GPU against the CPU: every attention softmax and LayerNorm sums
/// over tokens in another order, so the bound is the one against PyTorch.
const MIT_PARITY: Tolerance = Tolerance::PYTORCH_GOLDEN;

fn mit(spec: &MitSpec, seed: u64) -> Graph {
    let mut b = Builder::new(seed);
    let x = b.input("rgb", 3);
    let outs = encoder(&mut b, "", x, 3, spec);
    b.finish(&outs)
}

/// The golden script's `fixed`: weights from the key's rank in byte order.
fn fixed_state_dict(graph: &Graph) -> Vec<NamedTensor> {
    let mut tensors = weights::named_tensors(graph);
    let mut keys: Vec<String> = tensors.iter().map(|t| t.name.clone()).collect();
    keys.sort();
    for t in &mut tensors {
        let rank = keys.binary_search(&t.name).expect("own key") as f64;
        let fan_in: usize = t.shape[1..].iter().product();
        for (i, v) in t.data.iter_mut().enumerate() {
            let s = (1.3 * i as f64 + 0.7 * rank).sin();
            *v = if t.shape.len() >= 2 {
                s / (fan_in as f64).sqrt()
            } else if t.name.ends_with(".weight") {
                1.0 + 0.2 * s
            } else {
                0.1 * s
            } as f32;
        }
    }
    tensors
}

fn golden() -> (Vec<u8>, Vec<(String, Tensor)>) {
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/mit_b0_golden.safetensors"
    ))
    .expect("golden file");
    let st = SafeTensors::deserialize(&bytes).expect("safetensors");
    let mut out = Vec::new();
    for name in ["input", "stage1", "stage2", "stage3", "stage4"] {
        let v = st.tensor(name).expect("golden tensor");
        let s = v.shape();
        let data: Vec<f32> = v
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        out.push((
            name.to_string(),
            Tensor::new([s[0], s[1], s[2], s[3]], data).expect("4-D"),
        ));
    }
    (bytes, out)
}

fn loaded_b0() -> Graph {
    let mut g = mit(&MIT_B0, 1);
    let bytes =
        weights::tensors_to_bytes(&fixed_state_dict(&g), &BTreeMap::new(), Precision::F32).unwrap();
    weights::load_bytes(&mut g, &bytes).expect("a SegFormer-named state dict loads strictly");
    g
}

#[test]
fn mit_b0_matches_pytorch_on_fixed_weights() {
    let (_, gold) = golden();
    let g = loaded_b0();
    let x = &gold[0].1;
    let outs = CpuBackend::new()
        .compile(&g, &[x.shape()])
        .unwrap()
        .run(&[x])
        .unwrap();
    for ((name, want), got) in gold[1..].iter().zip(&outs) {
        assert_eq!(got.shape(), want.shape(), "{name}");
        Tolerance::PYTORCH_GOLDEN.assert_close(
            &format!("MiT-b0 {name} vs PyTorch"),
            &want.shape(),
            got.data(),
            want.data(),
        );
    }
}

#[test]
fn another_architecture_names_missing_and_unexpected_keys() {
    let mut g = mit(&MIT_B0, 2);
    let wnet = ModelKind::WNetS.build(&ModelConfig::seeded(0)).unwrap();
    let bytes = weights::to_bytes(&wnet, &BTreeMap::new(), Precision::F32).unwrap();
    let before = g.clone();
    let Err(Error::Weights(problems)) = weights::load_bytes(&mut g, &bytes) else {
        panic!("a WNet-S checkpoint must not load into MiT-b0");
    };
    assert!(
        problems[0].contains("missing tensor 'patch_embed1.proj.weight'"),
        "{problems:?}"
    );
    assert!(
        problems
            .iter()
            .any(|p| p.contains("unexpected tensor 'enc_t.")),
        "{problems:?}"
    );
    // MiT-b2 has the same key names for stage 1 but other shapes and more blocks.
    let b2 = mit(&MIT_B2, 3);
    let bytes = weights::to_bytes(&b2, &BTreeMap::new(), Precision::F32).unwrap();
    let Err(Error::Weights(problems)) = weights::load_bytes(&mut g, &bytes) else {
        panic!("MiT-b2 weights must not load into MiT-b0");
    };
    assert!(
        problems[0].contains(
            "'patch_embed1.proj.weight' has shape [64, 3, 7, 7], the model expects [32, 3, 7, 7]"
        ),
        "{problems:?}"
    );
    assert!(
        problems
            .iter()
            .any(|p| p.contains("unexpected tensor 'block1.2.attn.q.weight'")),
        "{problems:?}"
    );
    assert_eq!(g, before, "a refused checkpoint leaves the graph unchanged");
}

#[test]
fn mit_b0_gpu_matches_cpu_at_an_odd_size() {
    let Some(gpu) = gpu(module_path!()) else {
        return;
    };
    let g = loaded_b0();
    let x = Tensor::random([1, 3, 37, 45], 9, 0.0, 1.0);
    let want = CpuBackend::new()
        .compile(&g, &[x.shape()])
        .unwrap()
        .run(&[&x])
        .unwrap();
    let mut plan = gpu.compile_gpu(&g, &[x.shape()]).unwrap();
    plan.poison(f32::NAN);
    let got = plan.run(&[&x]).unwrap();
    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
        MIT_PARITY.assert_close(
            &format!("MiT-b0 stage {}", k + 1),
            &w.shape(),
            g.data(),
            w.data(),
        );
    }
}
