"""The RNN/LSTM benchmarks' per-step head, Linear -> ReLU -> Linear, with a fused backward on CPU.

The head runs on every time step of every window (25,600 rows for a batch of 256 at W = 100), so its
(rows, 256) hidden activations are tens of MB, and autograd's backward walks them five times: the
last Linear's input gradient (an outer product), the ReLU mask, that Linear's weight gradient, the
first Linear's bias gradient, each a separate pass through memory. Here one numba pass does all four
per row while the row is in cache; the first Linear's weight and input gradients stay two GEMMs,
the weight's as (x^T d)^T, which MKL runs 1.3x faster than d^T x for this skinny shape (K = 32).
Measured in the benchmarks' training step (batch 256, W = 100, interleaved in one process): 1.05-1.16x
faster at 1 and 2 threads. On an AVX2 CPU (AMD's Zen 3) those two GEMMs ran at about half of SGEMM's
rate, and oneDNN's backward of the forward's 1x1 convolution gives both 1.10x (1 thread) and 1.38x (2
threads) faster: RNN/LSTM steps 1.01-1.11x (`conv_backward_pays`).

The forward reads the rows where the RNN left them (its CPU output is time-major under the batch-first
view), with no copy, and in float32 runs the first Linear and its ReLU as oneDNN's 1x1 convolution with
the ReLU fused, over the rows viewed as a channels-last map: for K = 32 that convolution ran 1.9-2.1x
faster than MKL's GEMM (4.6 against 9.6 ms at 1 thread), and the fused ReLU saves a pass over the 26 MB
of hidden activations; training steps 1.09-1.13x faster at 1 thread, 1.03-1.13x at 2. Its sums may run
in another order than nn.Linear's, so the forward agrees with nn.Sequential's to float32 round-off
(float64 keeps nn.Linear's GEMM, on the rows in their memory order: a BLAS may round a row by where
it sits among the rows, as MKL does on AMD's AVX2 CPUs); the backward matches autograd's to round-off
(tested in float64).

fastmath stays off and the row partition is fixed (PARTS), so the numba sums come out the same on every
run and thread count.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

from .diag_rnn import numba_threads
from .isa import cpu_avx2_widest
from .switch import Switch

PARTS = 16  # row blocks with their own partial sums of dW2 and db1: the parallel tasks
_fast = Switch()  # off: the plain modules (`unfused`)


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


def _rows(h: torch.Tensor):
    """h (B, L, K) as (N, K) rows in its memory order (no copy where h is batch- or time-major), the
    (n0, n1) split of N that order has, and the map from (N, X) row results back to (B, L, X)."""
    b, length, k = h.shape
    if h.stride() == (k, b * k, 1) and b > 1 and length > 1:  # time-major under a batch-first view
        rows = h.transpose(0, 1).reshape(length * b, k)
        return rows, (length, b), lambda y: y.view(length, b, -1).transpose(0, 1)
    h = h.contiguous()
    return h.view(b * length, k), (b, length), lambda y: y.view(b, length, -1)


# oneDNN's convolution with a fused ReLU (what Inductor's CPU fusions call), where this build has it
_ONEDNN = torch.backends.mkldnn.is_available()
_CONV_RELU = getattr(torch.ops.mkldnn, "_convolution_pointwise", None) if _ONEDNN else None


def _hidden(x: torch.Tensor, split: tuple[int, int], w: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """ReLU(F.linear(x, w, bias)) for rows x (N, K): in float32, where oneDNN is there, its 1x1
    convolution with the ReLU fused, of the rows viewed as an (n0, K, 1, n1) channels-last map (their
    memory as it is)."""
    if x.dtype != torch.float32 or not _CONV_RELU:
        return F.relu(F.linear(x, w, bias), inplace=True)
    n0, n1 = split
    x4 = x.view(n0, n1, -1).permute(0, 2, 1).unsqueeze(2)
    y = _CONV_RELU(x4, w[:, :, None, None], bias, [0, 0], [1, 1], [1, 1], 1, "relu", [None], "")
    return y.permute(0, 2, 3, 1).reshape(n0 * n1, w.shape[0])  # a view where oneDNN kept channels last


def conv_backward_pays() -> bool:
    """Whether the first Linear's backward runs faster as oneDNN's 1x1-convolution backward than as two
    MKL GEMMs: on a CPU whose widest vectors are AVX2."""
    return cpu_avx2_widest()


def _first_linear_backward(x, split, w1, d, input_grad: bool):
    """The first Linear's input and weight gradients (dx or None, dW1) for rows x (N, K) and d (N, H), the
    gradient at its output: on a CPU where it pays (`conv_backward_pays`), in float32, oneDNN's backward of
    the forward's 1x1 convolution, both in one call; else two GEMMs, the weight's as (x^T d)^T."""
    if not (x.dtype == torch.float32 and _CONV_RELU and conv_backward_pays()):
        return (d @ w1 if input_grad else None), (x.t() @ d).t()
    n0, n1 = split
    as_map = lambda rows: rows.view(n0, n1, -1).permute(0, 2, 1).unsqueeze(2)  # noqa: E731 (n0, C, 1, n1)
    dx, dw, _ = torch.ops.aten.convolution_backward(
        as_map(d), as_map(x), w1[:, :, None, None], None, [1, 1], [0, 0], [1, 1], False, [0, 0], 1,
        [input_grad, True, False],
    )
    dx = dx.permute(0, 2, 3, 1).reshape(n0 * n1, -1) if input_grad else None  # a view: channels last
    return dx, dw.view(w1.shape)


def _forward(h, w1, b1, w2, b2):
    """The head on h (B, L, K) -> (output (B, L, O), its rows x, their hidden ReLU output r, the map
    from rows back to (B, L, ...), the rows' (n0, n1) split)."""
    x, split, back = _rows(h)
    r = _hidden(x, split, w1, b1)
    return back(F.linear(r, w2, b2)), x, r, back, split


class _StepHead(torch.autograd.Function):
    @staticmethod
    def forward(ctx, h, w1, b1, w2, b2):
        out, x, r, back, split = _forward(h, w1, b1, w2, b2)
        ctx.save_for_backward(x, r, w1, w2)
        ctx.back, ctx.split = back, split
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        x, r, w1, w2 = ctx.saved_tensors
        back = ctx.back
        g = grad.new_empty(r.shape[0], grad.shape[-1])
        back(g).copy_(grad)  # the output gradient's rows in the order of the forward's rows
        d = torch.empty_like(r)
        dw2 = r.new_empty(PARTS, *w2.shape)
        db1 = r.new_empty(PARTS, r.shape[1])
        w2 = w2.detach().contiguous()
        numba_threads()
        _backward(r.numpy(), g.numpy(), w2.numpy(), d.numpy(), dw2.numpy(), db1.numpy())
        dh, dw1 = _first_linear_backward(x, ctx.split, w1, d, ctx.needs_input_grad[0])
        return (back(dh) if dh is not None else None), dw1, db1.sum(0), dw2.sum(0), g.sum(0)


def _applies(head: nn.Sequential, h: torch.Tensor) -> bool:
    """Whether `step_head` runs its own path: CPU, h (B, L, K), float32/64, no autocast (whose dtype its
    kernels do not take), one hidden layer."""
    return (
        _fast.on
        and h.device.type == "cpu"
        and not torch.is_autocast_enabled("cpu")
        and h.dim() == 3
        and h.dtype in (torch.float32, torch.float64)
        and len(head) == 3
        and isinstance(head[0], nn.Linear)
        and type(head[1]) is nn.ReLU
        and isinstance(head[2], nn.Linear)
        and head[0].bias is not None
        and head[2].bias is not None
    )


def fused(head: nn.Sequential, h: torch.Tensor) -> bool:
    """Whether `step_head` takes the fused backward: its own path, with autograd on."""
    return _applies(head, h) and torch.is_grad_enabled()


def unfused():
    """Inside, heads run their plain modules: a FLOP counter then sees the backward's products too, and
    the modules' forward hooks fire (`describe`)."""
    return _fast.off()


def step_head(head: nn.Sequential, h: torch.Tensor) -> torch.Tensor:
    """`head(h)` for h (B, L, hidden): the same function; on CPU the forward above (validation too,
    1.3-1.7x faster there for 2,048 windows) and, with autograd on, the fused backward."""
    if not _applies(head, h):
        return head(h)
    params = (head[0].weight, head[0].bias, head[2].weight, head[2].bias)
    if torch.is_grad_enabled():
        return _StepHead.apply(h, *params)
    return _forward(h, *params)[0]
