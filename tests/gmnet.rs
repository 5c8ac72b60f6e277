//! GMNet18, GMNet18-1L and GMNet34 (seed 001 §4.1.4; `nn::models::gmnet`) against the
//! reference code: a tiny GMNet18 state dict written by `safetensors.torch.save_file` loads
//! strictly (its widths read off the tensor shapes) and gives PyTorch's semantic and binary
//! outputs; the full-width models with formula weights give the reference's outputs; a
//! checkpoint of another model or variant is refused naming the missing and unexpected keys;
//! the GPU gives the CPU's outputs on NaN-poisoned buffers at an odd size.
//!
//! The golden files under tests/data/ were produced once by `scripts/golden_gmnet.py` (PyTorch
//! is never needed by the tests; the modules are those of scripts/gmnet_params.py), pasted here:
//!
//! ```text
//! """Golden outputs of GMNet18, GMNet18-1L and GMNet34 (seed 001 §4.1.4), for tests/gmnet.rs.
//!
//! The model is the restatement of Jinfu0913/GMNet `toolbox/models/GMNet.py` in
//! scripts/gmnet_params.py (`GMNet`), read as fusionseg builds it: semantic + binary outputs with
//! the boundary branch removed (seed Fig. 4.6); GMNet18-1L the semantic output alone. Eval mode.
//!
//! Weights are a formula of the index (`fill`, as scripts/golden_sagate.py, with the conv scale
//! 0.5 instead of 1.2: GMNet's products of features grow fast with a formula's correlated
//! weights), so the Rust test rebuilds them without a weight file; inputs are rgb
//! [1, 3, 64, 96] and thermal [1, 1, 64, 96] uniform in [0, 1) (torch seed 2; sides divisible
//! by 32, as the reference's ×2 upsamplings need). Writes, under tests/data/:
//!
//! * gmnet_tiny_pytorch.safetensors: the state dict of a tiny GMNet18 (widths 4, 16, 16, 16,
//!   fusion 16; the reference's fusion needs at least 16 channels) in float16 (to keep the file
//!   small) as `safetensors.torch.save_file(model.half().state_dict())` writes it
//!   (num_batches_tracked included); its outputs are those of the float16-rounded weights;
//! * gmnet_golden.safetensors: `rgb`, `thermal`, `tiny_semantic`, `tiny_binary` (the tiny
//!   model), `r18_semantic`, `r18_binary` (full-width GMNet18), `r18_1l_semantic` (GMNet18-1L),
//!   `r34_semantic`, `r34_binary` (GMNet34).
//!
//! Run: python scripts/golden_gmnet.py  (needs torch, safetensors, numpy).
//! """
//! import math
//! import os
//! import sys
//!
//! import numpy as np
//! import torch
//! from safetensors.torch import save_file
//!
//! sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
//! from gmnet_params import GMNet  # noqa: E402
//!
//! TINY = (4, 16, 16, 16, 16)
//! BOTH = ("semantic", "attention", "binary")
//!
//!
//! def fill(n, k, phase):
//!     """sin(0.7·i + 1.1·k + phase) for i < n, in float64."""
//!     i = np.arange(n, dtype=np.float64)
//!     return np.sin(0.7 * i + 1.1 * k + phase)
//!
//!
//! def set_formula_weights(model, 0.5):
//!     """Every state-dict tensor, keys in sorted order k = 0, 1, …, from `fill`."""
//!     sd = model.state_dict()
//!     keys = sorted(k for k in sd if not k.endswith("num_batches_tracked"))
//!     for k, name in enumerate(keys):
//!         t = sd[name]
//!         s = fill(t.numel(), k, 0.0)
//!         if t.dim() >= 2:  # conv weights
//!             fan = t.numel() // t.shape[0]
//!             v = s * 0.5 / math.sqrt(fan)
//!         elif name.endswith("running_var"):
//!             v = 1.0 + 0.5 * s * s
//!         elif name.endswith("running_mean"):
//!             v = 0.1 * s
//!         elif name.endswith("bias"):
//!             v = 0.1 + 0.1 * s
//!         else:  # BatchNorm weight (γ)
//!             v = 1.0 + 0.2 * s
//!         t.copy_(torch.from_numpy(v.astype(np.float32)).reshape(t.shape))
//!
//!
//! def model(depth, heads, widths=(64, 128, 256, 512, 64)):
//!     net = GMNet(depth, heads, widths)
//!     with torch.no_grad():
//!         set_formula_weights(net, 0.5)
//!     return net.eval()
//!
//!
//! def main():
//!     g = torch.Generator().manual_seed(2)
//!     rgb = torch.rand(1, 3, 64, 96, generator=g)
//!     thermal = torch.rand(1, 1, 64, 96, generator=g)
//!     golden = {"rgb": rgb, "thermal": thermal}
//!     cases = [
//!         ("tiny", 18, BOTH, TINY),
//!         ("r18", 18, BOTH, (64, 128, 256, 512, 64)),
//!         ("r18_1l", 18, ("semantic",), (64, 128, 256, 512, 64)),
//!         ("r34", 34, BOTH, (64, 128, 256, 512, 64)),
//!     ]
//!     for tag, depth, heads, widths in cases:
//!         net = model(depth, heads, widths)
//!         if tag == "tiny":
//!             net = net.half().float()
//!         with torch.no_grad():
//!             outs = net(rgb, thermal)
//!         for name, y in zip(("semantic", "binary"), outs):
//!             golden[f"{tag}_{name}"] = y.contiguous()
//!             print(tag, name, tuple(y.shape), f"max |y| {y.abs().max():.4g}, std {y.std():.4g}")
//!         if tag == "tiny":
//!             save_file(net.half().state_dict(), "tests/data/gmnet_tiny_pytorch.safetensors")
//!             print("tiny parameters", sum(p.numel() for p in net.parameters()))
//!     save_file(golden, "tests/data/gmnet_golden.safetensors")
//!
//!
//! if __name__ == "__main__":
//!     main()
//! ```
//!
//! Without an adapter the GPU test prints a skip message and passes, unless
//! `FUSIONSEG_REQUIRE_GPU` is set (CI installs lavapipe, so it runs there).

