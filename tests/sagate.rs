//! SA-Gate (seed 001 §4.1.6) against a PyTorch reference: a state dict written by
//! `safetensors.torch.save_file` loads strictly (width inference included) and gives the
//! reference's two outputs; full-width SAGate18 and SAGate34 with weights from a formula of the
//! index give the reference's outputs too; parameter counts against Table 5.1; a checkpoint of
//! another architecture is refused naming its missing and unexpected keys; CPU–GPU parity on
//! an odd input at a small width (lavapipe in CI).
//!
//! The golden files under tests/data/ were produced once by `scripts/golden_sagate.py`
//! (PyTorch is never needed by the tests), pasted here:
//!
//! ```text
//! """Golden outputs of SA-Gate (seed 001 §4.1.6) from a PyTorch reference, for tests/sagate.rs.
//!
//! The network is written out here after charlesCXK/RGBD_Semantic_Segmentation_PyTorch
//! `model/SA-Gate.nyu/{network,dual_resnet,net_util}.py` (DualBasicBlock, DualResNet, FSP,
//! FilterLayer, SAGate, ASPP, Head, _FCNHead, DeepLab._nostride_dilate, restated with the class
//! and attribute names of the original), with the changes a ResNet-18/34 and seed 001 need: the
//! SA-Gates at the BasicBlock widths w₀…w₃ (the original hard-codes ResNet-101's 256…2048), the
//! ASPP on w₃ and `reduce` on w₀, a one-channel thermal `hha_conv1` in place of HHA, one output
//! class, and the head width h (256 in the original) as a parameter. As in the original,
//! `downsample` and `hha_downsample` are one shared module. Eval mode: both outputs are
//! interpolated (bilinear, align_corners=True) to the input size.
//!
//! Weights and inputs are a formula of the index (`fill`), so the Rust test rebuilds them without
//! a weight file. Writes, under tests/data/:
//! * sagate_tiny_pytorch.safetensors: the state dict of a tiny SAGate18 (widths 16, 16, 32, 32,
//!   head 16) as `safetensors.torch.save_file(model.state_dict())` writes it (num_batches_tracked
//!   included), each tensor cloned since the shared downsample's keys share storage;
//! * sagate_golden.safetensors: `tiny_pred`, `tiny_aux` (tiny model, 37×45 input), `r18_pred`,
//!   `r18_aux` (full-width SAGate18, 35×29 input), `r34_pred` (full-width SAGate34, 33×31 input).
//!
//! Also prints the parameter counts of the Table 5.1 readings compared in docs/models.md.
//!
//! Run: python scripts/golden_sagate.py  (needs torch, safetensors, numpy).
//! """
//! import math
//! import sys
//! from functools import partial
//!
//! import numpy as np
//! import torch
//! import torch.nn as nn
//! import torch.nn.functional as F
//! from safetensors.torch import save_file
//!
//! def conv3x3(i, o, s=1):
//!     return nn.Conv2d(i, o, 3, s, 1, bias=False)
//!
//! class DualBasicBlock(nn.Module):
//!     def __init__(self, inplanes, planes, stride=1, downsample=None):
//!         super().__init__()
//!         self.conv1 = conv3x3(inplanes, planes, stride); self.bn1 = nn.BatchNorm2d(planes)
//!         self.relu = nn.ReLU(); self.relu_inplace = nn.ReLU()
//!         self.conv2 = conv3x3(planes, planes); self.bn2 = nn.BatchNorm2d(planes)
//!         self.hha_conv1 = conv3x3(inplanes, planes, stride); self.hha_bn1 = nn.BatchNorm2d(planes)
//!         self.hha_relu = nn.ReLU(); self.hha_relu_inplace = nn.ReLU()
//!         self.hha_conv2 = conv3x3(planes, planes); self.hha_bn2 = nn.BatchNorm2d(planes)
//!         self.downsample = downsample; self.hha_downsample = downsample
//!     def forward(self, x):
//!         x1, x2 = x
//!         r1 = x1 if self.downsample is None else self.downsample(x1)
//!         o1 = self.bn2(self.conv2(self.relu(self.bn1(self.conv1(x1)))))
//!         r2 = x2 if self.hha_downsample is None else self.hha_downsample(x2)
//!         o2 = self.hha_bn2(self.hha_conv2(self.hha_relu(self.hha_bn1(self.hha_conv1(x2)))))
//!         return [self.relu_inplace(o1 + r1), self.relu_inplace(o2 + r2)]
//!
//! class FilterLayer(nn.Module):
//!     def __init__(self, in_planes, out_planes, reduction=16):
//!         super().__init__()
//!         self.avg_pool = nn.AdaptiveAvgPool2d(1)
//!         self.fc = nn.Sequential(nn.Linear(in_planes, out_planes // reduction), nn.ReLU(),
//!                                 nn.Linear(out_planes // reduction, out_planes), nn.Sigmoid())
//!         self.out_planes = out_planes
//!     def forward(self, x):
//!         b, c, _, _ = x.size()
//!         return self.fc(self.avg_pool(x).view(b, c)).view(b, self.out_planes, 1, 1)
//!
//! class FSP(nn.Module):
//!     def __init__(self, in_planes, out_planes, reduction=16):
//!         super().__init__()
//!         self.filter = FilterLayer(2 * in_planes, out_planes, reduction)
//!     def forward(self, guide, main):
//!         return main + self.filter(torch.cat((guide, main), 1)) * guide
//!
//! class SAGate(nn.Module):
//!     def __init__(self, in_planes, out_planes, reduction=16):
//!         super().__init__()
//!         self.fsp_rgb = FSP(in_planes, out_planes, reduction)
//!         self.fsp_hha = FSP(in_planes, out_planes, reduction)
//!         self.gate_rgb = nn.Conv2d(in_planes * 2, 1, 1, bias=True)
//!         self.gate_hha = nn.Conv2d(in_planes * 2, 1, 1, bias=True)
//!         self.relu1 = nn.ReLU(); self.relu2 = nn.ReLU(); self.softmax = nn.Softmax(dim=1)
//!     def forward(self, x):
//!         rgb, hha = x
//!         rec_rgb = self.fsp_rgb(hha, rgb); rec_hha = self.fsp_hha(rgb, hha)
//!         cat = torch.cat([rec_rgb, rec_hha], 1)
//!         a = self.softmax(torch.cat([self.gate_rgb(cat), self.gate_hha(cat)], 1))
//!         merge = rgb * a[:, 0:1] + hha * a[:, 1:2]
//!         return [self.relu1((rgb + merge) / 2), self.relu2((hha + merge) / 2)], merge
//!
//! class DualResNet(nn.Module):
//!     def __init__(self, layers, widths, thermal_ch=1):
//!         super().__init__()
//!         w0 = widths[0]
//!         self.inplanes = w0
//!         self.conv1 = nn.Conv2d(3, w0, 7, 2, 3, bias=False)
//!         self.hha_conv1 = nn.Conv2d(thermal_ch, w0, 7, 2, 3, bias=False)
//!         self.bn1 = nn.BatchNorm2d(w0); self.hha_bn1 = nn.BatchNorm2d(w0)
//!         self.relu = nn.ReLU(); self.hha_relu = nn.ReLU()
//!         self.maxpool = nn.MaxPool2d(3, 2, 1); self.hha_maxpool = nn.MaxPool2d(3, 2, 1)
//!         for l, (n, w) in enumerate(zip(layers, widths)):
//!             setattr(self, f"layer{l+1}", self._make_layer(w, n, 1 if l == 0 else 2))
//!         self.sagates = nn.ModuleList([SAGate(w, w) for w in widths])
//!     def _make_layer(self, planes, blocks, stride):
//!         ds = None
//!         if stride != 1 or self.inplanes != planes:
//!             ds = nn.Sequential(nn.Conv2d(self.inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes))
//!         ls = [DualBasicBlock(self.inplanes, planes, stride, ds)]
//!         self.inplanes = planes
//!         ls += [DualBasicBlock(planes, planes) for _ in range(1, blocks)]
//!         return nn.Sequential(*ls)
//!     def forward(self, x1, x2):
//!         x1 = self.maxpool(self.relu(self.bn1(self.conv1(x1))))
//!         x2 = self.hha_maxpool(self.hha_relu(self.hha_bn1(self.hha_conv1(x2))))
//!         x = [x1, x2]; merges = []
//!         for l in range(len(self.sagates)):
//!             x = getattr(self, f"layer{l+1}")(x)
//!             x, m = self.sagates[l](x)
//!             merges.append(m)
//!         return merges
//!
//! class ASPP(nn.Module):
//!     def __init__(self, in_channels, out_channels, dilation_rates=(12, 24, 36), hidden_channels=256):
//!         super().__init__()
//!         self.map_convs = nn.ModuleList([
//!             nn.Conv2d(in_channels, hidden_channels, 1, bias=False),
//!             nn.Conv2d(in_channels, hidden_channels, 3, bias=False, dilation=dilation_rates[0], padding=dilation_rates[0]),
//!             nn.Conv2d(in_channels, hidden_channels, 3, bias=False, dilation=dilation_rates[1], padding=dilation_rates[1]),
//!             nn.Conv2d(in_channels, hidden_channels, 3, bias=False, dilation=dilation_rates[2], padding=dilation_rates[2])])
//!         self.map_bn = nn.BatchNorm2d(hidden_channels * 4)
//!         self.global_pooling_conv = nn.Conv2d(in_channels, hidden_channels, 1, bias=False)
//!         self.global_pooling_bn = nn.BatchNorm2d(hidden_channels)
//!         self.red_conv = nn.Conv2d(hidden_channels * 4, out_channels, 1, bias=False)
//!         self.pool_red_conv = nn.Conv2d(hidden_channels, out_channels, 1, bias=False)
//!         self.red_bn = nn.BatchNorm2d(out_channels)
//!         self.leak_relu = nn.LeakyReLU()
//!     def forward(self, x):
//!         out = torch.cat([m(x) for m in self.map_convs], 1)
//!         out = self.red_conv(self.leak_relu(self.map_bn(out)))
//!         pool = x.view(x.size(0), x.size(1), -1).mean(dim=-1).view(x.size(0), x.size(1), 1, 1)
//!         pool = self.pool_red_conv(self.leak_relu(self.global_pooling_bn(self.global_pooling_conv(pool))))
//!         out = out + pool.repeat(1, 1, x.size(2), x.size(3))
//!         return self.leak_relu(self.red_bn(out))
//!
//! class _FCNHead(nn.Module):
//!     def __init__(self, in_channels, channels):
//!         super().__init__()
//!         inter = in_channels // 4
//!         self.block = nn.Sequential(nn.Conv2d(in_channels, inter, 3, padding=1, bias=False),
//!                                    nn.BatchNorm2d(inter), nn.ReLU(), nn.Dropout(0.1),
//!                                    nn.Conv2d(inter, channels, 1))
//!     def forward(self, x):
//!         return self.block(x)
//!
//! class Head(nn.Module):
//!     def __init__(self, classes, c_low, c_high, hidden=256, aux=True):
//!         super().__init__()
//!         self.aspp = ASPP(c_high, hidden, [6, 12, 18], hidden_channels=hidden)
//!         self.reduce = nn.Sequential(nn.Conv2d(c_low, 48, 1, bias=False), nn.BatchNorm2d(48), nn.ReLU())
//!         self.last_conv = nn.Sequential(
//!             nn.Conv2d(hidden + 48, hidden, 3, 1, 1, bias=False), nn.BatchNorm2d(hidden), nn.ReLU(),
//!             nn.Conv2d(hidden, hidden, 3, 1, 1, bias=False), nn.BatchNorm2d(hidden), nn.ReLU(), nn.Dropout2d(0.1))
//!         self.classify = nn.Conv2d(hidden, classes, 1, bias=True)
//!         self.auxlayer = _FCNHead(c_high, classes) if aux else None
//!     def forward(self, f_list):
//!         f = self.aspp(f_list[-1])
//!         low = f_list[0]
//!         lowr = self.reduce(low)
//!         f = F.interpolate(f, size=low.shape[2:], mode='bilinear', align_corners=True)
//!         pred = self.classify(self.last_conv(torch.cat((f, lowr), 1)))
//!         aux = self.auxlayer(f_list[-1]) if self.auxlayer is not None else None
//!         return pred, aux
//!
//! class SAGateNet(nn.Module):
//!     def __init__(self, layers, widths, hidden=256, aux=True, dilate=True):
//!         super().__init__()
//!         self.backbone = DualResNet(layers, widths)
//!         if dilate:
//!             d = 2
//!             for m in getattr(self.backbone, f"layer{len(widths)}").children():
//!                 m.apply(partial(self._nostride_dilate, dilate=d)); d *= 2
//!         self.head = Head(1, widths[0], widths[-1], hidden, aux)
//!     @staticmethod
//!     def _nostride_dilate(m, dilate):
//!         if isinstance(m, nn.Conv2d):
//!             if m.stride == (2, 2):
//!                 m.stride = (1, 1)
//!             if m.kernel_size == (3, 3):
//!                 m.dilation = (dilate, dilate); m.padding = (dilate, dilate)
//!     def forward(self, thermal, rgb):
//!         h, w = thermal.shape[2:]
//!         merges = self.backbone(rgb, thermal)
//!         pred, aux = self.head(merges)
//!         pred = F.interpolate(pred, size=(h, w), mode='bilinear', align_corners=True)
//!         if aux is None:
//!             return pred
//!         return pred, F.interpolate(aux, size=(h, w), mode='bilinear', align_corners=True)
//!
//!
//! def fill(n, k, phase):
//!     """sin(0.7·i + 1.1·k + phase) for i < n, in float64."""
//!     i = np.arange(n, dtype=np.float64)
//!     return np.sin(0.7 * i + 1.1 * k + phase)
//!
//!
//! def set_weights(model):
//!     """Every state-dict tensor, keys in sorted order k = 0, 1, …, from `fill` (a shared
//!     module's tensor ends with the value of its last key, `hha_downsample`)."""
//!     sd = model.state_dict()
//!     keys = sorted(k for k in sd if not k.endswith("num_batches_tracked"))
//!     for k, name in enumerate(keys):
//!         t = sd[name]
//!         s = fill(t.numel(), k, 0.0)
//!         if t.dim() >= 2:  # conv and linear weights
//!             fan = t.numel() // t.shape[0]
//!             v = s * 1.2 / math.sqrt(fan)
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
//! def inputs(h, w):
//!     th = 0.5 + 0.5 * np.sin(0.37 * np.arange(h * w) + 0.3)
//!     rgb = 0.5 + 0.5 * np.sin(0.23 * np.arange(3 * h * w) + 1.7)
//!     as_t = lambda a, c: torch.from_numpy(a.astype(np.float32)).reshape(1, c, h, w)
//!     return as_t(th, 1), as_t(rgb, 3)
//!
//!
//! R18, R34 = [2, 2, 2, 2], [3, 4, 6, 3]
//!
//!
//! def run(layers, widths, h, w):
//!     torch.manual_seed(0)
//!     m = SAGateNet(layers, widths[:4], hidden=widths[4]).eval()
//!     with torch.no_grad():
//!         set_weights(m)
//!         th, rgb = inputs(h, w)
//!         pred, aux = m(th, rgb)
//!         return m, pred.contiguous(), aux.contiguous()
//!
//!
//! def counts():
//!     """Parameter counts (M) of the readings of Table 5.1 (SAGate18 9.82, -1L 9.67, 34 14.99)."""
//!     p = lambda m: sum(t.numel() for t in m.parameters()) / 1e6
//!     for name, widths in (("torchvision widths", [64, 128, 256, 512]),
//!                          ("half widths", [32, 64, 128, 256]),
//!                          ("layer4 dropped", [64, 128, 256])):
//!         r18 = SAGateNet(R18[:len(widths)], widths)
//!         r18_1l = SAGateNet(R18[:len(widths)], widths, aux=False)
//!         r34 = SAGateNet(R34[:len(widths)], widths)
//!         print(f"{name}: SAGate18 {p(r18):.2f} M, SAGate18-1L {p(r18_1l):.2f} M, "
//!               f"SAGate34 {p(r34):.2f} M")
//!
//!
//! def main(out_dir):
//!     counts()
//!     tiny, tp, ta = run(R18, [16, 16, 32, 32, 16], 37, 45)
//!     # Cloned: `downsample` and `hha_downsample` share storage, which save_file refuses.
//!     save_file({k: v.contiguous().clone() for k, v in tiny.state_dict().items()},
//!               f"{out_dir}/sagate_tiny_pytorch.safetensors")
//!     _, p18, a18 = run(R18, [32, 64, 128, 256, 256], 35, 29)
//!     _, p34, _ = run(R34, [32, 64, 128, 256, 256], 33, 31)
//!     save_file({"tiny_pred": tp, "tiny_aux": ta, "r18_pred": p18, "r18_aux": a18, "r34_pred": p34},
//!               f"{out_dir}/sagate_golden.safetensors")
//!     for k, v in (("tiny", tp), ("tiny aux", ta), ("r18", p18), ("r18 aux", a18), ("r34", p34)):
//!         print(k, tuple(v.shape), float(v.abs().mean()), float(v.std()))
//!
//!
//! if __name__ == "__main__":
//!     main(sys.argv[1] if len(sys.argv) > 1 else "tests/data")
//! ```

