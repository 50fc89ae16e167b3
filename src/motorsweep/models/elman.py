"""nn.RNN (tanh or ReLU) on CPU with fewer ops per time step: the RNN skips' and the RNN benchmarks'.

PyTorch's CPU nn.RNN runs each time step as ATen ops in both passes; its backward adds a dW_hh product
and accumulations to every step. Here only the recurrence is sequential, two ops per step and pass:

    forward   z_t = P_t + h_{t-1} W_hh^T, h_t = f(z_t),   P = x W_ih^T + b_ih + b_hh (one GEMM)
    backward  dz_t = (dh_t + dz_{t+1} W_hh) * f'(z_t)     (1 - h_t^2 for tanh, [h_t > 0] for ReLU)

and the weight and input gradients are one GEMM each over all steps. Time-major inside, so a step is
one contiguous (B, H) block. In float32 the tanh is `diag_kernels.tanh32_` (torch's CPU tanh_ took 4.4
ns an element here, 4.6x longer); its error, 3.6e-7 against float64 tanh, is a few float32 ulps. Same
parameters and result as the module, to that error (tested against it).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.autograd.function import once_differentiable

from .diag_kernels import tanh32_
from .switch import Switch

_fast = Switch()  # off: the plain modules (`plain`)


def _tanh_(block: torch.Tensor) -> torch.Tensor:
    """tanh in place on a contiguous CPU block: the vectorised float32 kernel, else torch's."""
    if block.dtype != torch.float32:
        return block.tanh_()
    tanh32_(block.numpy())
    return block


class _ElmanRNN(torch.autograd.Function):
    """One direction of one layer. x (L, B, C) time-major contiguous; returns h (L, B, H) in time order."""

    @staticmethod
    def forward(ctx, x, w_ih, w_hh, b_ih, b_hh, reverse: bool, relu: bool):
        length, n, c = x.shape
        z = torch.addmm(b_ih + b_hh, x.view(length * n, c), w_ih.t()).view(length, n, -1)
        order = range(length - 1, -1, -1) if reverse else range(length)
        act = torch.Tensor.relu_ if relu else _tanh_
        w_t, prev = w_hh.t(), None
        for t in order:  # h_t overwrites z_t in place
            if prev is not None:
                torch.addmm(z[t], prev, w_t, out=z[t])  # (not addmm_, which FLOP counters miss)
            prev = act(z[t])
        ctx.save_for_backward(x, w_ih, w_hh, z)
        ctx.reverse, ctx.relu = reverse, relu
        return z

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        x, w_ih, w_hh, h = ctx.saved_tensors
        length, n, c = x.shape
        size = h.shape[2]
        dz = grad.clone(memory_format=torch.contiguous_format)  # one copy, whatever grad's layout
        if ctx.relu:  # ReLU's gradient is 0 where its output is (threshold_backward's rule)
            slope = (h > 0).to(h.dtype)
        else:
            slope = torch.addcmul(torch.ones((), dtype=h.dtype), h, h, value=-1.0)  # 1 - h^2
        order = range(length) if ctx.reverse else range(length - 1, -1, -1)
        nxt = None
        for t in order:
            if nxt is not None:
                torch.addmm(dz[t], nxt, w_hh, out=dz[t])
            nxt = dz[t].mul_(slope[t])
        # h_{t-1} in this direction's order: the step before in time, or after when it runs backwards
        now, before = (dz[:-1], h[1:]) if ctx.reverse else (dz[1:], h[:-1])
        flat = dz.view(length * n, size)
        dw_hh = now.reshape(-1, size).t() @ before.reshape(-1, size)
        dw_ih = (x.view(length * n, c).t() @ flat).t().contiguous()  # for c = 3 5x faster than flat^T x
        db = flat.sum(0)
        dx = (flat @ w_ih).view(length, n, c) if ctx.needs_input_grad[0] else None
        return dx, dw_ih, dw_hh, db, db, None, None


def supported(rnn: nn.Module, x: torch.Tensor) -> bool:
    """Whether `time_major` and `batch_major` run this module on this input: CPU, an nn.RNN with biases,
    batch-first, no dropout between layers while training, no autocast (nn.RNN runs autocast's dtype
    there)."""
    return (
        _fast.on
        and type(rnn) is nn.RNN
        and x.device.type == "cpu"
        and not torch.is_autocast_enabled("cpu")
        and rnn.nonlinearity in ("tanh", "relu")
        and rnn.bias
        and rnn.batch_first
        and (rnn.num_layers == 1 or rnn.dropout == 0 or not rnn.training)
    )


def plain():
    """Inside, nn.RNNs run their own forward, so their forward hooks fire (`describe`)."""
    return _fast.off()


def _directions(rnn: nn.RNN, layer: int, xt: torch.Tensor) -> list[torch.Tensor]:
    """Each direction's (L, B, H) output of one layer on its time-major input xt (L, B, C)."""
    outs = []
    for suffix in ("", "_reverse")[: 2 if rnn.bidirectional else 1]:
        names = (f"{n}_l{layer}{suffix}" for n in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"))
        params = (getattr(rnn, name) for name in names)
        outs.append(_ElmanRNN.apply(xt, *params, suffix != "", rnn.nonlinearity == "relu"))
    return outs


def time_major(rnn: nn.RNN, x: torch.Tensor) -> torch.Tensor:
    """`rnn(x)[0]` for x (B, L, C), zero initial state, as nn.RNN's CPU output is laid out: (B, L, H *
    directions) under which the memory is time-major, (L, B, ...)."""
    h = x.transpose(0, 1).contiguous()  # (L, B, C)
    for layer in range(rnn.num_layers):
        outs = _directions(rnn, layer, h)
        h = outs[0] if len(outs) == 1 else torch.cat(outs, dim=2)
    return h.transpose(0, 1)


def batch_major(rnn: nn.RNN, x: torch.Tensor) -> torch.Tensor:
    """`rnn(x)[0]` for x (B, L, C), zero initial state, batch-major (the skips' layout): (B, L, H *
    directions)."""
    if rnn.num_layers > 1:
        return time_major(rnn, x).contiguous()
    outs = _directions(rnn, 0, x.transpose(0, 1).contiguous())
    if len(outs) == 1:
        return outs[0].transpose(0, 1).contiguous()
    return torch.cat([o.transpose(0, 1) for o in outs], dim=2)  # one copy: concatenated batch-major