use fusionseg::backend::Plan;
use fusionseg::nn::models::gmnet::BINARY_OUTPUT;
use fusionseg::nn::models::{load_model, ModelConfig, ModelKind};
use fusionseg::nn::weights::decode_tensor;
use fusionseg::Tensor;
use safetensors::SafeTensors;

mod common;
use common::{
    assert_names_all, check_golden, checkpoint_bytes, data, gpu, load_error, run_cpu,
    set_formula_weights,
};

fn golden(name: &str) -> Tensor {
    let bytes = std::fs::read(data("gmnet_golden.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let view = st.tensor(name).unwrap();
    let s = view.shape();
    Tensor::new(
        [s[0], s[1], s[2], s[3]],
        decode_tensor(&view, None).unwrap(),
    )
    .unwrap()
}

/// The script's inputs in graph order: thermal, rgb.
fn inputs() -> Vec<Tensor> {
    vec![golden("thermal"), golden("rgb")]
}

/// `got` has `want`'s shape and is within the golden tolerance of it ([`check_golden`]).
fn check(what: &str, got: &Tensor, want: &Tensor) {
    assert_eq!(got.shape(), want.shape(), "{what}: shape");
    check_golden(what, got, want.data());
}

#[test]
fn pytorch_state_dict_loads_strictly_and_matches_the_reference() {
    let path = data("gmnet_tiny_pytorch.safetensors");
    let (kind, g) = load_model(&path, Some(ModelKind::GMNet18)).unwrap();
    assert_eq!(kind, ModelKind::GMNet18);
    // The widths were read off the tensor shapes (the file has no metadata).
    let tiny = ModelKind::GMNet18
        .build(&ModelConfig {
            widths: Some(vec![4, 16, 16, 16, 16]),
            seed: 0,
        })
        .unwrap();
    assert_eq!(g.parameter_count(), tiny.parameter_count());
    assert_eq!(g.parameter_count(), 223_465, "the script's count");
    assert_eq!(g.nodes[g.outputs[1]].name, BINARY_OUTPUT);
    let y = run_cpu(&g, &inputs());
    check("tiny gmnet18 semantic", &y[0], &golden("tiny_semantic"));
    check("tiny gmnet18 binary", &y[1], &golden("tiny_binary"));
}

#[test]
fn full_width_models_with_formula_weights_match_the_reference() {
    for (kind, tag) in [
        (ModelKind::GMNet18, "r18"),
        (ModelKind::GMNet18SingleLoss, "r18_1l"),
        (ModelKind::GMNet34, "r34"),
    ] {
        let mut g = kind.build(&ModelConfig::seeded(0)).unwrap();
        set_formula_weights(&mut g, 0.5);
        let y = run_cpu(&g, &inputs());
        check(
            &format!("{kind} semantic"),
            &y[0],
            &golden(&format!("{tag}_semantic")),
        );
        if kind == ModelKind::GMNet18SingleLoss {
            assert_eq!(y.len(), 1);
        } else {
            check(
                &format!("{kind} binary"),
                &y[1],
                &golden(&format!("{tag}_binary")),
            );
        }
    }
}

#[test]
fn another_models_checkpoint_names_missing_and_unexpected_keys() {
    let path = data("gmnet_tiny_pytorch.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    // GMNet18's checkpoint is no GMNet18-1L: the binary head and its attention are unexpected.
    assert_names_all(
        &load_error(&bytes, &path, ModelKind::GMNet18SingleLoss),
        &[
            "unexpected tensor 'md.block1.0.conv.weight'",
            "unexpected tensor 'classfier2.0.weight'",
            "unexpected tensor 'lfe2.conv1.weight'",
            "unexpected tensor 'decoder2_withoutup.block3.1.running_var'",
        ],
    );
    // Nor an RTFNet18: its decoder is missing, GMNet's fusion unexpected.
    assert_names_all(
        &load_error(&bytes, &path, ModelKind::RTFNet18),
        &[
            "missing tensor 'output_conv.weight'",
            "unexpected tensor 'densefuse1.dense.fuse_down_mul.basicconv.0.weight'",
            "unexpected tensor 'gc3.denseblock.2.cov.2.conv.weight'",
        ],
    );
    // And a GMNet18-1L checkpoint lacks the binary head for GMNet18.
    let single = checkpoint_bytes(
        ModelKind::GMNet18SingleLoss,
        Some(vec![4, 16, 16, 16, 16]),
        1,
    );
    assert_names_all(
        &load_error(&single, &path, ModelKind::GMNet18),
        &[
            "missing tensor 'classfier2.0.weight'",
            "missing tensor 'lfe2.tp.bias'",
        ],
    );
}

#[test]
fn gpu_matches_cpu_on_an_odd_input_at_a_small_width() {
    let Some(gpu) = gpu("gmnet parity") else {
        return;
    };
    for kind in [ModelKind::GMNet18, ModelKind::GMNet34] {
        let g = kind
            .build(&ModelConfig {
                widths: Some(vec![8, 16, 16, 32, 16]),
                seed: 7,
            })
            .unwrap();
        let xs = vec![
            Tensor::random([1, 1, 37, 45], 1, 0.0, 1.0),
            Tensor::random([1, 3, 37, 45], 2, 0.0, 1.0),
        ];
        let want = run_cpu(&g, &xs);
        let shapes: Vec<_> = xs.iter().map(Tensor::shape).collect();
        let mut plan = gpu.compile_gpu(&g, &shapes).unwrap();
        plan.poison(f32::NAN);
        let refs: Vec<&Tensor> = xs.iter().collect();
        let got = plan.run(&refs).unwrap();
        assert_eq!(got.len(), 2);
        for (k, (gt, w)) in got.iter().zip(&want).enumerate() {
            check(&format!("{kind} output {k} gpu vs cpu"), gt, w);
        }
    }
}