use fusionseg::backend::Plan;
use fusionseg::nn::models::sagate::AUX_OUTPUT;
use fusionseg::nn::models::{load_model, ModelConfig, ModelKind};
use fusionseg::nn::weights::{decode_tensor, named_tensors};
use fusionseg::nn::Graph;
use fusionseg::Tensor;
use safetensors::SafeTensors;

mod common;
use common::backends::Tolerance;
use common::{
    assert_names_all, check_golden, checkpoint_bytes, data, formula_inputs, gpu, load_error,
    run_cpu, set_formula_weights,
};

/// Sets every parameter slot of `g` as the script's `set_weights` does: keys sorted (the
/// reference's list, which has each shared downsample under both names, as this graph does),
/// the k-th key's values from `fill(·, k)` scaled by its role; then, as the reference's one
/// shared module ends with the values of its last key, `downsample` takes `hha_downsample`'s.
fn set_weights(g: &mut Graph) {
    set_formula_weights(g, 1.2);
    let tied: Vec<(usize, usize)> = g
        .nodes
        .iter()
        .enumerate()
        .filter(|(_, n)| n.name.contains(".hha_downsample."))
        .map(|(i, n)| {
            let twin = n.name.replace(".hha_downsample.", ".downsample.");
            (i, g.nodes.iter().position(|m| m.name == twin).unwrap())
        })
        .collect();
    for (from, to) in tied {
        let op = g.nodes[from].op.clone();
        g.nodes[to].op = op;
    }
}

