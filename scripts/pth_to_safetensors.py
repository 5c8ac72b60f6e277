#!/usr/bin/env python3
"""Converts a PyTorch checkpoint to the safetensors file fusionseg loads (`--weights`).

A plain conversion: the tensors keep their `state_dict` names, so a checkpoint of the
reference implementation loads into the engine's graph of the same architecture (the engine
refuses a file with missing, unexpected or mis-shaped tensors and names them all).

    python scripts/pth_to_safetensors.py mit_b0.pth mit_b0.safetensors --drop head.
    python scripts/pth_to_safetensors.py segformer.b0.pth enc.safetensors --strip backbone. --keep backbone.

--strip P   removes the prefix P from every key that has it (e.g. `backbone.` of an mmseg
            SegFormer checkpoint, `module.` of a DataParallel one);
--keep P    keeps only keys starting with P (before stripping);
--drop P    drops keys starting with P (after stripping; e.g. the ImageNet `head.`).
The checkpoint may hold the state dict itself or nest it under `state_dict` or `model`.
`*.num_batches_tracked` is kept (the engine ignores it). Values are written as float32.
"""
import argparse

import torch
from safetensors.torch import save_file


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("out")
    ap.add_argument("--strip", action="append", default=[])
    ap.add_argument("--keep", action="append", default=[])
    ap.add_argument("--drop", action="append", default=[])
    a = ap.parse_args()
    sd = torch.load(a.checkpoint, map_location="cpu", weights_only=True)
    for nest in ("state_dict", "model"):
        if isinstance(sd, dict) and nest in sd and isinstance(sd[nest], dict):
            sd = sd[nest]
    out = {}
    for k, v in sd.items():
        if not torch.is_tensor(v) or (a.keep and not any(k.startswith(p) for p in a.keep)):
            continue
        for p in a.strip:
            if k.startswith(p):
                k = k[len(p):]
        if any(k.startswith(p) for p in a.drop):
            continue
        out[k] = v.detach().to(torch.float32).contiguous()
    save_file(out, a.out)
    print(f"{len(out)} tensors -> {a.out}")


if __name__ == "__main__":
    main()
