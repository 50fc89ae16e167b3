"""Model speed on CPU: the fast diagonal BiRNN against PyTorch's nn.RNN and a step-by-step version.

    python bench/bench_models.py [--batch 256] [--window 100] [--threads 2] [--reps 5] [--device cpu]

Prints the forward+backward time (median over --reps after one warm-up) of

  * encdec_diag_birnn_skip with the fast recurrence (the model as trained),
  * encdec_birnn_skip (its skips are PyTorch's fused nn.RNN),
  * encdec_diag_birnn_skip with diag_impl=reference (the plain step-by-step diagonal RNN),

then the four diagonal skip RNNs alone (fast vs step by step), and the forward+backward throughput of all
14 models. Repetitions of the three networks are interleaved, so a load change on a shared machine hits
them alike; the load average is printed with the numbers. On a machine whose cores other processes share,
every number moves by several times from run to run (2-thread OpenMP regions wait for a descheduled
thread): compare the ratios, and only between runs at a similar load.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from motorsweep.models import MODELS, DiagBiRNN, build_model


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def train_step(model: torch.nn.Module, x: torch.Tensor) -> None:
    """One forward + backward pass with an MSE-like loss (no optimiser step)."""
    model.zero_grad(set_to_none=True)
    model(x).square().mean().backward()


def interleaved_medians(steps: dict, reps: int, device: torch.device) -> dict[str, float]:
    """Median seconds per call of each zero-argument callable; one warm-up each, repetitions round-robin."""
    for fn in steps.values():
        fn()
    times: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(reps):
        for name, fn in steps.items():
            sync(device)
            t0 = time.perf_counter()
            fn()
            sync(device)
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--window", type=int, default=100)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--throughput-reps", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--skip-throughput", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    # as the trainer does (train/job.py): gradients through the diagonal recurrence decay like u**k and
    # reach float32's denormal range, where x86 arithmetic is ~100x slower
    torch.set_flush_denormal(True)
    torch.manual_seed(0)
    device = torch.device(args.device)
    x = torch.randn(args.batch, 3, args.window, device=device)
    print(
        f"device={device} threads={torch.get_num_threads()} batch={args.batch} W={args.window} "
        f"torch={torch.__version__} loadavg={os.getloadavg()[0]:.1f}"
    )

    # 1. the three networks
    nets = {
        "encdec_diag_birnn_skip (fast diagonal)": {"name": "encdec_diag_birnn_skip"},
        "encdec_birnn_skip (nn.RNN)": {"name": "encdec_birnn_skip"},
        "encdec_diag_birnn_skip (step-by-step diagonal)": {
            "name": "encdec_diag_birnn_skip",
            "diag_impl": "reference",
        },
    }
    models = {name: build_model(cfg, args.window).to(device) for name, cfg in nets.items()}
    t = interleaved_medians({n: (lambda m=m: train_step(m, x)) for n, m in models.items()}, args.reps, device)
    print(f"\nforward+backward, median of {args.reps} (loadavg {os.getloadavg()[0]:.1f} after):")
    for name, sec in t.items():
        print(f"  {name:<48} {sec * 1e3:9.1f} ms")
    fast, birnn, slow = t.values()
    print(f"  speedup fast vs step-by-step diagonal: {slow / fast:5.2f}x   (target >= 2)")
    print(f"  speedup fast diagonal vs BiRNN-Skip:   {birnn / fast:5.2f}x   (target >= 1)")

    # 2. the diagonal skip recurrences alone (encoder feature maps of W=100)
    fast_model = models["encdec_diag_birnn_skip (fast diagonal)"]
    with torch.no_grad():
        feats, h = [], x
        for conv in fast_model.encoder:
            h = conv(h)
            feats.append(h.detach().requires_grad_())
    rnns = {impl: [DiagBiRNN(f.shape[1], impl=impl).to(device) for f in feats] for impl in DiagBiRNN.IMPLS}

    def skips(impl: str) -> None:
        sum(m(f).square().mean() for m, f in zip(rnns[impl], feats, strict=True)).backward()

    t = interleaved_medians({impl: (lambda i=impl: skips(i)) for impl in rnns}, args.reps, device)
    shapes = ", ".join(f"{f.shape[1]}x{f.shape[2]}" for f in feats)
    print(f"\nthe four diagonal BiRNNs alone ({shapes}), forward+backward:")
    for impl, sec in t.items():
        print(f"  {impl:<48} {sec * 1e3:9.1f} ms")
    print(f"  speedup: {t['reference'] / t['fast']:5.2f}x")

    # 3. throughput of every model, for planning sweeps
    if args.skip_throughput:
        return
    print(
        f"\nforward+backward throughput, batch {args.batch}, W={args.window} "
        f"(median of {args.throughput_reps}):"
    )
    for key in MODELS:
        model = build_model({"name": key}, args.window).to(device)
        sec = interleaved_medians({key: lambda m=model: train_step(m, x)}, args.throughput_reps, device)[key]
        print(f"  {key:<24} {args.batch / sec:10.0f} windows/s  ({sec * 1e3:8.1f} ms/batch)")


if __name__ == "__main__":
    main()
