//! GMNet's fusion and decoder blocks (seed 001 §4.1.4; `nn::models::gmnet_blocks`) against the
//! reference code: a state dict written by `safetensors.torch.save_file` loads strictly into
//! `Fuseblock` → `decoder_without` and `LFE` and gives PyTorch's outputs on the CPU; the GPU
//! gives the CPU's on NaN-poisoned buffers; a state dict missing a tensor or carrying another
//! block's is refused naming the keys.
//!
//! The golden files under tests/data/ were produced once by `scripts/golden_gmnet_blocks.py`
//! (PyTorch is never needed by the tests; its modules are those of scripts/gmnet_params.py),
//! pasted here:
//!
//! ```text
//! """Golden outputs of GMNet's fusion and decoder blocks (seed 001 §4.1.4), for tests/gmnet_blocks.rs.
//!
//! The blocks are the restatement of Jinfu0913/GMNet `toolbox/models/GMNet.py` in
//! scripts/gmnet_params.py (`Fuseblock`, `LFE`, `DecoderWithout`), at small widths: a
//! `Fuseblock(24, 8)` named `densefuse1` on (rgb, thermal) followed by a `DecoderWithout(8)` named
//! `md` (output 0), and an `LFE(24, 32)` named `lfe2` on (rgb, thermal) (output 1). Weights and
//! BatchNorm statistics are random (torch seed 0), the model is in eval mode; inputs are two
//! [1, 24, 9, 11] tensors (uniform in [0, 1), seed 1). Writes, under tests/data/:
//!
//! * gmnet_blocks_pytorch.safetensors: the state dict exactly as
//!   `safetensors.torch.save_file(model.state_dict())` writes it (num_batches_tracked included);
//! * gmnet_blocks_golden.safetensors: `rgb`, `thermal`, `out0`, `out1`.
//!
//! Run: python scripts/golden_gmnet_blocks.py  (needs torch, safetensors).
//! """
//! import os
//! import sys
//!
//! import torch
//! import torch.nn as nn
//! from safetensors.torch import save_file
//!
//! sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
//! from gmnet_params import LFE, DecoderWithout, Fuseblock  # noqa: E402
//!
//!
//! class Blocks(nn.Module):
//!     def __init__(self):
//!         super().__init__()
//!         self.densefuse1 = Fuseblock(24, 8)
//!         self.md = DecoderWithout(8)
//!         self.lfe2 = LFE(24, 32)
//!
//!     def forward(self, rgb, thermal):
//!         return self.md(self.densefuse1(rgb, thermal)), self.lfe2(rgb, thermal)
//!
//!
//! def main():
//!     torch.manual_seed(0)
//!     model = Blocks()
//!     with torch.no_grad():
//!         for m in model.modules():
//!             if isinstance(m, nn.BatchNorm2d):
//!                 m.weight.uniform_(0.6, 1.4)
//!                 m.bias.uniform_(-0.2, 0.2)
//!                 m.running_mean.uniform_(-0.2, 0.2)
//!                 m.running_var.uniform_(0.5, 1.5)
//!     model.eval()
//!     g = torch.Generator().manual_seed(1)
//!     rgb = torch.rand(1, 24, 9, 11, generator=g)
//!     thermal = torch.rand(1, 24, 9, 11, generator=g)
//!     with torch.no_grad():
//!         out0, out1 = model(rgb, thermal)
//!     save_file(model.state_dict(), "tests/data/gmnet_blocks_pytorch.safetensors")
//!     save_file(
//!         {"rgb": rgb, "thermal": thermal, "out0": out0.contiguous(), "out1": out1.contiguous()},
//!         "tests/data/gmnet_blocks_golden.safetensors",
//!     )
//!     print("out0", tuple(out0.shape), "out1", tuple(out1.shape))
//!
//!
//! if __name__ == "__main__":
//!     main()
//! ```
//!
//! Without an adapter the GPU test prints a skip message and passes, unless
//! `FUSIONSEG_REQUIRE_GPU` is set (CI installs lavapipe, so it runs there).

use fusionseg::backend::gpu::{GpuBackend, GpuContext};
use fusionseg::backend::Plan;
use fusionseg::nn::models::gmnet_blocks::{decoder_without, fuse_block, lfe};
use fusionseg::nn::models::layers::Builder;
use fusionseg::nn::weights::{decode_tensor, load_bytes};
use fusionseg::nn::Graph;
use fusionseg::{Error, Shape, Tensor};
use safetensors::SafeTensors;

mod common;
use common::{check_golden, run_cpu};

