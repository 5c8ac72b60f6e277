"""Golden outputs of GMNet18, GMNet18-1L and GMNet34 (seed 001 §4.1.4), for tests/gmnet.rs.

The model is the restatement of Jinfu0913/GMNet `toolbox/models/GMNet.py` in
scripts/gmnet_params.py (`GMNet`), read as fusionseg builds it: semantic + binary outputs with
the boundary branch removed (seed Fig. 4.6); GMNet18-1L the semantic output alone. Eval mode.

Weights are a formula of the index (`fill`, as scripts/golden_sagate.py, with the conv scale
0.5 instead of 1.2: GMNet's products of features grow fast with a formula's correlated
weights), so the Rust test rebuilds them without a weight file; inputs are rgb
[1, 3, 64, 96] and thermal [1, 1, 64, 96] uniform in [0, 1) (torch seed 2; sides divisible
by 32, as the reference's ×2 upsamplings need). Writes, under tests/data/:

* gmnet_tiny_pytorch.safetensors: the state dict of a tiny GMNet18 (widths 4, 16, 16, 16,
  fusion 16; the reference's fusion needs at least 16 channels) in float16 (to keep the file
  small) as `safetensors.torch.save_file(model.half().state_dict())` writes it
  (num_batches_tracked included); its outputs are those of the float16-rounded weights;
* gmnet_golden.safetensors: `rgb`, `thermal`, `tiny_semantic`, `tiny_binary` (the tiny
  model), `r18_semantic`, `r18_binary` (full-width GMNet18), `r18_1l_semantic` (GMNet18-1L),
  `r34_semantic`, `r34_binary` (GMNet34).

Run: python scripts/golden_gmnet.py  (needs torch, safetensors, numpy).
"""
import math
import os
import sys

import numpy as np
import torch
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gmnet_params import GMNet  # noqa: E402

TINY = (4, 16, 16, 16, 16)
BOTH = ("semantic", "attention", "binary")


def fill(n, k, phase):
    """sin(0.7·i + 1.1·k + phase) for i < n, in float64."""
    i = np.arange(n, dtype=np.float64)
    return np.sin(0.7 * i + 1.1 * k + phase)


def set_weights(model):
    """Every state-dict tensor, keys in sorted order k = 0, 1, …, from `fill`."""
    sd = model.state_dict()
    keys = sorted(k for k in sd if not k.endswith("num_batches_tracked"))
    for k, name in enumerate(keys):
        t = sd[name]
        s = fill(t.numel(), k, 0.0)
        if t.dim() >= 2:  # conv weights
            fan = t.numel() // t.shape[0]
            v = s * 0.5 / math.sqrt(fan)
        elif name.endswith("running_var"):
            v = 1.0 + 0.5 * s * s
        elif name.endswith("running_mean"):
            v = 0.1 * s
        elif name.endswith("bias"):
            v = 0.1 + 0.1 * s
        else:  # BatchNorm weight (γ)
            v = 1.0 + 0.2 * s
        t.copy_(torch.from_numpy(v.astype(np.float32)).reshape(t.shape))


def model(depth, heads, widths=(64, 128, 256, 512, 64)):
    net = GMNet(depth, heads, widths)
    with torch.no_grad():
        set_weights(net)
    return net.eval()


def main():
    g = torch.Generator().manual_seed(2)
    rgb = torch.rand(1, 3, 64, 96, generator=g)
    thermal = torch.rand(1, 1, 64, 96, generator=g)
    golden = {"rgb": rgb, "thermal": thermal}
    cases = [
        ("tiny", 18, BOTH, TINY),
        ("r18", 18, BOTH, (64, 128, 256, 512, 64)),
        ("r18_1l", 18, ("semantic",), (64, 128, 256, 512, 64)),
        ("r34", 34, BOTH, (64, 128, 256, 512, 64)),
    ]
    for tag, depth, heads, widths in cases:
        net = model(depth, heads, widths)
        if tag == "tiny":
            net = net.half().float()
        with torch.no_grad():
            outs = net(rgb, thermal)
        for name, y in zip(("semantic", "binary"), outs):
            golden[f"{tag}_{name}"] = y.contiguous()
            print(tag, name, tuple(y.shape), f"max |y| {y.abs().max():.4g}, std {y.std():.4g}")
        if tag == "tiny":
            save_file(net.half().state_dict(), "tests/data/gmnet_tiny_pytorch.safetensors")
            print("tiny parameters", sum(p.numel() for p in net.parameters()))
    save_file(golden, "tests/data/gmnet_golden.safetensors")


if __name__ == "__main__":
    main()
