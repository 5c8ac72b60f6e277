//! RTFNet18 against a PyTorch reference (seed 001 §4.1.3): a state dict written by
//! `safetensors.torch.save_file` loads strictly (width inference included) and gives the
//! reference's output; the full-width RTFNet18 with weights from a formula of the index gives
//! the reference's output too (no 124 MB weight file committed); a checkpoint of another
//! architecture is refused naming its missing and unexpected keys.
//!
//! The golden files under tests/data/ were produced once by `scripts/golden_rtfnet.py`
//! (PyTorch is never needed by the tests), pasted here:
//!
//! ```text
//! """Golden outputs of RTFNet (seed 001 §4.1.3) from a PyTorch reference, for tests/rtfnet_golden.rs.
//!
//! The network is written out here after yuxiangsun/RTFNet `model/RTFNet.py` (encoders from
//! torchvision's ResNet-18, whose BasicBlock is restated because torchvision is not needed
//! otherwise), with seed 001's changes: a one-channel thermal `conv1`, one output class, and an
//! extra 1×1 `output_conv` after the final ReLU; the logits are interpolated
//! (bilinear, align_corners=False) to the input size, the identity when the sides are multiples
//! of 32.
//!
//! Weights and inputs are a formula of the index (`fill`), so the Rust test rebuilds them without
//! a weight file. Writes, under tests/data/:
//! * rtfnet_tiny_pytorch.safetensors: the state dict of the tiny-width model (widths 4, 8, 8, 16)
//!   exactly as `safetensors.torch.save_file(model.state_dict())` writes it (num_batches_tracked
//!   included);
//! * rtfnet_golden.safetensors: `tiny` (output of the tiny model on a 40×56 input) and `full`
//!   (output of the full-width RTFNet18 on a 32×32 input).
//!
//! Run: python scripts/golden_rtfnet.py  (needs torch, safetensors, numpy).
//! """
//! import math
//! import sys
//!
//! import numpy as np
//! import torch
//! import torch.nn as nn
//! import torch.nn.functional as F
//! from safetensors.torch import save_file
//!
//!
//! class BasicBlock(nn.Module):
//!     """torchvision.models.resnet.BasicBlock."""
//!
//!     def __init__(self, inplanes, planes, stride=1, downsample=None):
//!         super().__init__()
//!         self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
//!         self.bn1 = nn.BatchNorm2d(planes)
//!         self.relu = nn.ReLU(inplace=True)
//!         self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
//!         self.bn2 = nn.BatchNorm2d(planes)
//!         self.downsample = downsample
//!
//!     def forward(self, x):
//!         identity = x if self.downsample is None else self.downsample(x)
//!         out = self.relu(self.bn1(self.conv1(x)))
//!         out = self.bn2(self.conv2(out))
//!         return self.relu(out + identity)
//!
//!
//! def resnet_layer(inplanes, planes, blocks, stride):
//!     """torchvision.models.resnet.ResNet._make_layer for BasicBlock."""
//!     downsample = None
//!     if stride != 1 or inplanes != planes:
//!         downsample = nn.Sequential(
//!             nn.Conv2d(inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes)
//!         )
//!     layers = [BasicBlock(inplanes, planes, stride, downsample)]
//!     layers += [BasicBlock(planes, planes) for _ in range(1, blocks)]
//!     return nn.Sequential(*layers)
//!
//!
//! class TransBottleneck(nn.Module):
//!     """RTFNet's TransBottleneck."""
//!
//!     def __init__(self, inplanes, planes, stride=1, upsample=None):
//!         super().__init__()
//!         self.conv1 = nn.Conv2d(inplanes, planes, kernel_size=1, bias=False)
//!         self.bn1 = nn.BatchNorm2d(planes)
//!         self.conv2 = nn.Conv2d(planes, planes, kernel_size=3, stride=1, padding=1, bias=False)
//!         self.bn2 = nn.BatchNorm2d(planes)
//!         if upsample is not None and stride != 1:
//!             self.conv3 = nn.ConvTranspose2d(planes, planes, 2, stride=stride, padding=0, bias=False)
//!         else:
//!             self.conv3 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
//!         self.bn3 = nn.BatchNorm2d(planes)
//!         self.relu = nn.ReLU(inplace=True)
//!         self.upsample = upsample
//!
//!     def forward(self, x):
//!         residual = x
//!         out = self.relu(self.bn1(self.conv1(x)))
//!         out = self.relu(self.bn2(self.conv2(out)))
//!         out = self.bn3(self.conv3(out))
//!         if self.upsample is not None:
//!             residual = self.upsample(x)
//!         return self.relu(out + residual)
//!
//!
//! class RTFNet(nn.Module):
//!     def __init__(self, widths=(64, 128, 256, 512), blocks=(2, 2, 2, 2), n_class=1):
//!         super().__init__()
//!         for enc, cin in (("thermal", 1), ("rgb", 3)):
//!             setattr(self, f"encoder_{enc}_conv1", nn.Conv2d(cin, widths[0], 7, 2, 3, bias=False))
//!             setattr(self, f"encoder_{enc}_bn1", nn.BatchNorm2d(widths[0]))
//!             setattr(self, f"encoder_{enc}_relu", nn.ReLU(inplace=True))
//!             setattr(self, f"encoder_{enc}_maxpool", nn.MaxPool2d(3, 2, 1))
//!             inplanes = widths[0]
//!             for l, (w, n) in enumerate(zip(widths, blocks), 1):
//!                 layer = resnet_layer(inplanes, w, n, 1 if l == 1 else 2)
//!                 setattr(self, f"encoder_{enc}_layer{l}", layer)
//!                 inplanes = w
//!         self.inplanes = widths[3]
//!         self.deconv1 = self._make_transpose_layer(self.inplanes // 2)
//!         self.deconv2 = self._make_transpose_layer(self.inplanes // 2)
//!         self.deconv3 = self._make_transpose_layer(self.inplanes // 2)
//!         self.deconv4 = self._make_transpose_layer(self.inplanes // 2)
//!         self.deconv5 = self._make_transpose_layer(n_class)
//!         self.output_conv = nn.Conv2d(n_class, 1, 1, bias=True)
//!
//!     def _make_transpose_layer(self, planes, blocks=2, stride=2):
//!         upsample = nn.Sequential(
//!             nn.ConvTranspose2d(self.inplanes, planes, 2, stride=stride, padding=0, bias=False),
//!             nn.BatchNorm2d(planes),
//!         )
//!         layers = [TransBottleneck(self.inplanes, self.inplanes) for _ in range(1, blocks)]
//!         layers.append(TransBottleneck(self.inplanes, planes, stride, upsample))
//!         self.inplanes = planes
//!         return nn.Sequential(*layers)
//!
//!     def forward(self, thermal, rgb):
//!         size = thermal.shape[2:]
//!         e = lambda enc, m: getattr(self, f"encoder_{enc}_{m}")
//!         rgb = e("rgb", "relu")(e("rgb", "bn1")(e("rgb", "conv1")(rgb)))
//!         thermal = e("thermal", "relu")(e("thermal", "bn1")(e("thermal", "conv1")(thermal)))
//!         rgb = rgb + thermal
//!         rgb = e("rgb", "maxpool")(rgb)
//!         thermal = e("thermal", "maxpool")(thermal)
//!         for l in range(1, 5):
//!             rgb = e("rgb", f"layer{l}")(rgb)
//!             thermal = e("thermal", f"layer{l}")(thermal)
//!             rgb = rgb + thermal
//!         fuse = rgb
//!         for k in range(1, 6):
//!             fuse = getattr(self, f"deconv{k}")(fuse)
//!         out = self.output_conv(fuse)
//!         return F.interpolate(out, size=size, mode="bilinear", align_corners=False)
//!
//!
//! def fill(n, k, phase):
//!     """sin(0.7·i + 1.1·k + phase) for i < n, in float64."""
//!     i = np.arange(n, dtype=np.float64)
//!     return np.sin(0.7 * i + 1.1 * k + phase)
//!
//!
//! def set_formula_weights(model, 1.2):
//!     """Every state-dict tensor, keys in sorted order k = 0, 1, …, from `fill`."""
//!     sd = model.state_dict()
//!     keys = sorted(k for k in sd if not k.endswith("num_batches_tracked"))
//!     for k, name in enumerate(keys):
//!         t = sd[name]
//!         s = fill(t.numel(), k, 0.0)
//!         if t.dim() == 4:
//!             fan = t.numel() // t.shape[0]
//!             v = s * 1.2 / math.sqrt(fan)
//!         elif name.endswith("running_var"):
//!             v = 1.0 + 0.5 * s * s
//!         elif name.endswith("running_mean"):
//!             v = 0.1 * s
//!         elif name.endswith("bias"):  # BatchNorm β and the output conv's bias
//!             v = 0.1 + 0.1 * s
//!         else:  # BatchNorm weight (γ)
//!             v = 1.0 + 0.2 * s
//!         t.copy_(torch.from_numpy(v.astype(np.float32)).reshape(t.shape))
//!
//!
//! def inputs(h, w):
//!     th = 0.5 + 0.5 * np.sin(0.37 * np.arange(h * w) + 0.3)
//!     rgb = 0.5 + 0.5 * np.sin(0.23 * np.arange(3 * h * w) + 1.7)
//!     as_t = lambda a, c: torch.from_numpy(a.astype(np.float32)).reshape(1, c, h, w)
//!     return as_t(th, 1), as_t(rgb, 3)
//!
//!
//! def run(widths, h, w):
//!     torch.manual_seed(0)
//!     m = RTFNet(widths=widths).eval()
//!     with torch.no_grad():
//!         set_formula_weights(m, 1.2)
//!         th, rgb = inputs(h, w)
//!         return m, m(th, rgb).contiguous()
//!
//!
//! def main(out_dir):
//!     tiny, y_tiny = run((4, 8, 8, 16), 40, 56)
//!     save_file({k: v.contiguous() for k, v in tiny.state_dict().items()},
//!               f"{out_dir}/rtfnet_tiny_pytorch.safetensors")
//!     _, y_full = run((64, 128, 256, 512), 32, 32)
//!     save_file({"tiny": y_tiny, "full": y_full}, f"{out_dir}/rtfnet_golden.safetensors")
//!     print("tiny", tuple(y_tiny.shape), float(y_tiny.abs().mean()),
//!           "full", tuple(y_full.shape), float(y_full.abs().mean()))
//!
//!
//! if __name__ == "__main__":
//!     main(sys.argv[1] if len(sys.argv) > 1 else "tests/data")
//! ```

