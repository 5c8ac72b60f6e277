"""Convert a PyTorch checkpoint (.pth / .pt / .ckpt) into a safetensors file fusionseg loads.

fusionseg's models use the reference implementations' parameter names (torchvision ResNet
names inside the ResNet encoders, the original repositories' module paths around them), so a
state dict converts without renaming:

    python scripts/convert_checkpoint.py model.pth model.safetensors [--model rtfnet18]
        [--strip-prefix module.] [--key state_dict]

* the state dict is taken from the checkpoint itself or from the entry named by --key (many
  training scripts save {"state_dict": ..., "optimizer": ...}; "state_dict" and "model" are
  tried when --key is not given);
* --strip-prefix removes a prefix from every key (nn.DataParallel saves "module.…");
* tensors are written as float32, contiguous; integer buffers (BatchNorm's
  num_batches_tracked) are dropped, fusionseg ignores them anyway;
* --model writes fusionseg's `model` metadata, so `fusionseg infer --weights` needs no
  --model; without it the model must be named when loading. Widths are read off the tensor
  shapes either way.

Loading is strict: `fusionseg` names every missing, unexpected or mis-shaped tensor.
Needs torch and safetensors (not needed by fusionseg itself).
"""
import argparse

import torch
from safetensors.torch import save_file


def state_dict_of(ckpt, key):
    if key is not None:
        return ckpt[key]
    if isinstance(ckpt, dict):
        for k in ("state_dict", "model"):
            if k in ckpt and isinstance(ckpt[k], dict):
                return ckpt[k]
    if isinstance(ckpt, torch.nn.Module):
        return ckpt.state_dict()
    return ckpt


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--model", help="fusionseg model name written to the metadata")
    ap.add_argument("--strip-prefix", default="", help="prefix removed from every key")
    ap.add_argument("--key", help="checkpoint entry holding the state dict")
    args = ap.parse_args()
    ckpt = torch.load(args.src, map_location="cpu", weights_only=False)
    sd = state_dict_of(ckpt, args.key)
    out = {}
    for name, t in sd.items():
        if not torch.is_tensor(t) or not t.is_floating_point():
            continue
        if args.strip_prefix and name.startswith(args.strip_prefix):
            name = name[len(args.strip_prefix):]
        out[name] = t.detach().to(torch.float32).contiguous()
    meta = {"model": args.model} if args.model else None
    save_file(out, args.dst, metadata=meta)
    print(f"{len(out)} tensors -> {args.dst}")


if __name__ == "__main__":
    main()
