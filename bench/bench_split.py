"""Where a training step's time goes: the matrix products against everything else, per model.

    python bench/bench_split.py [--models encdec_skip,encdec_diag_birnn_skip] [--threads 1,2]
                                [--reps 3] [--target PERCENT]

The step is bench_models.py's (forward, backward, SGD step; batch 256, W = 100), timed the same way
(interleaved with a 2048^3 SGEMM in one process). Then as many rounds run under torch.profiler (the
round with the median total kept per model), where each op's self time is a matrix product (a matmul
or a convolution: the work that FlopCounterMode counts and "% of SGEMM" measures) or the rest
(elementwise ops and their backwards, copies, concatenations, reductions, the numba kernels, the
optimiser). Printed per model:

  step        the step's ms and % of SGEMM, timed without the profiler
  profiled    the profiled step's ms (all ops' self time; the profiler adds a little per op)
  products    their ms (profiled self time) and their own FLOP rate as % of SGEMM
  rest        the profiled step's ms minus the products', and its largest ops
  rest max    the most the rest may take for the step to reach its target % of SGEMM (60 for the FFNNs
              and CNNs, 75 for the encoder-decoders, or --target) with the products as fast as they run
              now; negative: the products alone are below the target

The copy rate of a 64 MB float32 tensor (bytes read + written per second) is printed beside SGEMM: the
rest's big ops move whole activation maps, and that rate is what bounds them.
"""

from __future__ import annotations

import argparse
import os
from collections import defaultdict

import torch
from bench_models import SGEMM_N, flops_of, interleaved, sgemm_spread, training_step
from torch.profiler import ProfilerActivity, profile

from motorsweep.models import MODELS, build_model
from motorsweep.train.loop import reuse_freed_memory

COPY_FLOATS = 16 * 2**20  # 64 MB
MATMULS = {"mm", "addmm", "bmm", "baddbmm", "addbmm"}
TARGETS = {"ffnn": 60.0, "cnn": 60.0, "encdec": 75.0}  # % of SGEMM, by the key's family


def is_product(key: str) -> bool:
    """A matmul or convolution op (its self time is the product's own work)."""
    ns, _, name = key.partition("::")
    return ns == "aten" and (name in MATMULS or "conv" in name)


def profiled(steps: dict, reps: int) -> dict[str, dict[str, float]]:
    """Per model, self seconds of each op key in one profiled step: `reps` round-robin rounds (each
    profiled step right after an untimed one, as `interleaved` times them), the round with the median
    total kept."""
    rounds: dict[str, list[dict[str, float]]] = defaultdict(list)
    for _ in range(reps):
        for key, step in steps.items():
            step()
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                step()
            rounds[key].append({e.key: e.self_cpu_time_total / 1e6 for e in prof.key_averages()})
    return {key: sorted(r, key=lambda ops: sum(ops.values()))[len(r) // 2] for key, r in rounds.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default=",".join(k for k in MODELS if k.startswith("encdec")),
                    help=f"comma-separated, of: {', '.join(MODELS)}")
    ap.add_argument("--threads", default="1,2", help="comma-separated intra-op thread counts")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--window", type=int, default=100)
    ap.add_argument("--target", type=float, help="%% of SGEMM the rest's budget is for (default: per family)")
    args = ap.parse_args()
    keys = args.models.split(",")
    if unknown := [k for k in keys if k not in MODELS]:
        ap.error(f"unknown model(s) {', '.join(unknown)}; choose from {', '.join(MODELS)}")
    device = torch.device("cpu")
    torch.set_flush_denormal(True)  # as training does
    reuse_freed_memory()
    torch.manual_seed(0)
    x = torch.randn(args.batch, 3, args.window)
    steps = {key: training_step(build_model({"name": key}, args.window), x) for key in keys}
    a, b = torch.randn(SGEMM_N, SGEMM_N), torch.randn(SGEMM_N, SGEMM_N)
    src, dst = torch.randn(COPY_FLOATS), torch.empty(COPY_FLOATS)
    steps["SGEMM"] = lambda: torch.mm(a, b)
    steps["copy"] = lambda: dst.copy_(src)
    flops = {name: flops_of(fn) for name, fn in steps.items() if name != "copy"}

    print(f"training step, batch {args.batch}, W = {args.window}, torch {torch.__version__}, "
          f"{os.cpu_count()} CPUs, median of {args.reps}; rest max: for the target % of SGEMM")
    for n in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(n)
        before = os.getloadavg()[0]
        samples: dict[str, list[float]] = {}
        t = interleaved(steps, args.reps, device, samples)
        ops = profiled({key: steps[key] for key in keys}, args.reps)
        sgemm = flops["SGEMM"] / t["SGEMM"]
        print(f"\n{n} thread(s), load average {before:.1f} -> {os.getloadavg()[0]:.1f}: SGEMM "
              f"{sgemm / 1e9:.1f} GFLOP/s, copy {2 * 4 * COPY_FLOATS / t['copy'] / 1e9:.1f} GB/s; "
              f"{sgemm_spread(samples['SGEMM'])}")
        head = (f"{'model':<24} {'GFLOP':>7} {'step ms':>8} {'%SGEMM':>7} | {'profiled':>8} "
                f"{'products':>8} {'%SGEMM':>7} | "
                f"{'rest ms':>7} {'share':>6} {'target':>6} {'rest max':>8} | largest of the rest (ms)")
        print(head)
        print("-" * len(head))
        for key in keys:
            wall, fl = t[key], flops[key]
            prod = sum(s for k, s in ops[key].items() if is_product(k))
            whole = sum(ops[key].values())
            rest = whole - prod
            target = args.target or TARGETS.get(key.split("_")[0], 75.0)
            allowed = fl / (target / 100 * sgemm) - prod
            others: dict[str, float] = defaultdict(float)
            for k, s in ops[key].items():
                if not is_product(k):
                    others[k.removeprefix("aten::")] += s
            top = sorted(others.items(), key=lambda kv: -kv[1])[:4]
            print(f"{key:<24} {fl / 1e9:7.2f} {wall * 1e3:8.1f} {100 * fl / wall / sgemm:6.0f}% | "
                  f"{whole * 1e3:8.1f} {prod * 1e3:8.1f} {100 * fl / prod / sgemm:6.0f}% | {rest * 1e3:7.1f} "
                  f"{100 * rest / whole:5.0f}% {target:5.0f}% {allowed * 1e3:8.1f} | "
                  + ", ".join(f"{k} {s * 1e3:.1f}" for k, s in top))


if __name__ == "__main__":
    main()
