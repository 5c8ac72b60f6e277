#!/usr/bin/env python3
"""PyTorch peer of `fusionseg bench models`: the same networks and weights, timed in PyTorch.

`fusionseg bench models --describe DIR` writes one JSON per case (label, the engine's graph —
ops, attributes, parameter shapes, wiring —, input shapes and range) and each model's seeded
weights as safetensors. This script rebuilds each graph node by node as a `torch.nn.Module`
(the `GraphModule` of `peer_torch_train.py`), loads the same weights, and times inference on
the CPU with the same thread count:

* **eager**: `model.eval()` under `torch.inference_mode()`, NCHW, BatchNorm as its own op;
* **compiled**: `torch.compile` (inductor, with `freezing`, which folds BatchNorm into the
  convs as the engine's plans do) on channels-last tensors — PyTorch's fastest CPU path.

The script re-runs itself with glibc's malloc tuned to keep its heap (`MALLOC_MMAP_MAX_=0`,
`MALLOC_TRIM_THRESHOLD_` huge), as PyTorch CPU deployments do: without it, every large tensor is
a fresh `mmap` and eager PyTorch spends much of a 640×512 forward pass in page faults
(`--plain-malloc` measures that).

Cases whose graph has an op the module does not rebuild (CMX's attention) are skipped with a
note. `--check` first runs each model once at 64×48 through PyTorch and `fusionseg infer
--backend cpu` on the same random input and prints the largest difference (the rebuild must
agree with the engine, or the timings compare different graphs). `--engine-json` (the output of
`bench models --json`) adds the engine's medians and the ratio engine / best PyTorch.
`--alternate N` instead runs the engine's `bench models --case` (with `RAYON_NUM_THREADS` set to
`--threads`), PyTorch eager and PyTorch compiled in turn, N rounds over every case, and prints
each round's three medians and the median of the per-round ratios engine / best PyTorch: on a
shared machine whose speed swings between runs, that ratio is the one to quote.

Not part of CI (PyTorch is a measuring peer only). From the repository root:

    cargo build --release
    target/release/fusionseg bench models --describe /tmp/cases
    target/release/fusionseg bench models --backend cpu --runs 5 --json > /tmp/engine.json
    /work/venv/bin/python benches/peer_torch_infer.py /tmp/cases --check --engine-json /tmp/engine.json
"""

import argparse
import glob
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from peer_onnxruntime import engine_ms, read_safetensors  # noqa: E402
from peer_torch_train import GraphModule  # noqa: E402


def load_case(case_dir, case):
    """The case's module in eval mode with the described weights loaded (strictly)."""
    model = GraphModule(case["graph"])
    weights, _ = read_safetensors(os.path.join(case_dir, case["weights"]))
    state, own = {}, model.state_dict()
    for name, value in weights.items():
        node, _, param = name.rpartition(".")
        key = f"layers.{node.replace('.', '__')}.{param}"
        if key not in own:
            raise ValueError(f"parameter {name} has no module here (its op is not rebuilt)")
        target = own[key]
        state[key] = torch.from_numpy(value.copy()).reshape(target.shape)
    state.update({k: v for k, v in own.items() if k.endswith("num_batches_tracked")})
    model.load_state_dict(state, strict=True)
    return model.eval()


def inputs_of(case, shapes, seed):
    g = torch.Generator().manual_seed(seed)
    return [torch.rand(*s, generator=g) * case["input_max"] for s in shapes]


def median_ms(fn, runs, warmup):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def check(case_dir, case, fusionseg):
    """Largest |PyTorch − engine| at 64×48 (`fusionseg infer --backend cpu`), and the scale."""
    model = load_case(case_dir, case)
    names = [case["graph"]["nodes"][i]["name"] for i in case["graph"]["inputs"]]
    shapes = [[1, s[1], 48, 64] for s in case["input_shapes"]]
    xs = inputs_of(case, shapes, 5)
    with torch.inference_mode():
        ours = model(*xs)[0].numpy()
    kind = case["weights"].removesuffix(".safetensors")
    with tempfile.TemporaryDirectory() as d:
        files = {}
        for name, x in zip(names, xs):
            files[name] = os.path.join(d, f"{name}.npy")
            np.save(files[name], x.numpy())
        out = os.path.join(d, "out.npy")
        primary = "rgb" if "rgb" in files else names[0]
        cmd = [fusionseg, "infer", "--model", kind, "--weights",
               os.path.join(case_dir, case["weights"]), "--backend", "cpu",
               "--input", files[primary], "--out", out]
        if "thermal" in files and primary != "thermal":
            cmd += ["--thermal", files["thermal"]]
        if case["graph"]["nodes"][case["graph"]["outputs"][0]]["op"] != "softmax":
            cmd.append("--logits")
        subprocess.run(cmd, check=True, capture_output=True)
        engine = np.load(out)
    if engine.shape != ours.shape:
        raise SystemExit(f"{case['name']}: engine output {engine.shape} but PyTorch {ours.shape}")
    return float(np.abs(engine - ours).max()), float(np.abs(engine).max())


