#!/usr/bin/env python3
"""Two or more engine binaries on one `bench models` case, node by node, in alternating rounds.

On a shared machine whose speed swings by ×1.5 between runs, a whole-model time from one binary
and one from another, minutes apart, compare the machine's load rather than the code. This runs
the binaries in turn, round after round, each once per round with `bench models --backend cpu
--profile 1000 --case CASE --json`, and prints each binary's summed node milliseconds per round
and every node's median over the rounds side by side. Build the "before" binary from its own
commit (a worktree or a checkout), not from a tree with other edits in it.

Not part of CI. Usage, from the repository root:

    cp target/release/fusionseg /tmp/before   # at the old commit
    cargo build --release                     # at the new one
    python3 benches/paired_nodes.py "UNet-S 640×512 b1" --rounds 4 /tmp/before target/release/fusionseg

`--threads` sets `RAYON_NUM_THREADS` (default 1) and the runs are pinned with `taskset` to the
CPUs `--cpus` names (default the last one), so a single-thread round has a core to itself.
"""

import argparse
import json
import os
import statistics
import subprocess


def profile(binary, case, threads, cpus, runs):
    """{node: ms} of one `bench models --profile` run of `case`."""
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    cmd = ["taskset", "-c", cpus, binary, "bench", "models", "--backend", "cpu", "--runs", str(runs)]
    cmd += ["--profile", "1000", "--case", case, "--json"]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    rows = [r for r in json.loads(out) if "nodes" in r]
    if len(rows) != 1:
        raise SystemExit(f"`--case '{case}'` matched {len(rows)} cases; name one")
    return {n["name"]: n["ms"] for n in rows[0]["nodes"]}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("case", help="a `bench models` case, e.g. 'UNet-S 640×512 b1'")
    ap.add_argument("binaries", nargs="+", help="fusionseg binaries to compare")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=5, help="timed runs per binary and round")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cpus", default=str(os.cpu_count() - 1), help="taskset CPU list")
    ap.add_argument("--min-ms", type=float, default=2.0, help="leave out nodes faster than this")
    args = ap.parse_args()
    rounds = {b: [] for b in args.binaries}
    for _ in range(args.rounds):
        for b in args.binaries:
            rounds[b].append(profile(b, args.case, args.threads, args.cpus, args.runs))
    names = args.binaries
    print(f"{args.case}, {args.threads} thread(s), {args.rounds} alternating rounds of {args.runs} runs")
    for b, name in zip(args.binaries, names):
        sums = ", ".join(f"{sum(r.values()):.1f}" for r in rounds[b])
        print(f"summed nodes, {name}: {sums} ms")
    print("| node | " + " | ".join(names) + " |")
    print("|---|" + "---:|" * len(names))
    # Every binary's nodes, in the first one's order, then those only others have (a node
    # fused in one binary has another name there); "–" where a binary has no such node.
    nodes = list(dict.fromkeys(n for b in args.binaries for n in rounds[b][0]))
    for node in nodes:
        meds = [
            statistics.median(r[node] for r in rounds[b]) if node in rounds[b][0] else None
            for b in args.binaries
        ]
        if max(m for m in meds if m is not None) >= args.min_ms:
            cells = ["–" if m is None else f"{m:.2f}" for m in meds]
            print(f"| {node} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