fn data(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/data/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn golden(name: &str) -> Tensor {
    let bytes = data("gmnet_blocks_golden.safetensors");
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let view = st.tensor(name).unwrap();
    let s = view.shape();
    let shape: Shape = [s[0], s[1], s[2], s[3]];
    Tensor::new(shape, decode_tensor(&view, None).unwrap()).unwrap()
}

/// The script's `Blocks`: `md(densefuse1(rgb, thermal))` and `lfe2(rgb, thermal)`.
fn blocks() -> Graph {
    let mut b = Builder::new(0);
    let rgb = b.input("rgb", 24);
    let thermal = b.input("thermal", 24);
    let fused = fuse_block(&mut b, "densefuse1", rgb, thermal, 24, 8);
    let out0 = decoder_without(&mut b, "md", fused, 8);
    let out1 = lfe(&mut b, "lfe2", rgb, thermal, 24, 32);
    b.finish(&[out0, out1])
}

fn inputs() -> Vec<Tensor> {
    vec![golden("rgb"), golden("thermal")]
}

/// `got` has `want`'s shape and is within the golden tolerance of it ([`check_golden`]).
fn check(what: &str, got: &Tensor, want: &Tensor) {
    assert_eq!(got.shape(), want.shape(), "{what}: shape");
    check_golden(what, got, want.data());
}

#[test]
fn blocks_load_a_pytorch_state_dict_strictly_and_match_the_reference() {
    let mut g = blocks();
    load_bytes(&mut g, &data("gmnet_blocks_pytorch.safetensors")).unwrap();
    let got = run_cpu(&g, &inputs());
    check("densefuse1 → md", &got[0], &golden("out0"));
    check("lfe2", &got[1], &golden("out1"));
}

#[test]
fn a_state_dict_of_other_blocks_is_refused_naming_the_keys() {
    // Only the LFE: the fusion and decoder tensors are missing.
    let mut lfe_only = {
        let mut b = Builder::new(1);
        let rgb = b.input("rgb", 24);
        let thermal = b.input("thermal", 24);
        let y = lfe(&mut b, "lfe2", rgb, thermal, 24, 32);
        b.finish(&[y])
    };
    let before = lfe_only.clone();
    let e = load_bytes(&mut lfe_only, &data("gmnet_blocks_pytorch.safetensors")).unwrap_err();
    let Error::Weights(problems) = &e else {
        panic!("expected a weights error, got {e}");
    };
    let text = problems.join("\n");
    assert!(
        text.contains("unexpected tensor 'densefuse1.dense.fuse_down_mul.basicconv.0.weight'")
            && text.contains("unexpected tensor 'md.block1.0.conv.weight'"),
        "{text}"
    );
    assert_eq!(
        lfe_only, before,
        "a refused load leaves the graph unchanged"
    );
    // The blocks at another width: every mis-shaped tensor is named.
    let mut wide = {
        let mut b = Builder::new(2);
        let rgb = b.input("rgb", 24);
        let thermal = b.input("thermal", 24);
        let y = lfe(&mut b, "lfe2", rgb, thermal, 24, 48);
        b.finish(&[y])
    };
    let e = load_bytes(&mut wide, &data("gmnet_blocks_pytorch.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("lfe2.tp.weight"), "{e}");
}

#[test]
fn blocks_match_cpu_on_gpu() {
    let ctx = match GpuContext::new() {
        Ok(ctx) => ctx,
        Err(e) => {
            if std::env::var_os("FUSIONSEG_REQUIRE_GPU").is_some() {
                panic!("FUSIONSEG_REQUIRE_GPU is set but no GPU adapter opens: {e}");
            }
            eprintln!("gmnet blocks: skipped, no GPU adapter ({e})");
            return;
        }
    };
    let gpu = GpuBackend::from_context(ctx);
    let mut g = blocks();
    load_bytes(&mut g, &data("gmnet_blocks_pytorch.safetensors")).unwrap();
    // The golden's 9×11 and another odd size.
    let other = vec![
        Tensor::random([1, 24, 7, 13], 30, 0.0, 1.0),
        Tensor::random([1, 24, 7, 13], 31, 0.0, 1.0),
    ];
    for xs in [inputs(), other] {
        let want = run_cpu(&g, &xs);
        let shapes: Vec<Shape> = xs.iter().map(Tensor::shape).collect();
        let refs: Vec<&Tensor> = xs.iter().collect();
        let mut plan = gpu.compile_gpu(&g, &shapes).unwrap();
        plan.poison(f32::NAN);
        let got = plan.run(&refs).unwrap();
        for (k, (gt, w)) in got.iter().zip(&want).enumerate() {
            check(&format!("gpu output {k} at {:?}", shapes[0]), gt, w);
        }
    }
}
