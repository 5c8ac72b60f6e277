#!/usr/bin/env python3
"""Peer timings for `fusionseg bench models`: onnxruntime on the same graphs and weights.

Builds the ONNX graph of ToolNet-C, UNet-S, WNet-S and LNSeg-S from a fusionseg weight file
(safetensors; the architectures are those of docs/models.md, BatchNorm folded into the convs
as the engine's plans fold it), then times onnxruntime on the cases of `bench models`
(ToolNet-C 320×240, the others 640×512, batch 1 and 8) with the same thread count. The weight
files are by default those `bench models` runs: `fusionseg weights init --model M --seed 1`
(default widths); `--weights MODEL=FILE` takes another one.

Not part of CI (Python is only for peer measurements here). Usage, from the repository root:

    cargo build --release
    target/release/fusionseg bench models --backend cpu --runs 5 --json > /tmp/engine.json
    /work/venv/bin/python benches/peer_onnxruntime.py --check --engine-json /tmp/engine.json

`--check` first runs each model once through both onnxruntime and `fusionseg infer --backend
cpu` on the same random input and prints the largest difference (the ONNX rebuild must agree
with the engine, or the timings compare different graphs). `--engine-json` (the output of
`bench models --json`) adds the engine's medians and the ratio engine / onnxruntime.
`--profile K` prints each case's K slowest nodes instead (onnxruntime's profiler, median over
`--runs`), to set beside `fusionseg bench models --profile K`: a conv keeps its weights'
prefix in the name (`extractor.1.conv_5+LeakyRelu_nchwc`: fused with its activation, run in
the NCHWc layout).

`--alternate N` times the engine and onnxruntime in turn instead, N rounds: each round runs
`fusionseg bench models --backend cpu --case LABEL --json` (with `RAYON_NUM_THREADS` set to
`--threads`) and then onnxruntime on the same case, so both see the same machine load. It
prints every round's two medians and the median of the per-round ratios; on a shared machine
whose speed swings between runs, that ratio is the one to quote.
"""

import argparse
import json
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

BN_EPS = 1e-5
LEAKY_SLOPE = 0.2
BRANCH_CHANNELS = 32
DEFAULT_WIDTHS = {
    "toolnet-c": [64, 128, 256, 512],
    "unet-s": [32, 64, 64, 128, 256],
    "wnet-s": [32, 64, 64, 128, 256],
    "lnseg-s": [32, 64, 64, 128, 256],
}
# (model, height, width) of `bench models`, each at batch 1 and 8.
CASES = [("toolnet-c", 240, 320), ("wnet-s", 512, 640), ("unet-s", 512, 640), ("lnseg-s", 512, 640)]
DISPLAY = {"toolnet-c": "ToolNet-C", "unet-s": "UNet-S", "wnet-s": "WNet-S", "lnseg-s": "LNSeg-S"}
INPUTS = {  # graph inputs in order: (name, channels, value range max)
    "toolnet-c": [("rgb", 3, 255.0)],
    "unet-s": [("thermal", 1, 1.0)],
    "lnseg-s": [("thermal", 1, 1.0)],
    "wnet-s": [("thermal", 1, 1.0), ("rgb", 3, 1.0)],
}


