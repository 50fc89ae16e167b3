"""The RNN/LSTM benchmarks' per-step head, Linear -> ReLU -> Linear, with a fused backward on CPU.

The head runs on every time step of every window (25,600 rows for a batch of 256 at W = 100), so its
(rows, 256) hidden activations are tens of MB, and autograd's backward walks them five times: the
last Linear's input gradient (an outer product), the ReLU mask, that Linear's weight gradient, the
first Linear's bias gradient, each a separate pass through memory. Here one numba pass does all four
per row while the row is in cache; the first Linear's weight and input gradients stay two GEMMs,
the weight's as (x^T d)^T, which MKL runs 1.3x faster than d^T x for this skinny shape (K = 32).
The forward is nn.Sequential's own ops (the same bits); the backward matches autograd's to round-off
(its sums run in another order; tested in float64). Measured in the benchmarks' training step (batch
256, W = 100, interleaved in one process): 1.05-1.16x faster at 1 and 2 threads.

fastmath stays off and the row partition is fixed (PARTS), so the sums come out the same on every run
and thread count.
"""

from __future__ import annotations

from contextlib import contextmanager

import numba
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

from .diag_rnn import numba_threads

PARTS = 16  # row blocks with their own partial sums of dW2 and db1: the parallel tasks
_enabled = True


@numba.njit(cache=True, parallel=True)
def _backward(r, g, w2, d, dw2_part, db1_part):
    """r (N, H) = ReLU output, g (N, O) = output gradient, w2 (O, H) -> d (N, H) the gradient before the
    ReLU, and per row block p: dw2_part[p] = g^T r, db1_part[p] = sum of d, over the block's rows."""
    n, hidden = r.shape
    outs = w2.shape[0]
    chunk = (n + PARTS - 1) // PARTS
    for p in numba.prange(PARTS):
        dw2 = np.zeros((outs, hidden), dtype=r.dtype)
        db1 = np.zeros(hidden, dtype=r.dtype)
        for i in range(p * chunk, min(n, (p + 1) * chunk)):
            for j in range(hidden):
                d[i, j] = 0
            for k in range(outs):
                gk = g[i, k]
                for j in range(hidden):
                    d[i, j] += gk * w2[k, j]
                    dw2[k, j] += gk * r[i, j]
            for j in range(hidden):
                if r[i, j] <= 0:  # ReLU's gradient is 0 where its output is (threshold_backward's rule)
                    d[i, j] = 0
                db1[j] += d[i, j]
        dw2_part[p] = dw2
        db1_part[p] = db1


class _StepHead(torch.autograd.Function):
    @staticmethod
    def forward(ctx, h, w1, b1, w2, b2):
        r = F.relu(F.linear(h, w1, b1), inplace=True)  # what nn.Sequential(Linear, ReLU, Linear) runs
        ctx.save_for_backward(h, r, w1, w2)
        return F.linear(r, w2, b2)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        h, r, w1, w2 = ctx.saved_tensors
        x, r2 = h.reshape(-1, h.shape[-1]), r.reshape(-1, r.shape[-1])
        g = grad.reshape(-1, grad.shape[-1]).contiguous()
        d = torch.empty_like(r2)
        dw2 = r2.new_empty(PARTS, *w2.shape)
        db1 = r2.new_empty(PARTS, r2.shape[1])
        w2 = w2.detach().contiguous()
        numba_threads()
        _backward(r2.numpy(), g.numpy(), w2.numpy(), d.numpy(), dw2.numpy(), db1.numpy())
        dh = (d @ w1).view(h.shape) if ctx.needs_input_grad[0] else None
        return dh, (x.t() @ d).t(), db1.sum(0), dw2.sum(0), g.sum(0)


def fused(head: nn.Sequential, h: torch.Tensor) -> bool:
    """Whether `step_head` takes the fused path: CPU, autograd on, float32/64, one hidden layer."""
    return (
        _enabled
        and h.device.type == "cpu"
        and torch.is_grad_enabled()
        and h.dtype in (torch.float32, torch.float64)
        and len(head) == 3
        and isinstance(head[0], nn.Linear)
        and type(head[1]) is nn.ReLU
        and isinstance(head[2], nn.Linear)
        and head[0].bias is not None
        and head[2].bias is not None
    )


@contextmanager
def unfused():
    """Inside, heads run their plain modules: a FLOP counter then sees the backward's products too."""
    global _enabled
    before, _enabled = _enabled, False
    try:
        yield
    finally:
        _enabled = before


def step_head(head: nn.Sequential, h: torch.Tensor) -> torch.Tensor:
    """`head(h)` for h (..., hidden): the same forward, on CPU with the fused backward."""
    if not fused(head, h):
        return head(h)
    first, last = head[0], head[2]
    return _StepHead.apply(h, first.weight, first.bias, last.weight, last.bias)