def prepare_case(case_dir, case, warmup):
    """The case's eager and compiled runs as callables, and whether inductor froze the graph.

    The compiled module is built (and warmed up) here, so its compile time stays out of every
    timing; `compiled` is None when torch.compile failed both with and without freezing.
    """
    model = load_case(case_dir, case)
    xs = inputs_of(case, case["input_shapes"], 100)

    def eager():
        with torch.inference_mode():
            model(*xs)

    cl_model = load_case(case_dir, case).to(memory_format=torch.channels_last)
    cl = [x.contiguous(memory_format=torch.channels_last) for x in xs]
    # Freezing folds BatchNorm into the convs; inductor's folding fails on some graphs (a
    # transposed conv followed by BatchNorm), which then compile without it. Static shapes:
    # every case's module shares one `forward`, and a second case's shapes would otherwise
    # recompile the earlier cases' graphs with dynamic sizes.
    for freezing in (True, False):
        torch._inductor.config.freezing = freezing
        module = torch.compile(cl_model, dynamic=False)

        def compiled(module=module):
            with torch.inference_mode():
                module(*cl)

        try:
            for _ in range(max(warmup, 2)):
                compiled()
            return eager, compiled, freezing
        except torch._dynamo.exc.BackendCompilerFailed as e:
            print(f"{case['name']}: torch.compile with freezing={freezing} failed: "
                  f"{str(e).splitlines()[1] if len(str(e).splitlines()) > 1 else e}",
                  file=sys.stderr)
            torch._dynamo.reset()
    return eager, None, False


def time_case(case_dir, case, runs, warmup):
    """Median eager and compiled milliseconds (NaN where compiling failed), and freezing."""
    eager, compiled, frozen = prepare_case(case_dir, case, warmup)
    comp = median_ms(compiled, runs, 0) if compiled else float("nan")
    return median_ms(eager, runs, warmup), comp, frozen


def alternate(args, cases):
    """`--alternate`: the engine's `bench models` case, PyTorch eager and PyTorch compiled in
    turn, `args.alternate` rounds over every case, so all three see the same machine load."""
    prepared = []
    for case in cases:
        try:
            prepared.append((case["name"], *prepare_case(args.cases, case, args.warmup)))
        except ValueError as e:
            print(f"{case['name']}: skipped: {e}", file=sys.stderr)
    rounds = {name: [] for name, *_ in prepared}
    # The engine runs with the malloc its users have, not the one tuned here for PyTorch.
    plain = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    for _ in range(args.alternate):
        for name, eager, compiled, _ in prepared:
            e = engine_ms(args, name, plain)
            ea = median_ms(eager, args.runs, args.warmup)
            co = median_ms(compiled, args.runs, 0) if compiled else float("nan")
            rounds[name].append((e, ea, co))
    print("| case | engine ms per round | PyTorch eager ms per round | PyTorch compiled ms per round "
          "| engine / best PyTorch (median) |")
    print("|---|---|---|---|---:|")
    for name, *_ in prepared:
        got = rounds[name]
        ratio = statistics.median(e / min(ea, co) if co == co else e / ea for e, ea, co in got)
        cols = [", ".join(f"{r[i]:.1f}" for r in got) for i in range(3)]
        print(f"| {name} | {cols[0]} | {cols[1]} | {cols[2]} | ×{ratio:.2f} |", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cases", help="folder written by `fusionseg bench models --describe`")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--only", help="comma-separated substrings of case labels to run")
    ap.add_argument("--check", action="store_true", help="compare with `fusionseg infer` first")
    ap.add_argument("--fusionseg", default="target/release/fusionseg")
    ap.add_argument("--engine-json", help="`fusionseg bench models --json` output to compare with")
    ap.add_argument("--plain-malloc", action="store_true", help="keep glibc's default malloc")
    ap.add_argument("--alternate", type=int, metavar="N",
                    help="N rounds of engine, eager and compiled in turn (see the module doc)")
    args = ap.parse_args()
    if not args.plain_malloc and "MALLOC_MMAP_MAX_" not in os.environ:
        env = dict(os.environ, MALLOC_MMAP_MAX_="0", MALLOC_TRIM_THRESHOLD_=str(1 << 40))
        os.execve(sys.executable, [sys.executable, *sys.argv], env)
    torch.set_num_threads(args.threads)
    engine = {}
    if args.engine_json:
        with open(args.engine_json) as f:
            engine = {r["name"]: r["median_ms"] for r in json.load(f)
                      if r.get("group") == "models" and r["backend"].startswith("cpu")}
    paths = sorted(glob.glob(os.path.join(args.cases, "*.json")),
                   key=lambda p: int(os.path.basename(p).split(".")[0]))
    malloc = "glibc default malloc" if args.plain_malloc else "malloc keeping its heap"
    print(f"PyTorch {torch.__version__}, {args.threads} threads, {malloc}, "
          f"median of {args.runs} runs")
    cases = []
    for path in paths:
        with open(path) as f:
            case = json.load(f)
        if not args.only or any(s in case["name"] for s in args.only.split(",")):
            cases.append(case)
    if args.alternate:
        alternate(args, cases)
        return
    print("| case | PyTorch eager ms | PyTorch compiled ms | engine ms | engine / best PyTorch |")
    print("|---|---:|---:|---:|---:|")
    checked = set()
    for case in cases:
        try:
            if args.check and case["weights"] not in checked:
                checked.add(case["weights"])
                diff, scale = check(args.cases, case, args.fusionseg)
                print(f"check {case['name']}: max |PyTorch − engine| = {diff:.2e} "
                      f"(outputs up to {scale:.2f})", file=sys.stderr)
            eager, comp, frozen = time_case(args.cases, case, args.runs, args.warmup)
        except ValueError as e:
            print(f"| {case['name']} | skipped: {e} | | | |", flush=True)
            continue
        e = engine.get(case["name"])
        best = min(eager, comp) if comp == comp else eager
        ratio = f"×{e / best:.2f}" if e else "–"
        e = f"{e:.1f}" if e else "–"
        comp = f"{comp:.1f}" + ("" if frozen else " (no freezing)") if comp == comp else "failed"
        print(f"| {case['name']} | {eager:.1f} | {comp} | {e} | {ratio} |", flush=True)


if __name__ == "__main__":
    main()
