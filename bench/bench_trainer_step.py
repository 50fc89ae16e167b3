"""The trainer's own step, per model: what `make bench`'s SGD step leaves out.

    python bench/bench_trainer_step.py [--threads 1,2] [--reps 15] [--batch 128] [--window 100]
                                       [--models ffnn_shallow,cnn_shallow]

Training runs forward, the loss, backward, gradient clipping and Adam (`trainer.*`: batch 128, clip
1.0). This times that step with the optimiser training builds (`make_optimizer`: PyTorch's fused Adam)
against PyTorch's default Adam, which updates a parameter as seven separate elementwise ops, and the
optimiser step alone, in one process: the two steps of a row alternate round after round (each timed
step right after an untimed one of the same kind), so a load change hits both alike. Printed: ms per
step, the ratio, and the load average before and after each thread count.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from motorsweep.config import TrainerConfig
from motorsweep.models import MODELS, build_model
from motorsweep.train.loop import make_optimizer, reuse_freed_memory


def median_ms(fn, reps: int) -> float:
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def row(key: str, batch: int, window: int, reps: int, cfg: TrainerConfig) -> str:
    """One model's line: both steps interleaved, then each optimiser's step alone."""
    torch.manual_seed(0)
    model = build_model({"name": key}, window)
    x = torch.randn(batch, 3, window)
    y = torch.zeros_like(model(x))
    opts = {"default": torch.optim.Adam(model.parameters(), lr=cfg.lr), "fused": make_optimizer(model, cfg)}

    def timed(kind: str) -> float:
        for _ in range(2):  # an untimed step of the same kind, then the timed one
            t0 = time.perf_counter()
            opts[kind].zero_grad(set_to_none=True)
            torch.nn.functional.mse_loss(model(x), y).backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opts[kind].step()
        return time.perf_counter() - t0

    times: dict[str, list[float]] = {"default": [], "fused": []}
    for _ in range(reps):
        for kind, seconds in times.items():
            seconds.append(timed(kind))
    default, fused = (1e3 * statistics.median(times[k]) for k in ("default", "fused"))
    alone = {kind: median_ms(opt.step, reps) for kind, opt in opts.items()}  # on the last step's grads
    n = sum(p.numel() for p in model.parameters())
    return (f"{key:24s} {n:9d} | {default:15.2f} {fused:9.2f} {default / fused:5.2f}x | "
            f"{alone['default']:24.2f} {alone['fused']:6.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", default="1,2", help="comma-separated intra-op thread counts")
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--window", type=int, default=100)
    ap.add_argument("--models", default=",".join(MODELS), help="comma-separated, of: " + ", ".join(MODELS))
    args = ap.parse_args()
    reuse_freed_memory()
    torch.set_flush_denormal(True)  # as training does
    cfg = TrainerConfig(optimizer="adam", lr=1e-9)  # a tiny step: the weights stay where they are
    print(f"trainer step (forward, MSE, backward, clip 1.0, Adam), batch {args.batch}, W = {args.window}, "
          f"torch {torch.__version__}, {os.cpu_count()} CPUs, median of {args.reps}")
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        load0 = os.getloadavg()[0]
        print(f"\n{threads} thread(s)")
        print(f"{'model':24s} {'params':>9s} | {'default Adam ms':>15s} {'fused ms':>9s} {'ratio':>6s} | "
              f"{'Adam step alone: default':>24s} {'fused':>6s}")
        for key in args.models.split(","):
            print(row(key, args.batch, args.window, args.reps, cfg), flush=True)
        print(f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
