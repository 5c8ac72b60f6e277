#!/usr/bin/env python3
"""PyTorch peer of `fusionseg bench train`: the same training steps, timed in PyTorch on the CPU.

`fusionseg bench train --describe DIR` writes one JSON per job (the engine's graph — ops,
attributes, parameter shapes, wiring —, its fit configuration and the sample shapes). This
script rebuilds each graph as a `torch.nn.Module` node by node, so both sides run the same
network, and times one optimisation step: forward in training mode (batch statistics in
BatchNorm, frozen modules in eval mode without gradients, as the engine freezes them), the
job's loss, backward, Adam (fused where PyTorch has it) and the max-norm constraint. Inputs are
random of the job's shapes. Augmentation is not applied here (the engine's step includes it),
so the comparison is conservative for the engine.

Not part of CI (PyTorch is a measuring peer only). From the repository root:

    cargo build --release
    target/release/fusionseg bench train --describe /tmp/jobs
    python benches/peer_torch_train.py /tmp/jobs --threads 2
    target/release/fusionseg bench train --runs 3     # the engine's medians, same machine

The two tables are put side by side in the README as ratios measured in one session.
"""

import argparse
import glob
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


def activation(x, a):
    if a == "none":
        return x
    if a == "relu":
        return F.relu(x)
    if a == "sigmoid":
        return torch.sigmoid(x)
    if a == "tanh":
        return torch.tanh(x)
    return F.leaky_relu(x, a["leaky_relu"])


class GraphModule(nn.Module):
    """The engine's graph (`Graph::describe`) as a PyTorch module."""

    def __init__(self, desc):
        super().__init__()
        self.desc = desc
        self.layers = nn.ModuleDict()
        for node in desc["nodes"]:
            a, key = node["attrs"], self.key(node)
            if node["op"] == "conv2d":
                oc, icg, kh, kw = a["weight"]
                self.layers[key] = nn.Conv2d(icg * a["groups"], oc, (kh, kw), a["stride"],
                                             a["padding"], a.get("dilation", 1),
                                             groups=a["groups"], bias=a["bias"])
            elif node["op"] == "linear":
                # Held as the engine holds it: a 1×1 conv over the tokens of the NCHW tensor.
                oc, ic = a["weight"]
                self.layers[key] = nn.Conv2d(ic, oc, 1, bias=a["bias"])
            elif node["op"] == "conv_transpose2d":
                ic, oc, kh, kw = a["weight"]
                self.layers[key] = nn.ConvTranspose2d(ic, oc, (kh, kw), a["stride"], a["padding"],
                                                      a["output_padding"], bias=a["bias"])
            elif node["op"] == "batch_norm":
                self.layers[key] = nn.BatchNorm2d(a["channels"], a["eps"], a["momentum"])

    @staticmethod
    def key(node):
        return node["name"].replace(".", "__")

    def forward(self, *inputs):
        values = []
        for idx, node in enumerate(self.desc["nodes"]):
            a, op = node["attrs"], node["op"]
            xs = [values[i] for i in node["inputs"]]
            if op == "input":
                y = inputs[self.desc["inputs"].index(idx)]
            elif op == "linear":
                y = self.layers[self.key(node)](xs[0])
            elif op in ("conv2d", "conv_transpose2d"):
                y = activation(self.layers[self.key(node)](xs[0]), a["activation"])
            elif op == "batch_norm":
                y = self.layers[self.key(node)](xs[0])
            elif op == "activation":
                y = activation(xs[0], a["activation"])
            elif op == "affine":
                y = xs[0] * a["scale"] + a["shift"]
            elif op == "max_pool2x2":
                y = F.max_pool2d(xs[0], 2)
            elif op == "max_pool2d":
                y = F.max_pool2d(xs[0], a["kernel"], a["stride"], a["padding"])
            elif op == "global_avg_pool":
                y = xs[0].mean((2, 3), keepdim=True)
            elif op == "global_max_pool":
                y = xs[0].amax((2, 3), keepdim=True)
            elif op == "broadcast_mul":
                y = xs[0] * xs[1]
            elif op == "broadcast_add":
                y = xs[0] + xs[1]
            elif op == "slice":
                y = xs[0][:, a["start"]:a["start"] + a["len"]]
            elif op == "resize":
                size = a["size"]
                if "fixed" in size:
                    hw = tuple(size["fixed"])
                elif "like" in size:
                    hw = tuple(values[size["like"]].shape[2:])
                else:
                    hw = (xs[0].shape[2] * size["scale"], xs[0].shape[3] * size["scale"])
                if a["mode"] == "nearest":
                    y = F.interpolate(xs[0], size=hw, mode="nearest")
                else:
                    corners = a["mode"] == "bilinear_align_corners"
                    y = F.interpolate(xs[0], size=hw, mode="bilinear", align_corners=corners)
            elif op == "concat":
                y = torch.cat(xs, 1)
            elif op == "add":
                y = xs[0] + xs[1]
            elif op == "softmax":
                y = torch.softmax(xs[0], 1)
            elif op == "dropout":
                y = F.dropout(xs[0], 1.0 - a["keep"], self.training)
            else:
                raise ValueError(f"unknown op {op}")
            values.append(y)
        return [values[o] for o in self.desc["outputs"]]


