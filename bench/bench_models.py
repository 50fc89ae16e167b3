"""Training-step speed of the 14 models against the same process's SGEMM rate: one table.

    python bench/bench_models.py [--threads 1,2] [--reps 3] [--batch 256] [--window 100] [--quick]
                                 [--device cpu|cuda] [--bf16] [--models cnn_shallow,cnn_deep]

A training step is forward, backward and an SGD step, with an MSE loss, batch 256, W = 100 (the issue's
protocol). GFLOP per step come from torch.utils.flop_counter.FlopCounterMode (matmuls and convolutions;
elementwise work is not counted). SGEMM is a 2048^3 float32 matmul timed in the same round-robin as the
models, so "% of SGEMM" = (the model's GFLOP/s) / (SGEMM's GFLOP/s) in the same process and minute.

Besides the 14 models the table has reference rows that the targets are ratios to: PyTorch's fused
nn.RNN / nn.LSTM of the benchmark's size alone (forward+backward), and DiagBiRNN-Skip with the
step-by-step diagonal recurrence. Below the table: DiagBiRNN-Skip's step over (its FLOPs / Skip's FLOP/s)
(target <= 1.1), and each RNN/LSTM model over its fused kernel alone, beside the floor of that ratio
(the kernel's time plus the per-step head's FLOPs at SGEMM's rate: no implementation of the paper's
model that runs PyTorch's kernel can go below it; the RNNs and LSTMs on an AVX2 CPU run their own
recurrence, faster than nn.RNN's and nn.LSTM's, and can). The LSTM rows count their head's FLOPs only, as
the counter sees none in nn.LSTM's fused kernel.

On a machine whose cores other processes share, every number moves by up to 2x from minute to minute:
repetitions of all rows are interleaved so a load change hits them alike (each timed step right after an
untimed one of the same row, as steps follow each other in training), the load average is printed
before and after each thread count, and the ratios are what to compare. --quick: batch 64, three
repetitions, one thread (1 thread is the least disturbed by other processes), no step-by-step row.
--bf16: every model once more under bf16 autocast (`<model> bf16` rows, in the same round-robin; on CPU
what `trainer.cpu_amp` runs), and below the table each model's float32 step over its bf16 one.
--models: only those rows (and the reference rows and ratios that need them), for re-measuring a family.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from motorsweep.models import MODELS, build_model, lstm, step_head
from motorsweep.train.loop import reuse_freed_memory

SGEMM_N = 2048


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def training_step(model: nn.Module, x: torch.Tensor, bf16: bool = False) -> Callable[[], None]:
    """A zero-argument callable: one forward + backward + SGD step of `model` on `x` (MSE to zero),
    under bf16 autocast if asked."""
    opt = torch.optim.SGD(model.parameters(), lr=1e-6)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=bf16):
            out = model(x)
        out.float().square().mean().backward()
        opt.step()

    return step


def fused_alone(cell: str, layers: int, x: torch.Tensor) -> Callable[[], None]:
    """Forward + backward of PyTorch's fused nn.RNN (ReLU) / nn.LSTM, 3 -> 32, alone (the RNN target)."""
    rnn = (
        nn.RNN(3, 32, layers, nonlinearity="relu", batch_first=True)
        if cell == "rnn"
        else nn.LSTM(3, 32, layers, batch_first=True)
    ).to(x.device)
    xt = x.transpose(1, 2)

    def step() -> None:
        rnn.zero_grad(set_to_none=True)
        rnn(xt)[0].square().mean().backward()

    return step


def flops_of(step: Callable[[], None]) -> float:
    # the RNN/LSTM heads' plain modules, whose backward products the counter sees (the fused one is numba);
    # nn.LSTM's own module, whose fused kernel the counter does not see, as for the kernel-alone row
    with FlopCounterMode(display=False) as counter, step_head.unfused(), lstm.plain():
        step()
    return float(counter.get_total_flops())


def interleaved(
    steps: dict[str, Callable[[], None]], reps: int, device: torch.device, samples: dict | None = None
) -> dict[str, float]:
    """Median seconds per call of each callable over `reps` round-robin rounds (every round's seconds
    go into `samples` too, if given).

    In each round a row runs once untimed, then once timed: in training a step follows a step of the
    same model, whose weights and buffers are still in the caches, where right after another row's step
    they are not (that cost the small models up to a quarter of their speed)."""
    for fn in steps.values():
        fn()
    sync(device)
    times: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(reps):
        for name, fn in steps.items():
            fn()
            sync(device)
            t0 = time.perf_counter()
            fn()
            sync(device)
            times[name].append(time.perf_counter() - t0)
    if samples is not None:
        samples.update(times)
    return {name: statistics.median(t) for name, t in times.items()}


def sgemm_spread(seconds: list[float]) -> str:
    """How far SGEMM's rate moved over the rounds: the machine's steadiness, which bounds how far apart
    two rows (or two runs) may be by chance alone."""
    spread = max(seconds) / min(seconds) - 1
    line = f"SGEMM's time over the {len(seconds)} rounds moved by {100 * spread:.0f} %"
    if spread > 0.1:
        line += " (other work shared the machine: rows may be off by as much; rerun when it is quiet)"
    return line


