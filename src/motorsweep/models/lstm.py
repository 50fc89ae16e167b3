"""nn.LSTM on CPU with two calls per time step and pass: the LSTM benchmarks' recurrence in training.

PyTorch's CPU nn.LSTM runs every time step as a handful of ATen ops in both passes (the GEMM, then the
gates one op at a time over memory) and its backward adds weight-gradient products to every step.
Here only the recurrence is sequential, per step one MKL GEMM of the whole batch and one numba kernel
over its rows, in PyTorch's gate order (i, f, g, o):

    forward   z_t = P_t + h_{t-1} W_hh^T,  i, f, o = sigmoid(z_i, z_f, z_o),  g = tanh(z_g),
              c_t = f c_{t-1} + i g,  h_t = o tanh(c_t),          P = x W_ih^T + b_ih + b_hh (one GEMM)
    backward  the gates' gradients dz_t from dh_t and the cell's dc_{t+1}, then dh_{t-1} += dz_t W_hh

and the weight gradients are one GEMM over all steps, [h_{t-1}, x_t, 1]^T dz. Time-major inside, so a
step is one contiguous (B, 4H) block. In float32 tanh is `diag_kernels`' vectorising rational form
(max abs error 3.6e-7) and sigmoid(v) = (1 + tanh(v / 2)) / 2, an identity, so float64 (gradcheck) runs
math.tanh and is exact. fastmath stays off and a row's gates are one task, so the kernels give the same
bits on every run. Same parameters and result as nn.LSTM, to float32 round-off (tested against it).

Measured on an AVX2 CPU (AMD's Zen 3, batch 256, W = 100, 3 -> 32, forward and backward with the input's
gradient): 1.44x (one layer) and 1.29x (two) faster than nn.LSTM at 1 thread, 1.34x and 1.23x at 2.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import nn
from torch.autograd.function import once_differentiable

from .diag_kernels import tanh_lane as _tanh
from .diag_rnn import numba_threads
from .switch import Switch

_fast = Switch()  # off: the plain modules (`plain`)


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _gates_forward(z, c, tc, h, t, tp):
    """Step t: z[t] (B, 4H), the pre-activations, becomes the gates' activations in place, and c[t],
    tanh(c[t]), h[t] (B, H) are written from them and c[tp], the step before (none where tp < 0).
    Each loop runs over contiguous lanes of a row-local copy, so it vectorises (the four gates computed
    lane by lane in one loop ran 2.4x slower)."""
    n, four = z.shape[1], z.shape[2]
    size = four // 4
    one = np.ones(1, dtype=z.dtype)[0]  # a bare 0.5 (or 1 / 2) would promote float32 to float64
    half = one / (one + one)
    for i in numba.prange(n):
        a = np.empty(four, dtype=z.dtype)
        for j in range(four):  # sigmoid(v) = (1 + tanh(v / 2)) / 2; g's tanh takes v whole
            a[j] = z[t, i, j] * half
        for j in range(2 * size, 3 * size):
            a[j] = a[j] + a[j]
        for j in range(four):
            a[j] = _tanh(a[j])
        for j in range(2 * size):
            a[j] = half + half * a[j]
        for j in range(3 * size, four):
            a[j] = half + half * a[j]
        for j in range(four):
            z[t, i, j] = a[j]
        if tp >= 0:
            for j in range(size):
                c[t, i, j] = a[size + j] * c[tp, i, j] + a[j] * a[2 * size + j]
        else:
            for j in range(size):
                c[t, i, j] = a[j] * a[2 * size + j]
        for j in range(size):
            tc[t, i, j] = _tanh(c[t, i, j])
        for j in range(size):
            h[t, i, j] = a[3 * size + j] * tc[t, i, j]


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _gates_backward(dh, gates, c, tc, dc, dz, t, tp):
    """Step t back: from dh[t] (B, H), the whole gradient at h_t, and dc (B, H), the cell's gradient from
    the step after (updated in place to the one for c[tp]), write dz[t] (B, 4H) at the pre-activations."""
    n, size = dh.shape[1], dh.shape[2]
    one = np.ones(1, dtype=dh.dtype)[0]
    for i in numba.prange(n):
        g, d = gates[t, i], dz[t, i]
        for j in range(size):
            ig, fg, gg, og = g[j], g[size + j], g[2 * size + j], g[3 * size + j]
            tj = tc[t, i, j]
            dhj = dh[t, i, j]
            dcj = dc[i, j] + dhj * og * (one - tj * tj)
            before = c[tp, i, j] if tp >= 0 else 0 * tj
            d[j] = dcj * gg * ig * (one - ig)
            d[size + j] = dcj * before * fg * (one - fg)
            d[2 * size + j] = dcj * ig * (one - gg * gg)
            d[3 * size + j] = dhj * tj * og * (one - og)
            dc[i, j] = dcj * fg


class _LSTM(torch.autograd.Function):
    """One direction of one layer. x (L, B, C) time-major contiguous; returns h (L, B, H) in time order."""

    @staticmethod
    def forward(ctx, x, w_ih, w_hh, b_ih, b_hh, reverse: bool):
        length, n, c_in = x.shape
        size = w_hh.shape[1]
        # the pre-activations, then (in place, step by step) the gates' activations
        z = torch.addmm(b_ih + b_hh, x.view(length * n, c_in), w_ih.t()).view(length, n, 4 * size)
        h, c, tc = (x.new_empty(length, n, size) for _ in range(3))
        arrays = z.numpy(), c.numpy(), tc.numpy(), h.numpy()
        w_t, tp = w_hh.t(), -1
        numba_threads()
        for t in range(length - 1, -1, -1) if reverse else range(length):
            if tp >= 0:
                torch.addmm(z[t], h[tp], w_t, out=z[t])  # (not addmm_, which FLOP counters miss)
            _gates_forward(*arrays, t, tp)
            tp = t
        ctx.save_for_backward(x, w_ih, w_hh, h, c, tc, z)
        ctx.reverse = reverse
        return h

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        x, w_ih, w_hh, h, c, tc, gates = ctx.saved_tensors
        length, n, c_in = x.shape
        four, size = w_hh.shape
        dh = grad.clone(memory_format=torch.contiguous_format)  # gains each step's part through W_hh
        dz = torch.empty_like(gates)
        dc = h.new_zeros(n, size)
        arrays = dh.numpy(), gates.numpy(), c.numpy(), tc.numpy(), dc.numpy(), dz.numpy()
        w_hh = w_hh.detach()
        numba_threads()
        order = list(range(length)) if ctx.reverse else list(range(length - 1, -1, -1))
        for s, t in enumerate(order):
            tp = order[s + 1] if s + 1 < length else -1  # the step before in the forward's order
            _gates_backward(*arrays, t, tp)
            if tp >= 0:
                torch.addmm(dh[tp], dz[t], w_hh, out=dh[tp])
        # every weight gradient in one GEMM over all steps: [h_{t-1}, x_t, 1]^T dz_t, h_{t-1} the step
        # before in this direction's order (0 at its first step); for C = 3 1.5x faster than x^T dz
        # and dz summed apart (MKL is slow on a 3-wide operand)
        cols = x.new_empty(length, n, size + c_in + 1)
        first, earlier, later = (-1, slice(None, -1), slice(1, None))
        if not ctx.reverse:
            first, earlier, later = 0, slice(1, None), slice(None, -1)
        cols[first, :, :size] = 0
        cols[earlier, :, :size] = h[later]
        cols[:, :, size:-1] = x
        cols[:, :, -1] = 1
        flat = dz.view(length * n, four)
        grads = cols.view(length * n, -1).t() @ flat  # (H + C + 1, 4H)
        dw_hh, dw_ih, db = grads[:size].t().contiguous(), grads[size:-1].t().contiguous(), grads[-1]
        dx = (flat @ w_ih).view(length, n, c_in) if ctx.needs_input_grad[0] else None
        return dx, dw_ih, dw_hh, db, db, None


def supported(lstm: nn.Module, x: torch.Tensor) -> bool:
    """Whether `time_major` runs this module on this input: CPU, float32/64, autograd on (without it
    nn.LSTM's inference path was as fast: 44.6 against 46.3 ms, the Shallow LSTM's forward at batch 256,
    one thread), an nn.LSTM with biases, no projections, batch-first, no dropout between layers while
    training, no autocast."""
    return (
        _fast.on
        and type(lstm) is nn.LSTM
        and x.device.type == "cpu"
        and x.dtype in (torch.float32, torch.float64)
        and torch.is_grad_enabled()
        and not torch.is_autocast_enabled("cpu")
        and lstm.bias
        and lstm.batch_first
        and lstm.proj_size == 0
        and (lstm.num_layers == 1 or lstm.dropout == 0 or not lstm.training)
    )


def plain():
    """Inside, nn.LSTMs run their own forward, so their forward hooks fire (`describe`)."""
    return _fast.off()


def time_major(lstm: nn.LSTM, x: torch.Tensor) -> torch.Tensor:
    """`lstm(x)[0]` for x (B, L, C), zero initial state, as nn.LSTM's CPU output is laid out: (B, L, H *
    directions) under which the memory is time-major, (L, B, ...)."""
    h = x.transpose(0, 1).contiguous()  # (L, B, C)
    for layer in range(lstm.num_layers):
        outs = []
        for suffix in ("", "_reverse")[: 2 if lstm.bidirectional else 1]:
            names = (f"{n}_l{layer}{suffix}" for n in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"))
            params = (getattr(lstm, name) for name in names)
            outs.append(_LSTM.apply(h, *params, suffix != ""))
        h = outs[0] if len(outs) == 1 else torch.cat(outs, dim=2)
    return h.transpose(0, 1)