def read_safetensors(path):
    """Tensors (float32 numpy arrays) and metadata of a safetensors file."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        blob = f.read()
    meta = header.pop("__metadata__", {}) or {}
    dtypes = {"F32": np.float32, "F16": np.float16}
    out = {}
    for name, info in header.items():
        a, b = info["data_offsets"]
        arr = np.frombuffer(blob[a:b], dtype=dtypes[info["dtype"]]).reshape(info["shape"])
        out[name] = arr.astype(np.float32)
    return out, meta


class Net:
    """An ONNX graph under construction, tracking every value's NCHW shape."""

    def __init__(self, weights):
        self.w = weights
        self.nodes, self.inits, self.inputs, self.shape = [], [], [], {}
        self.count = 0

    def fresh(self, hint):
        self.count += 1
        return f"{hint}_{self.count}"

    def const(self, name, arr):
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(arr, np.float32), name))
        return name

    def input(self, name, shape):
        self.inputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, shape))
        self.shape[name] = list(shape)
        return name

    def conv(self, x, prefix, stride=1, groups=1, bn=None, act=None):
        """`prefix.weight` (+ `prefix.bias`), BatchNorm `bn.*` folded in, then `act`."""
        w = self.w[f"{prefix}.weight"]
        b = self.w.get(f"{prefix}.bias", np.zeros(w.shape[0], np.float32))
        if bn is not None:
            g = self.w[f"{bn}.weight"] / np.sqrt(self.w[f"{bn}.running_var"] + BN_EPS)
            w = w * g[:, None, None, None]
            b = (b - self.w[f"{bn}.running_mean"]) * g + self.w[f"{bn}.bias"]
        k = w.shape[2]
        p = k // 2
        y = self.fresh(prefix)
        self.nodes.append(
            helper.make_node(
                "Conv",
                [x, self.const(y + ".w", w), self.const(y + ".b", b)],
                [y],
                name=y,
                kernel_shape=[k, k],
                strides=[stride, stride],
                pads=[p, p, p, p],
                group=groups,
            )
        )
        n, _, h, wd = self.shape[x]
        self.shape[y] = [n, w.shape[0], (h + 2 * p - k) // stride + 1, (wd + 2 * p - k) // stride + 1]
        return self.act(y, act)

    def act(self, x, kind):
        if kind is None:
            return x
        # Named after its input: onnxruntime names a conv fused with its activation after the
        # activation's output, and the profile should still show the conv's prefix.
        y = f"{x}+{kind}"
        attrs = {"alpha": LEAKY_SLOPE} if kind == "LeakyRelu" else {}
        self.nodes.append(helper.make_node(kind, [x], [y], name=y, **attrs))
        self.shape[y] = self.shape[x]
        return y

    def unit(self, x, p, stride=1, separable=True):
        """A conv unit of docs/models.md: dense 3×3 or depthwise 3×3 → pointwise, BN, ReLU."""
        if not separable:
            return self.conv(x, f"{p}.conv", stride, bn=f"{p}.bn", act="Relu")
        ch = self.shape[x][1]
        d = self.conv(x, f"{p}.dw", stride, groups=ch)
        return self.conv(d, f"{p}.pw", bn=f"{p}.bn", act="Relu")

    def op(self, kind, xs, shape, **attrs):
        y = self.fresh(kind)
        self.nodes.append(helper.make_node(kind, xs, [y], name=y, **attrs))
        self.shape[y] = shape
        return y

    def pool(self, x):
        n, c, h, w = self.shape[x]
        return self.op("MaxPool", [x], [n, c, h // 2, w // 2], kernel_shape=[2, 2], strides=[2, 2])

    def resize_like(self, x, like, mode):
        """Resize to `like`'s size: bilinear (align_corners=False) or nearest (PyTorch's)."""
        n, c = self.shape[x][:2]
        shape = [n, c] + self.shape[like][2:]
        sizes = self.fresh("sizes")
        self.inits.append(numpy_helper.from_array(np.array(shape, np.int64), sizes))
        if mode == "bilinear":
            attrs = {"mode": "linear", "coordinate_transformation_mode": "half_pixel"}
        else:
            attrs = {
                "mode": "nearest",
                "coordinate_transformation_mode": "asymmetric",
                "nearest_mode": "floor",
            }
        return self.op("Resize", [x, "", "", sizes], shape, **attrs)

    def concat(self, xs):
        s = list(self.shape[xs[0]])
        s[1] = sum(self.shape[x][1] for x in xs)
        return self.op("Concat", xs, s, axis=1)

    def add(self, a, b):
        return self.op("Add", [a, b], self.shape[a])

    def finish(self, out, name):
        graph = helper.make_graph(
            self.nodes,
            name,
            self.inputs,
            [helper.make_tensor_value_info(out, TensorProto.FLOAT, self.shape[out])],
            self.inits,
        )
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        model.ir_version = 8
        onnx.checker.check_model(model)
        return model


def encoder(net, prefix, x, widths, convs, strided):
    levels = []
    for level in range(len(widths)):
        stride = 1
        if level > 0:
            if strided:
                stride = 2
            else:
                x = net.pool(x)
        for j in range(convs):
            separable = not (level == 0 and j == 0)
            x = net.unit(x, f"{prefix}.{level}.convs.{j}", stride if j == 0 else 1, separable)
        levels.append(x)
    return levels


def decoder(net, skips, blocks, convs, mode, merge):
    x = skips[-1]
    deepest = len(skips) - 1
    for i in range(blocks):
        t = deepest - 1 - i
        up = net.resize_like(x, skips[t], mode)
        up = net.unit(up, f"dec.{i}.up")
        merged = net.concat([skips[t], up]) if merge == "concat" else net.add(up, skips[t])
        x = merged
        for j in range(convs):
            x = net.unit(x, f"dec.{i}.convs.{j}")
    return x


def build(model, weights, widths, batch, height, width):
    """The ONNX graph of `model` (folded for inference) at a fixed input size."""
    net = Net(weights)
    ins = [net.input(name, [batch, ch, height, width]) for name, ch, _ in INPUTS[model]]
    if model == "toolnet-c":
        scale = net.const("scale", np.array(1.0 / 127.5, np.float32))
        shift = net.const("shift", np.array(-1.0, np.float32))
        h = net.op("Mul", [ins[0], scale], net.shape[ins[0]])
        h = net.op("Add", [h, shift], net.shape[h])
        feats = []
        for i in range(len(widths)):
            h = net.conv(h, f"extractor.{i}.conv", 2, bn=f"extractor.{i}.bn", act="LeakyRelu")
            feats.append(h)
        branches = []
        for i, f in enumerate(feats):
            c = net.conv(f, f"segmentor.{i}.cross", act="Relu")
            r = net.conv(c, f"segmentor.{i}.reduce", act="Relu")
            if branches:
                r = net.resize_like(r, branches[0], "nearest")
            branches.append(r)
        logits = net.conv(net.concat(branches), "segmentor.classifier")
        out = net.op("Softmax", [logits], net.shape[logits], axis=1)
    elif model == "unet-s":
        levels = encoder(net, "enc", ins[0], widths, 2, strided=False)
        y = decoder(net, levels, len(widths) - 1, 2, "bilinear", "concat")
        out = net.conv(y, "head")
    elif model == "lnseg-s":
        levels = encoder(net, "enc", ins[0], widths, 3, strided=True)
        y = decoder(net, levels, len(widths) - 2, 3, "nearest", "add")
        out = net.resize_like(net.conv(y, "head"), ins[0], "bilinear")
    elif model == "wnet-s":
        lt = encoder(net, "enc_t", ins[0], widths, 3, strided=False)
        lr = encoder(net, "enc_rgb", ins[1], widths, 3, strided=False)
        fused = [net.add(a, b) for a, b in zip(lt, lr)]
        y = decoder(net, fused, len(widths) - 2, 2, "bilinear", "concat")
        out = net.resize_like(net.conv(y, "head"), ins[0], "bilinear")
    else:
        raise SystemExit(f"unknown model {model!r}")
    return net.finish(out, model)


def session(model, threads, profile=False):
    opts = ort.SessionOptions()
    opts.enable_profiling = profile
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])


def random_inputs(model, batch, height, width, seed):
    rng = np.random.default_rng(seed)
    return {
        name: rng.uniform(0.0, hi, (batch, ch, height, width)).astype(np.float32)
        for name, ch, hi in INPUTS[model]
    }


def check(model, weights, widths, path, fusionseg):
    """Largest |onnxruntime − engine| on one random input (`fusionseg infer --backend cpu`)."""
    h, w = (48, 64)
    feeds = random_inputs(model, 1, h, w, 5)
    ours = session(build(model, weights, widths, 1, h, w), 2).run(None, feeds)[0]
    with tempfile.TemporaryDirectory() as d:
        files = {}
        for name, arr in feeds.items():
            files[name] = os.path.join(d, f"{name}.npy")
            np.save(files[name], arr)
        out = os.path.join(d, "out.npy")
        primary = "thermal" if model in ("unet-s", "lnseg-s") else "rgb"
        cmd = [fusionseg, "infer", "--model", model, "--weights", path, "--backend", "cpu"]
        cmd += ["--input", files[primary], "--out", out]
        if model != "toolnet-c":
            # The UNet family's graphs end in the logit; ToolNet-C's in its softmax.
            cmd.append("--logits")
        if model == "wnet-s":
            cmd += ["--thermal", files["thermal"]]
        subprocess.run(cmd, check=True, capture_output=True)
        engine = np.load(out)
    if engine.shape != ours.shape:
        raise SystemExit(f"{model}: engine output {engine.shape} but ONNX {ours.shape}")
    return float(np.abs(engine - ours).max()), float(np.abs(engine).max())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", action="append", default=[], help="MODEL=FILE (default: weights init --seed 1)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--batches", default="1,8")
    ap.add_argument("--models", default=",".join(m for m, _, _ in CASES))
    ap.add_argument("--check", action="store_true", help="compare with `fusionseg infer` first")
    ap.add_argument("--fusionseg", default="target/release/fusionseg")
    ap.add_argument("--engine-json", help="`fusionseg bench models --json` output to compare with")
    ap.add_argument(
        "--profile",
        type=int,
        metavar="K",
        help="instead of timing whole models, print each case's K slowest nodes (median over --runs, "
        "onnxruntime's profiler; node names are the weights' prefixes, as `bench models --profile`)",
    )
    ap.add_argument(
        "--alternate",
        type=int,
        metavar="N",
        help="time the engine (`bench models --case`) and onnxruntime in turn, N rounds, and print "
        "the median of the per-round ratios",
    )
    args = ap.parse_args()
    wanted = args.models.split(",")
    tmp = tempfile.TemporaryDirectory()
    paths = {}
    for spec in args.weights:
        m, _, p = spec.partition("=")
        paths[m] = p
    for m in wanted:
        if m not in paths:
            paths[m] = os.path.join(tmp.name, f"{m}.safetensors")
            cmd = [args.fusionseg, "weights", "init", "--model", m, "--seed", "1", "--out", paths[m]]
            subprocess.run(cmd, check=True, capture_output=True)
    engine = {}
    if args.engine_json:
        with open(args.engine_json) as f:
            for row in json.load(f):
                if row.get("group") == "models":
                    engine[row["name"]] = row["median_ms"]
    if args.alternate:
        alternate(args, wanted, paths)
        return
    print(f"onnxruntime {ort.__version__}, {args.threads} threads, median of {args.runs} runs")
    if args.profile is None:
        print("| case | onnxruntime ms | engine ms | engine / onnxruntime |")
        print("|---|---:|---:|---:|")
    for model, height, width in CASES:
        if model not in wanted:
            continue
        weights, meta = read_safetensors(paths[model])
        widths = [int(v) for v in meta["widths"].split(",")] if "widths" in meta else DEFAULT_WIDTHS[model]
        if args.check:
            diff, scale = check(model, weights, widths, paths[model], args.fusionseg)
            print(f"check {model}: max |onnxruntime − engine| = {diff:.2e} (outputs up to {scale:.2f})", file=sys.stderr)
        for batch in [int(b) for b in args.batches.split(",")]:
            label = f"{DISPLAY[model]} {width}×{height} b{batch}"
            graph = build(model, weights, widths, batch, height, width)
            feeds = random_inputs(model, batch, height, width, 100)
            if args.profile is not None:
                print_profile(label, graph, feeds, args)
                continue
            ms = median_ms(session(graph, args.threads), feeds, args.runs)
            e = engine.get(label)
            ratio = f"×{e / ms:.2f}" if e else "–"
            e = f"{e:.1f}" if e else "–"
            print(f"| {label} | {ms:.1f} | {e} | {ratio} |", flush=True)


def median_ms(sess, feeds, runs):
    """Median wall milliseconds of `runs` runs of `sess` after one warm-up run."""
    sess.run(None, feeds)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        sess.run(None, feeds)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def engine_ms(args, label, base_env=None):
    """The engine's median for one `bench models` case, with `args.threads` worker threads
    (in `base_env`, by default this process's environment)."""
    env = dict(os.environ if base_env is None else base_env, RAYON_NUM_THREADS=str(args.threads))
    cmd = [args.fusionseg, "bench", "models", "--backend", "cpu", "--runs", str(args.runs)]
    out = subprocess.run(cmd + ["--case", label, "--json"], env=env, check=True, capture_output=True, text=True)
    rows = [r for r in json.loads(out.stdout) if r.get("group") == "models" and r["name"] == label]
    if len(rows) != 1:
        raise SystemExit(f"`bench models --case '{label}'` gave {len(rows)} rows")
    return rows[0]["median_ms"]


def alternate(args, wanted, paths):
    """`--alternate`: engine and onnxruntime in turn on every case, `args.alternate` rounds."""
    cases = []
    for model, height, width in CASES:
        if model not in wanted:
            continue
        weights, meta = read_safetensors(paths[model])
        widths = [int(v) for v in meta["widths"].split(",")] if "widths" in meta else DEFAULT_WIDTHS[model]
        for batch in [int(b) for b in args.batches.split(",")]:
            label = f"{DISPLAY[model]} {width}×{height} b{batch}"
            graph = build(model, weights, widths, batch, height, width)
            cases.append((label, session(graph, args.threads), random_inputs(model, batch, height, width, 100)))
    rounds = {label: [] for label, _, _ in cases}
    for _ in range(args.alternate):
        for label, sess, feeds in cases:
            rounds[label].append((engine_ms(args, label), median_ms(sess, feeds, args.runs)))
    print(
        f"onnxruntime {ort.__version__}, {args.threads} threads, {args.alternate} alternating rounds, "
        f"medians of {args.runs} runs each"
    )
    print("| case | engine ms per round | onnxruntime ms per round | engine / onnxruntime (median) |")
    print("|---|---|---|---:|")
    for label, _, _ in cases:
        pairs = rounds[label]
        ratio = statistics.median(e / o for e, o in pairs)
        eng = ", ".join(f"{e:.1f}" for e, _ in pairs)
        onx = ", ".join(f"{o:.1f}" for _, o in pairs)
        print(f"| {label} | {eng} | {onx} | ×{ratio:.2f} |", flush=True)


def print_profile(label, graph, feeds, args):
    """The `args.profile` slowest nodes of one case: median kernel time over `args.runs` runs."""
    sess = session(graph, args.threads, profile=True)
    sess.run(None, feeds)
    for _ in range(args.runs):
        sess.run(None, feeds)
    path = sess.end_profiling()
    with open(path) as f:
        events = json.load(f)
    os.remove(path)
    per_node = {}
    for ev in events:
        name = ev.get("name", "")
        if ev.get("cat") == "Node" and name.endswith("_kernel_time"):
            op = ev.get("args", {}).get("op_name", "?")
            per_node.setdefault((name[: -len("_kernel_time")], op), []).append(ev["dur"] / 1e3)
    # The first run of each node is the warm-up.
    rows = [(statistics.median(d[1:] or d), n, op) for (n, op), d in per_node.items()]
    rows.sort(reverse=True)
    total = sum(r[0] for r in rows)
    print(f"{label}: {total:.1f} ms summed over {len(rows)} nodes")
    for ms, name, op in rows[: args.profile]:
        print(f"  {ms:8.3f}  {name:48s} {op}")


if __name__ == "__main__":
    main()
