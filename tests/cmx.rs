//! CMX-b0 (seed 001 §4.1.5) against the reference implementation on fixed weights, strict
//! loading of another architecture's checkpoint, and CPU–GPU parity of CMX-b0 and CMX-b2 at an
//! odd size on poisoned GPU buffers.
//!
//! `tests/data/cmx_b0_golden.safetensors` (27 KB: the two inputs and the logit map) was
//! written once by the script below (`python gen.py RGBX_Semantic_Segmentation
//! tests/data/cmx_b0_golden.safetensors`, PyTorch 2.16 on the CPU, the reference repository at
//! its current default branch). The weights are not stored: both sides compute them from the
//! key's position `t` in byte-sorted key order (`num_batches_tracked` left out),
//! `v_i = sin(1.3·i + 0.7·t)` divided by `√fan_in` for ≥ 2-D tensors, `1 + 0.2·v` for 1-D
//! `.weight` and `.running_var`, `0.1·v` for biases and running means.
//!
//! ```python
//! # Generates tests/data/cmx_b0_golden.safetensors: CMX-b0 as the reference implementation
//! # builds it (huaaaliu/RGBX_Semantic_Segmentation at REPO: dual_segformer.mit_b0 with
//! # BatchNorm2d fusion norms, a 1-channel `extra_patch_embed1`, and MLPDecoder.DecoderHead with
//! # embedding 512, one class and its BatchNorm ε set to C.bn_eps = 1e-3), on deterministic
//! # weights and fixed 1×3×33×41 RGB and 1×1×33×41 thermal inputs; saves the inputs and the
//! # logit map resized to the input (as EncoderDecoder.encode_decode does).
//! # Usage: python gen.py REPO out.safetensors (timm and engine.logger are stubbed: only
//! # trunc_normal_, DropPath (identity at eval), to_2tuple and a logger are used).
//! import math, sys, types, logging
//! import torch, torch.nn as nn, torch.nn.functional as F
//! from safetensors.torch import save_file
//!
//! timm = types.ModuleType("timm"); tm = types.ModuleType("timm.models")
//! tl = types.ModuleType("timm.models.layers")
//! tl.trunc_normal_ = nn.init.trunc_normal_; tl.to_2tuple = lambda x: (x, x)
//! tl.DropPath = lambda p=0.0: nn.Identity()
//! eng = types.ModuleType("engine"); el = types.ModuleType("engine.logger")
//! el.get_logger = lambda: logging.getLogger("cmx")
//! sys.modules.update({"timm": timm, "timm.models": tm, "timm.models.layers": tl,
//!                     "engine": eng, "engine.logger": el})
//! sys.path.insert(0, sys.argv[1])
//! from models.encoders.dual_segformer import mit_b0
//! from models.decoders.MLPDecoder import DecoderHead
//!
//! class Cmx(nn.Module):
//!     def __init__(s):
//!         super().__init__()
//!         s.backbone = mit_b0(norm_fuse=nn.BatchNorm2d)
//!         s.backbone.extra_patch_embed1.proj = nn.Conv2d(1, 32, 7, 4, 3)
//!         s.decode_head = DecoderHead(in_channels=[32, 64, 160, 256], num_classes=1,
//!                                     norm_layer=nn.BatchNorm2d, embed_dim=512)
//!         s.decode_head.linear_fuse[1].eps = 1e-3
//!     def forward(s, rgb, thermal):
//!         out = s.decode_head(s.backbone(rgb, thermal))
//!         return F.interpolate(out, size=rgb.shape[2:], mode="bilinear", align_corners=False)
//!
//! def fixed(key, t, shape):
//!     # The t-th key in byte order: value i = sin(1.3·i + 0.7·t) scaled by the tensor's role.
//!     n = math.prod(shape)
//!     v = torch.sin(1.3 * torch.arange(n, dtype=torch.float64) + 0.7 * t)
//!     if len(shape) >= 2:
//!         v = v / math.sqrt(math.prod(shape[1:]))
//!     elif key.endswith(".weight") or key.endswith(".running_var"):
//!         v = 1.0 + 0.2 * v
//!     else:
//!         v = 0.1 * v
//!     return v.reshape(shape).float()
//!
//! m = Cmx().eval()
//! sd = m.state_dict()
//! keys = sorted(k for k in sd if not k.endswith(".num_batches_tracked"))
//! m.load_state_dict({k: fixed(k, t, tuple(sd[k].shape)) for t, k in enumerate(keys)}, strict=False)
//! def image(c, phase):
//!     i = torch.arange(c * 33 * 41, dtype=torch.float64)
//!     return (0.5 + 0.3 * torch.sin(0.37 * i + phase) + 0.2 * torch.cos(0.11 * i)).reshape(1, c, 33, 41).float()
//! rgb, thermal = image(3, 0.0), image(1, 1.0)
//! with torch.no_grad():
//!     y = m(rgb, thermal)
//! save_file({"rgb": rgb, "thermal": thermal, "logit": y.contiguous()}, sys.argv[2])
//! print(len(keys), "tensors;", tuple(y.shape), float(y.abs().max()))
//! ```