def frozen_modules(model, prefixes):
    """Freezes the modules under `prefixes` (eval-mode BatchNorm, no gradients)."""
    frozen = []
    for node in model.desc["nodes"]:
        name = node["name"]
        if any(name == p or name.startswith(p + ".") for p in prefixes):
            m = model.layers[GraphModule.key(node)] if GraphModule.key(node) in model.layers else None
            if m is not None:
                frozen.append(m)
                for p in m.parameters():
                    p.requires_grad_(False)
    return frozen


def loss_fn(objective, out, target):
    if "BceLogits" in objective:
        return F.binary_cross_entropy_with_logits(out, target)
    if "SoftmaxL2" in objective:
        mask = F.interpolate(target, size=out.shape[2:], mode="nearest")
        one_hot = torch.cat([1.0 - mask, mask], 1)
        return ((out - one_hot) ** 2).mean()
    r = objective["Reconstruction"]
    return ((out - (target * r["scale"] + r["shift"])) ** 2).mean()


def time_job(job, runs, warmup):
    cfg = job["config"]
    model = GraphModule(job["graph"])
    model.train()
    frozen = frozen_modules(model, cfg["frozen"])
    for m in frozen:
        m.eval()
    params = [p for p in model.parameters() if p.requires_grad]
    adam = cfg["optimizer"]["Adam"]
    kwargs = dict(lr=cfg["schedule"]["base"], betas=(adam["beta1"], adam["beta2"]), eps=adam["eps"])
    try:
        opt = torch.optim.Adam(params, fused=True, **kwargs)
        opt_name = "fused Adam"
    except (RuntimeError, TypeError):
        opt = torch.optim.Adam(params, foreach=True, **kwargs)
        opt_name = "foreach Adam"
    b = cfg["batch_size"]
    scale = 255.0 if any(n["op"] == "affine" for n in job["graph"]["nodes"]) else 1.0
    inputs = [torch.rand(b, *s[1:]) * scale for s in job["input_shapes"]]
    ts = job["target_shape"]
    if job["target_is_mask"]:
        target = (torch.rand(b, *ts[1:]) < 0.1).float()
    else:
        target = inputs[0].clone()
    max_norm = cfg["max_norm"]
    max_norm_layer = None
    if max_norm:
        max_norm_layer = model.layers[max_norm[0].replace(".", "__")]

    def step():
        opt.zero_grad(set_to_none=True)
        out = model(*inputs)[0]
        loss = loss_fn(cfg["objective"], out, target)
        loss.backward()
        opt.step()
        if max_norm_layer is not None:
            with torch.no_grad():
                w = max_norm_layer.weight
                w.copy_(torch.renorm(w, 2, 0, max_norm[1]))

    for _ in range(warmup):
        step()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        step()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), opt_name


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("jobs", help="folder written by `fusionseg bench train --describe`, or one job file with --one")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--one", action="store_true", help="time the single job file given (internal)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.one:
        with open(args.jobs) as f:
            job = json.load(f)
        ms, opt_name = time_job(job, args.runs, args.warmup)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(json.dumps({"name": job["name"], "ms": ms, "peak_mib": peak, "optimizer": opt_name}))
        return
    print(f"PyTorch {torch.__version__}, {args.threads} threads, median of {args.runs} steps")
    print(f"{'step':<42} {'median ms':>10}  {'peak RSS MiB':>12}  optimiser")
    for path in sorted(glob.glob(os.path.join(args.jobs, "*.json"))):
        # One process per job, so each job's peak resident memory is its own.
        cmd = [sys.executable, __file__, path, "--one", "--threads", str(args.threads),
               "--runs", str(args.runs), "--warmup", str(args.warmup)]
        r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
        print(f"{r['name']:<42} {r['ms']:>10.1f}  {r['peak_mib']:>12.0f}  {r['optimizer']}")


if __name__ == "__main__":
    main()
