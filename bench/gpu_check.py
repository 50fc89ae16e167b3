"""CUDA against the CPU reference for all 14 models, then their training throughput at batch 512.

    python bench/gpu_check.py [--batch 512] [--steps 10]      (bench/gpu_check.sh wraps it, <= 5 min)

1. Correctness: each model is built once (seeded), copied to CUDA, and fed the same 8 windows on both
   devices with TF32 off; the output and the gradient must agree with the CPU's within float32 tolerance
   (see `compare`). The CPU side of DiagBiRNN-Skip is the numba kernel, the
   CUDA side the Triton kernels: this also checks the two against each other.
2. Speed: windows/s of a training step (forward, backward, SGD step; MSE) at --batch, W = 100, in float32
   (TF32 allowed, as training runs) and under bf16 autocast.
3. The diagonal recurrence alone: the Triton kernels against the per-step torch ops (agreement, ms).
Exits non-zero if any model disagrees, after printing every row.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import torch

from motorsweep.models import MODELS, build_model

WINDOW = 100


def max_rel_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| / max(1, max |b|): float32 agreement relative to the tensor's scale."""
    return ((a.double() - b.double()).abs().max() / max(1.0, b.abs().max().item())).item()


def compare(key: str, device: str) -> tuple[float, float]:
    """(output, gradient) differences between CPU and `device` for one model.

    Output: max |difference| / max(1, max |CPU|). Gradient: ||difference|| / ||CPU|| over all parameters
    at once (a float32 ReLU input within an ulp of 0 may flip between devices and move single entries).
    """
    torch.manual_seed(0)
    cpu = build_model({"name": key}, WINDOW)
    gpu = build_model({"name": key}, WINDOW)
    gpu.load_state_dict(cpu.state_dict())
    gpu.to(device)
    # training mode (cuDNN's RNN backward needs it) without dropout: the devices draw different masks
    for m in (*cpu.modules(), *gpu.modules()):
        if isinstance(m, torch.nn.Dropout):
            m.p = 0.0
    x = torch.randn(8, 3, WINDOW)
    outs = []
    for model, xx in ((cpu, x), (gpu, x.to(device))):
        out = model(xx)
        out.square().mean().backward()
        outs.append(out.detach().cpu())
    g_cpu = torch.cat([p.grad.flatten() for p in cpu.parameters()]).double()
    g_dev = torch.cat([p.grad.flatten().cpu() for p in gpu.parameters()]).double()
    return max_rel_diff(outs[1], outs[0]), ((g_dev - g_cpu).norm() / g_cpu.norm()).item()


def throughput(key: str, batch: int, steps: int, bf16: bool, device: str) -> float:
    torch.manual_seed(0)
    model = build_model({"name": key}, WINDOW).to(device)
    opt = torch.optim.SGD(model.parameters(), lr=1e-6)
    x = torch.randn(batch, 3, WINDOW, device=device)
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device, dtype=torch.bfloat16, enabled=bf16):
            loss = model(x).float().square().mean()
        loss.backward()
        opt.step()

    for _ in range(2):
        step()
    sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    sync()
    return batch * steps / (time.perf_counter() - t0)


def recurrence_alone(batch: int, tolerance: float, device: str) -> list[str]:
    """The diagonal recurrence by itself on CUDA: the Triton kernels against the per-step torch ops
    (agreement, and forward + backward ms) at the encoder-decoder's four skip levels. (On CPU with
    TRITON_INTERPRET=1, a dry run through Triton's interpreter.)"""
    from motorsweep.models.diag_rnn import _triton_kernels, diag_birnn_torch

    kernels = _triton_kernels()
    if kernels is None:
        print("\n3. diagonal recurrence: triton is not installed, CUDA runs the per-step torch ops")
        return ["triton missing"]
    print(f"\n3. diagonal recurrence alone, batch {batch}: Triton kernels vs per-step torch ops")
    print(f"  {'(C, L)':<12} {'difference':>10} {'triton ms':>10} {'torch ms':>10}")
    failed = []
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    for c, length in ((32, 100), (64, 50), (128, 25), (256, 13)):
        torch.manual_seed(0)
        x = torch.randn(batch, c, length, device=device, requires_grad=True)
        w, u, b = (torch.randn(2, c, device=device).mul_(0.5).requires_grad_() for _ in range(3))
        g = torch.randn(batch, 2 * c, length, device=device)
        times, outs = [], []
        for fn in (kernels.diag_birnn_triton, diag_birnn_torch):
            out = fn(x, w, u, b)
            outs.append(
                torch.cat([out.flatten(), *(t.flatten() for t in torch.autograd.grad(out, (x, w, u, b), g))])
            )
            sync()
            t0 = time.perf_counter()
            for _ in range(5):
                torch.autograd.grad(fn(x, w, u, b), (x, w, u, b), g)
            sync()
            times.append((time.perf_counter() - t0) / 5 * 1e3)
        diff = max_rel_diff(outs[0], outs[1])
        failed += [] if diff <= tolerance else [f"diag recurrence (C={c}, L={length})"]
        print(f"  {f'({c}, {length})':<12} {diff:10.2e} {times[0]:10.2f} {times[1]:10.2f}", flush=True)
    return failed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--tolerance", type=float, default=1e-3)
    ap.add_argument("--device", default="cuda", help="cpu: a dry run of this script without a GPU")
    args = ap.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        print("gpu_check: no CUDA device", file=sys.stderr)
        return 2
    torch.set_flush_denormal(True)
    name = torch.cuda.get_device_name() if args.device == "cuda" else "cpu (dry run)"
    print(f"device {name}, torch {torch.__version__}, CUDA {torch.version.cuda}")
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    failed = []
    print(
        f"\n1. CUDA vs CPU, 8 windows, TF32 off (tolerance {args.tolerance:g}): output max |difference| / "
        "scale, gradient ||difference|| / ||CPU||"
    )
    for key in MODELS:
        d_out, d_grad = compare(key, args.device)
        ok = max(d_out, d_grad) <= args.tolerance
        failed += [] if ok else [key]
        print(f"  {key:<24} {d_out:10.2e} {d_grad:10.2e}  {'ok' if ok else 'MISMATCH'}", flush=True)
    torch.backends.cuda.matmul.allow_tf32 = True
    torch.backends.cudnn.allow_tf32 = True
    print(f"\n2. training step, batch {args.batch}, W = {WINDOW}, {args.steps} steps: windows/s")
    print(f"  {'model':<24} {'float32':>10} {'bf16':>10}")
    for key in MODELS:
        fp32 = throughput(key, args.batch, args.steps, False, args.device)
        bf16 = throughput(key, args.batch, args.steps, True, args.device)
        print(f"  {key:<24} {fp32:10.0f} {bf16:10.0f}", flush=True)
    if args.device == "cuda" or os.environ.get("TRITON_INTERPRET") == "1":
        failed += recurrence_alone(args.batch, args.tolerance, args.device)
    if failed:
        print(f"\nMISMATCH on CUDA: {', '.join(failed)}")
        return 1
    print("\nall 14 models agree with the CPU reference")
    return 0


if __name__ == "__main__":
    sys.exit(main())