fn golden(name: &str) -> Vec<f32> {
    let bytes = std::fs::read(data("sagate_golden.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    decode_tensor(&st.tensor(name).unwrap(), None).unwrap()
}

fn formula(kind: ModelKind, widths: Option<Vec<usize>>) -> Graph {
    let mut g = kind.build(&ModelConfig { widths, seed: 0 }).unwrap();
    set_weights(&mut g);
    g
}

#[test]
fn pytorch_state_dict_loads_strictly_and_matches_the_reference() {
    let path = data("sagate_tiny_pytorch.safetensors");
    let (kind, g) = load_model(&path, Some(ModelKind::SAGate18)).unwrap();
    assert_eq!(kind, ModelKind::SAGate18);
    // Width inference read the widths off the tensor shapes, and the values are the script's.
    assert_eq!(
        g,
        formula(ModelKind::SAGate18, Some(vec![16, 16, 32, 32, 16])),
        "loaded state dict differs from the formula weights"
    );
    let y = run_cpu(&g, &formula_inputs(37, 45));
    assert_eq!(y[0].shape(), [1, 1, 37, 45]);
    assert_eq!(g.nodes[g.outputs[1]].name, AUX_OUTPUT);
    check_golden("sagate tiny vs PyTorch", &y[0], &golden("tiny_pred"));
    check_golden("sagate tiny aux vs PyTorch", &y[1], &golden("tiny_aux"));
}

#[test]
fn full_sagate18_and_sagate34_with_formula_weights_match_the_reference() {
    let g = formula(ModelKind::SAGate18, None);
    let y = run_cpu(&g, &formula_inputs(35, 29));
    check_golden("sagate18 vs PyTorch", &y[0], &golden("r18_pred"));
    check_golden("sagate18 aux vs PyTorch", &y[1], &golden("r18_aux"));
    let g = formula(ModelKind::SAGate34, None);
    let y = run_cpu(&g, &formula_inputs(33, 31));
    check_golden("sagate34 vs PyTorch", &y[0], &golden("r34_pred"));
}

#[test]
fn parameter_counts_against_table_5_1() {
    let count = |k: ModelKind| k.build(&ModelConfig::seeded(0)).unwrap().parameter_count();
    let (r18, r18_1l, r34) = (
        count(ModelKind::SAGate18),
        count(ModelKind::SAGate18SingleLoss),
        count(ModelKind::SAGate34),
    );
    // Both downsample shortcuts counted (the reference's parameters() counts the shared one
    // once: 9 258 214, 9 110 565, 14 316 006).
    assert_eq!((r18, r18_1l, r34), (9_302_310, 9_154_661, 14_360_102));
    for (k, n) in [
        (ModelKind::SAGate18, r18),
        (ModelKind::SAGate18SingleLoss, r18_1l),
        (ModelKind::SAGate34, r34),
    ] {
        let table = k.reference_params_m().unwrap();
        let m = n as f64 / 1e6;
        assert!(
            (m - table).abs() <= 0.1 * table,
            "{k}: {m:.3} M vs {table} M"
        );
    }
    // The single-loss variant lacks exactly the auxiliary FCN head: 256·64·9 + 2·64 + 64 + 1,
    // Table 5.1's 9.82 − 9.67 = 0.15 M.
    assert_eq!(r18 - r18_1l, 147_649);
    let g = ModelKind::SAGate18SingleLoss
        .build(&ModelConfig::seeded(0))
        .unwrap();
    assert_eq!(g.outputs.len(), 1);
    let names: Vec<String> = named_tensors(&g).into_iter().map(|t| t.name).collect();
    for key in [
        "backbone.conv1.weight",
        "backbone.hha_conv1.weight",
        "backbone.layer4.1.hha_conv2.weight",
        "backbone.layer2.0.hha_downsample.1.running_var",
        "backbone.sagates.3.fsp_hha.filter.fc.2.weight",
        "backbone.sagates.0.gate_rgb.bias",
        "head.aspp.map_convs.3.weight",
        "head.aspp.pool_red_conv.weight",
        "head.reduce.1.running_mean",
        "head.last_conv.4.weight",
        "head.classify.bias",
    ] {
        assert!(names.iter().any(|n| n == key), "no {key}");
    }
    assert!(!names.iter().any(|n| n.starts_with("head.auxlayer")));
}

#[test]
fn another_architectures_checkpoint_names_missing_and_unexpected_keys() {
    let path = data("sagate_tiny_pytorch.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    assert_names_all(
        &load_error(&bytes, &path, ModelKind::RTFNet18),
        &[
            "missing tensor 'encoder_rgb_conv1.weight'",
            "unexpected tensor 'backbone.conv1.weight'",
        ],
    );
    // SAGate18's checkpoint is no SAGate18-1L: the auxiliary head is unexpected.
    assert_names_all(
        &load_error(&bytes, &path, ModelKind::SAGate18SingleLoss),
        &["unexpected tensor 'head.auxlayer.block.0.weight'"],
    );
    // And a SAGate18-1L checkpoint lacks it for SAGate18.
    let single = checkpoint_bytes(ModelKind::SAGate18SingleLoss, None, 1);
    assert_names_all(
        &load_error(&single, &path, ModelKind::SAGate18),
        &["missing tensor 'head.auxlayer.block.0.weight'"],
    );
}

#[test]
fn gpu_matches_cpu_on_an_odd_input_at_a_small_width() {
    let Some(gpu) = gpu("sagate18 parity") else {
        return;
    };
    for kind in [ModelKind::SAGate18, ModelKind::SAGate34] {
        let g = kind
            .build(&ModelConfig {
                widths: Some(vec![16, 16, 32, 32, 16]),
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
            Tolerance::RESNET_MODEL.assert_close(
                &format!("{kind} output {k} gpu vs cpu"),
                &w.shape(),
                gt.data(),
                w.data(),
            );
        }
    }
}
