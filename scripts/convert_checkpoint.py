"""Convert a PyTorch checkpoint (.pth / .pt / .ckpt) into a safetensors file fusionseg loads.

fusionseg's models use the reference implementations' parameter names (torchvision ResNet
names inside the ResNet encoders, SegFormer MiT names inside the CMX encoders, Magic Leap's
names in SuperPoint and SuperGlue, the original repositories' module paths around them), so a
state dict converts without renaming:

    python scripts/convert_checkpoint.py model.pth model.safetensors [--model rtfnet18]
        [--key state_dict] [--keep P] [--strip P] [--drop P]

    python scripts/convert_checkpoint.py superpoint_v1.pth superpoint.safetensors
    python scripts/convert_checkpoint.py superglue_outdoor.pth superglue_outdoor.safetensors
    python scripts/convert_checkpoint.py mit_b0.pth mit_b0.safetensors --drop head.
    python scripts/convert_checkpoint.py segformer.b0.pth enc.safetensors --keep backbone. --strip backbone.
    python scripts/convert_checkpoint.py cmx.pth cmx.safetensors --model cmx-b0 --strip module.

* the state dict is taken from the checkpoint itself or from the entry named by --key (many
  training scripts save {"state_dict": ..., "optimizer": ...}; "state_dict" and "model" are
  tried when --key is not given);
* --keep P keeps only keys starting with P (tested before stripping); --strip P removes the
  prefix P from every key that has it (nn.DataParallel saves "module.…", mmseg "backbone.…");
  --drop P drops keys starting with P (after stripping, e.g. an ImageNet classifier `head.`);
  each may be given several times;
* tensors are written as float32, contiguous, each with its own storage (a module shared
  under two names, as SA-Gate's `downsample` / `hha_downsample`, is written under both); integer buffers (BatchNorm's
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
    ap.add_argument("--key", help="checkpoint entry holding the state dict")
    ap.add_argument("--keep", action="append", default=[], help="keep only keys with this prefix")
    ap.add_argument("--strip", action="append", default=[], help="prefix removed from every key")
    ap.add_argument("--drop", action="append", default=[], help="drop keys with this prefix")
    args = ap.parse_args()
    ckpt = torch.load(args.src, map_location="cpu", weights_only=False)
    sd = state_dict_of(ckpt, args.key)
    out = {}
    for name, t in sd.items():
        if not torch.is_tensor(t) or not t.is_floating_point():
            continue
        if args.keep and not any(name.startswith(p) for p in args.keep):
            continue
        for p in args.strip:
            if name.startswith(p):
                name = name[len(p):]
        if any(name.startswith(p) for p in args.drop):
            continue
        # Cloned: keys of one shared module (SA-Gate's `downsample` / `hha_downsample`) share
        # storage, which save_file refuses.
        out[name] = t.detach().to(torch.float32).contiguous().clone()
    meta = {"model": args.model} if args.model else None
    save_file(out, args.dst, metadata=meta)
    print(f"{len(out)} tensors -> {args.dst}")


if __name__ == "__main__":
    main()