use fusionseg::backend::cpu::CpuBackend;
use fusionseg::backend::gpu::GpuBackend;
use fusionseg::backend::{Backend, Plan};
use fusionseg::nn::graph::Graph;
use fusionseg::nn::models::{load_model, ModelConfig, ModelKind};
use fusionseg::nn::weights::{self, NamedTensor, Precision};
use fusionseg::{Error, Tensor};
use safetensors::SafeTensors;
use std::collections::BTreeMap;

mod common;
use common::backends::Tolerance;
use common::gpu_context;

/// CMX on the GPU against the CPU: the logit's scale follows the seeded weights, so the
/// absolute part is relative to its peak (`1e-5·max|cpu|`).
const CMX_PARITY: Tolerance = Tolerance {
    atol: 0.0,
    rtol: 1e-4,
    peak: 1e-5,
};

/// The golden script's `fixed`: weights from the key's rank in byte order.
fn fixed_state_dict(graph: &Graph) -> Vec<NamedTensor> {
    let mut tensors = weights::named_tensors(graph);
    let mut keys: Vec<String> = tensors.iter().map(|t| t.name.clone()).collect();
    keys.sort();
    for t in &mut tensors {
        let rank = keys.binary_search(&t.name).expect("own key") as f64;
        let fan_in: usize = t.shape[1..].iter().product();
        let unit = t.name.ends_with(".weight") || t.name.ends_with(".running_var");
        for (i, v) in t.data.iter_mut().enumerate() {
            let s = (1.3 * i as f64 + 0.7 * rank).sin();
            *v = if t.shape.len() >= 2 {
                s / (fan_in as f64).sqrt()
            } else if unit {
                1.0 + 0.2 * s
            } else {
                0.1 * s
            } as f32;
        }
    }
    tensors
}

/// `rgb`, `thermal` and `logit` of the golden file.
fn golden() -> BTreeMap<String, Tensor> {
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/cmx_b0_golden.safetensors"
    ))
    .expect("golden file");
    let st = SafeTensors::deserialize(&bytes).expect("safetensors");
    ["rgb", "thermal", "logit"]
        .into_iter()
        .map(|name| {
            let v = st.tensor(name).expect("golden tensor");
            let s = v.shape();
            let data: Vec<f32> = v
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            let t = Tensor::new([s[0], s[1], s[2], s[3]], data).expect("4-D");
            (name.to_string(), t)
        })
        .collect()
}

#[test]
fn cmx_b0_matches_the_reference_on_fixed_weights() {
    let gold = golden();
    let mut g = ModelKind::CmxB0.build(&ModelConfig::seeded(1)).unwrap();
    let bytes =
        weights::tensors_to_bytes(&fixed_state_dict(&g), &BTreeMap::new(), Precision::F32).unwrap();
    weights::load_bytes(&mut g, &bytes).expect("a CMX-named state dict loads strictly");
    let (t, rgb) = (&gold["thermal"], &gold["rgb"]);
    let got = CpuBackend::new()
        .compile(&g, &[t.shape(), rgb.shape()])
        .unwrap()
        .run(&[t, rgb])
        .unwrap()
        .remove(0);
    let want = &gold["logit"];
    assert_eq!(got.shape(), want.shape());
    Tolerance::PYTORCH_GOLDEN.assert_close(
        "CMX-b0 logit vs the reference",
        &want.shape(),
        got.data(),
        want.data(),
    );
}

