"""Golden outputs of GMNet's fusion and decoder blocks (seed 001 §4.1.4), for tests/gmnet_blocks.rs.

The blocks are the restatement of Jinfu0913/GMNet `toolbox/models/GMNet.py` in
scripts/gmnet_params.py (`Fuseblock`, `LFE`, `DecoderWithout`), at small widths: a
`Fuseblock(24, 8)` named `densefuse1` on (rgb, thermal) followed by a `DecoderWithout(8)` named
`md` (output 0), and an `LFE(24, 32)` named `lfe2` on (rgb, thermal) (output 1). Weights and
BatchNorm statistics are random (torch seed 0), the model is in eval mode; inputs are two
[1, 24, 9, 11] tensors (uniform in [0, 1), seed 1). Writes, under tests/data/:

* gmnet_blocks_pytorch.safetensors: the state dict exactly as
  `safetensors.torch.save_file(model.state_dict())` writes it (num_batches_tracked included);
* gmnet_blocks_golden.safetensors: `rgb`, `thermal`, `out0`, `out1`.

Run: python scripts/golden_gmnet_blocks.py  (needs torch, safetensors).
"""
import os
import sys

import torch
import torch.nn as nn
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gmnet_params import LFE, DecoderWithout, Fuseblock  # noqa: E402


class Blocks(nn.Module):
    def __init__(self):
        super().__init__()
        self.densefuse1 = Fuseblock(24, 8)
        self.md = DecoderWithout(8)
        self.lfe2 = LFE(24, 32)

    def forward(self, rgb, thermal):
        return self.md(self.densefuse1(rgb, thermal)), self.lfe2(rgb, thermal)


def main():
    torch.manual_seed(0)
    model = Blocks()
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.weight.uniform_(0.6, 1.4)
                m.bias.uniform_(-0.2, 0.2)
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 1.5)
    model.eval()
    g = torch.Generator().manual_seed(1)
    rgb = torch.rand(1, 24, 9, 11, generator=g)
    thermal = torch.rand(1, 24, 9, 11, generator=g)
    with torch.no_grad():
        out0, out1 = model(rgb, thermal)
    save_file(model.state_dict(), "tests/data/gmnet_blocks_pytorch.safetensors")
    save_file(
        {"rgb": rgb, "thermal": thermal, "out0": out0.contiguous(), "out1": out1.contiguous()},
        "tests/data/gmnet_blocks_golden.safetensors",
    )
    print("out0", tuple(out0.shape), "out1", tuple(out1.shape))


if __name__ == "__main__":
    main()