use fusionseg::nn::models::{load_model, ModelConfig, ModelKind};
use fusionseg::nn::weights::decode_tensor;
use safetensors::SafeTensors;

mod common;
use common::{
    assert_names_all, check_golden, checkpoint_bytes, data, formula_inputs, load_error, run_cpu,
    set_formula_weights,
};

fn golden(name: &str) -> Vec<f32> {
    let bytes = std::fs::read(data("rtfnet_golden.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    decode_tensor(&st.tensor(name).unwrap(), None).unwrap()
}

#[test]
fn pytorch_state_dict_loads_strictly_and_matches_the_reference() {
    let path = data("rtfnet_tiny_pytorch.safetensors");
    let (kind, g) = load_model(&path, Some(ModelKind::RTFNet18)).unwrap();
    assert_eq!(kind, ModelKind::RTFNet18);
    // Width inference read the widths off the tensor shapes, and the values are the script's.
    let mut formula = ModelKind::RTFNet18
        .build(&ModelConfig {
            widths: Some(vec![4, 8, 8, 16]),
            seed: 0,
        })
        .unwrap();
    set_formula_weights(&mut formula, 1.2);
    assert_eq!(
        g, formula,
        "loaded state dict differs from the formula weights"
    );
    let y = run_cpu(&g, &formula_inputs(40, 56)).remove(0);
    assert_eq!(y.shape(), [1, 1, 40, 56]);
    check_golden("rtfnet tiny vs PyTorch", &y, &golden("tiny"));
}

#[test]
fn full_rtfnet18_with_formula_weights_matches_the_reference() {
    let mut g = ModelKind::RTFNet18.build(&ModelConfig::seeded(0)).unwrap();
    set_formula_weights(&mut g, 1.2);
    let y = run_cpu(&g, &formula_inputs(32, 32)).remove(0);
    check_golden("rtfnet18 vs PyTorch", &y, &golden("full"));
}

#[test]
fn another_architectures_checkpoint_names_missing_and_unexpected_keys() {
    let path = data("rtfnet_tiny_pytorch.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    assert_names_all(
        &load_error(&bytes, &path, ModelKind::WNetS),
        &[
            "missing tensor 'enc_t.0.convs.0.conv.weight'",
            "unexpected tensor 'deconv1.0.bn1.bias'",
            "unexpected tensor 'encoder_rgb_conv1.weight'",
        ],
    );
    // And the other way round: a WNet-S checkpoint is no RTFNet18.
    let wnet = checkpoint_bytes(ModelKind::WNetS, None, 1);
    assert_names_all(
        &load_error(&wnet, &path, ModelKind::RTFNet18),
        &[
            "missing tensor 'encoder_rgb_layer1.0.conv1.weight'",
            "unexpected tensor 'enc_t.0.convs.0.conv.weight'",
        ],
    );
}