#[test]
fn another_architectures_checkpoint_names_missing_and_unexpected_keys() {
    let dir = std::env::temp_dir().join(format!("fusionseg-cmx-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("wnet.safetensors");
    // A state dict without metadata, as saved from PyTorch: the caller names the model.
    let wnet = ModelKind::WNetS.build(&ModelConfig::seeded(0)).unwrap();
    weights::save(&wnet, &path, &BTreeMap::new(), Precision::F32).unwrap();
    let Err(Error::Weights(problems)) = load_model(&path, Some(ModelKind::CmxB0)) else {
        panic!("a WNet-S checkpoint must not load into CMX-b0");
    };
    let first = |what: &str| problems.iter().find(|p| p.contains(what)).cloned();
    assert!(
        first("missing tensor")
            .is_some_and(|p| p.starts_with("missing tensor 'backbone.patch_embed1.proj.weight'")),
        "{problems:?}"
    );
    assert!(
        problems
            .iter()
            .any(|p| p.starts_with("unexpected tensor 'enc_t.0.convs.0.conv.weight'")),
        "{problems:?}"
    );
    // CMX-b2 shares CMX-b0's key names where both have them, with other shapes.
    let b2 = ModelKind::CmxB2.build(&ModelConfig::seeded(0)).unwrap();
    let mut b0 = ModelKind::CmxB0.build(&ModelConfig::seeded(0)).unwrap();
    let before = b0.clone();
    let bytes = weights::to_bytes(&b2, &BTreeMap::new(), Precision::F32).unwrap();
    let Err(Error::Weights(problems)) = weights::load_bytes(&mut b0, &bytes) else {
        panic!("CMX-b2 weights must not load into CMX-b0");
    };
    assert!(
        problems.iter().any(|p| p.contains(
            "'backbone.extra_patch_embed1.proj.weight' has shape [64, 1, 7, 7], the model \
             expects [32, 1, 7, 7]"
        )),
        "{problems:?}"
    );
    assert!(
        problems
            .iter()
            .any(|p| p.contains("unexpected tensor 'backbone.block1.2.attn.q.weight'")),
        "{problems:?}"
    );
    assert_eq!(
        b0, before,
        "a refused checkpoint leaves the graph unchanged"
    );
}

/// CPU vs GPU (outputs poisoned with NaN first) at 1×·×31×37, default widths.
fn parity(kind: ModelKind) {
    let Some(ctx) = gpu_context(module_path!()) else {
        return;
    };
    let g = kind.build(&ModelConfig::seeded(21)).unwrap();
    let xs = [
        Tensor::random([1, 1, 31, 37], 5, 0.0, 1.0),
        Tensor::random([1, 3, 31, 37], 6, 0.0, 1.0),
    ];
    let shapes = [xs[0].shape(), xs[1].shape()];
    let want = CpuBackend::new()
        .compile(&g, &shapes)
        .unwrap()
        .run(&[&xs[0], &xs[1]])
        .unwrap()
        .remove(0);
    let mut plan = GpuBackend::from_context(ctx)
        .compile_gpu(&g, &shapes)
        .unwrap();
    plan.poison(f32::NAN);
    let got = plan.run(&[&xs[0], &xs[1]]).unwrap().remove(0);
    assert_eq!(got.shape(), kind.output_shape(1, 31, 37));
    CMX_PARITY.assert_close(
        &format!("{} GPU vs CPU", kind.name()),
        &want.shape(),
        got.data(),
        want.data(),
    );
}

#[test]
fn cmx_b0_gpu_matches_cpu_at_an_odd_size() {
    parity(ModelKind::CmxB0);
}

#[test]
fn cmx_b2_gpu_matches_cpu_at_an_odd_size() {
    parity(ModelKind::CmxB2);
}