def rows(batch: int, window: int, device: torch.device, step_by_step: bool, bf16: bool = False,
         models: list[str] = MODELS) -> dict:
    torch.manual_seed(0)
    x = torch.randn(batch, 3, window, device=device)
    steps = {key: training_step(build_model({"name": key}, window).to(device), x) for key in models}
    if bf16:
        for key in models:
            steps[f"{key} bf16"] = training_step(build_model({"name": key}, window).to(device), x, True)
    if step_by_step and "encdec_diag_birnn_skip" in models:
        ref = build_model({"name": "encdec_diag_birnn_skip", "diag_impl": "reference"}, window).to(device)
        steps["diag (step-by-step ref)"] = training_step(ref, x)
    for cell in ("rnn", "lstm"):
        for layers, depth in ((1, "shallow"), (2, "deep")):
            if f"{cell}_{depth}" in models:
                steps[f"nn.{cell.upper()} {depth} alone"] = fused_alone(cell, layers, x)
    a = torch.randn(SGEMM_N, SGEMM_N, device=device)
    b = torch.randn(SGEMM_N, SGEMM_N, device=device)
    steps["SGEMM 2048^3"] = lambda: torch.mm(a, b)
    return steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", default="1,2", help="comma-separated intra-op thread counts")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--window", type=int, default=100)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--quick", action="store_true", help="batch 64, 3 reps, 1 thread: a short run")
    ap.add_argument("--bf16", action="store_true", help="also every model under bf16 autocast")
    ap.add_argument("--models", default=",".join(MODELS), help="comma-separated model keys (default: all 14)")
    args = ap.parse_args()
    models = args.models.split(",")
    unknown = sorted(set(models) - set(MODELS))
    if unknown:
        ap.error(f"unknown model key(s) {', '.join(unknown)}; known: {', '.join(MODELS)}")
    if args.quick:
        args.batch, args.reps, args.threads = 64, 3, "1"
    device = torch.device(args.device)
    # as training does (train/job.py, train/loop.py): denormals flushed, freed buffers kept in the heap
    torch.set_flush_denormal(True)
    reuse_freed_memory()
    steps = rows(args.batch, args.window, device, step_by_step=not args.quick, bf16=args.bf16, models=models)
    flops = {name: flops_of(fn) for name, fn in steps.items()}
    threads = [int(t) for t in args.threads.split(",")]
    results = {}
    for n in threads:
        torch.set_num_threads(n)
        load_before = os.getloadavg()[0]
        samples: dict[str, list[float]] = {}
        medians = interleaved(steps, args.reps, device, samples)
        results[n] = (medians, load_before, os.getloadavg()[0], samples["SGEMM 2048^3"])

    print(
        f"training step (forward + backward + SGD), batch {args.batch}, W = {args.window}, "
        f"device {device}, torch {torch.__version__}, {os.cpu_count()} CPUs, median of {args.reps}"
    )
    head = f"{'model':<26} {'GFLOP':>7}"
    for n in threads:
        head += f" | {n}T ms {'GFLOP/s':>8} {'%SGEMM':>7} {'win/s':>8}"
    print(head)
    print("-" * len(head))
    for name, fl in flops.items():
        line = f"{name:<26} {fl / 1e9:7.2f}"
        for n in threads:
            t, _, _, _ = results[n]
            sgemm = flops["SGEMM 2048^3"] / t["SGEMM 2048^3"]
            rate = fl / t[name]
            wins = f"{args.batch / t[name]:8.0f}" if not name.startswith("SGEMM") else f"{'':>8}"
            line += f" | {t[name] * 1e3:8.1f} {rate / 1e9:8.1f} {100 * rate / sgemm:6.0f}% {wins}"
        print(line)
    for n in threads:
        t, before, after, sgemm_seconds = results[n]
        sgemm = flops["SGEMM 2048^3"] / t["SGEMM 2048^3"]
        parts = []
        if {"encdec_skip", "encdec_diag_birnn_skip"} <= set(models):
            skip_rate = flops["encdec_skip"] / t["encdec_skip"]
            diag = t["encdec_diag_birnn_skip"] / (flops["encdec_diag_birnn_skip"] / skip_rate)
            parts.append(f"DiagBiRNN-Skip step / (its FLOPs at Skip's FLOP/s) = {diag:.2f} (target <= 1.1)")
        ratios = []
        for cell in ("rnn", "lstm"):
            for depth in ("shallow", "deep"):
                model, fused = f"{cell}_{depth}", f"nn.{cell.upper()} {depth} alone"
                if model not in models:
                    continue
                # the least the step can take: the fused kernel as measured plus the head's FLOPs (the
                # model's beyond the kernel's) at SGEMM's rate
                floor = (t[fused] + (flops[model] - flops[fused]) / sgemm) / t[fused]
                ratios.append(f"{model} {t[model] / t[fused]:.2f}x (floor {floor:.2f}x)")
        if ratios:
            parts.append(f"model step / fused kernel alone: {', '.join(ratios)} (target <= 1.2; floor: the "
                         "kernel plus the per-step head's FLOPs at SGEMM's rate; a model whose own "
                         "recurrence beats the kernel can go below it)")
        parts.append(sgemm_spread(sgemm_seconds))
        print(f"{n} thread(s), load average {before:.1f} -> {after:.1f}: {'; '.join(parts)}")
        if args.bf16:
            ratio = ", ".join(f"{key} {t[key] / t[f'{key} bf16']:.2f}x" for key in models)
            print(f"{n} thread(s): float32 step / bf16 autocast step: {ratio}")


if __name__ == "__main__":
    main()
