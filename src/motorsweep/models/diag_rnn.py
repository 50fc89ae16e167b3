"""The diagonal bidirectional RNN of the paper's recurrent skip connections, exact and fast.

Recurrence, per channel and per direction (elementwise, so channels never mix):

    h_t = tanh(w * x_t + u * h_{t-1} + b),   h_{-1} = 0

The backward direction runs the same recurrence from the last step to the first; the output is
cat[forward, backward] on the channel axis (the order `nn.RNN(bidirectional=True)` uses).

Why a custom autograd Function: tanh makes the recurrence inherently sequential (a parallel scan would
not be exact), so its cost is the number of Python-level ops per time step. Stepping it with autograd
records about five graph nodes per step and direction. Here instead

* the input part w * x_t + b of every step is one whole-tensor op, and the whole batch and all channels
  move together, so a time step is two in-place ops per direction (addcmul, tanh) under no_grad;
* the backward is the reverse-time recurrence of the same shape,
  dz_t = (dh_t + u * dz_{t+1}) * (1 - h_t^2), two in-place ops per step and direction, after which
  dx, dw, du, db are whole-tensor products and sums;
* the time axis sits second, (B, L, C): moving it there from the convolutions' (B, C, L) is a fast
  batched 2-D transpose, while a time-major (L, B, C) copy is several times slower on CPU; a step's
  slice (B, C) is still contiguous along channels.

`diag_birnn_reference` is the plain step-by-step version, the ground truth for tests and the bench.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.autograd.function import once_differentiable


def _per_direction(p: torch.Tensor, d: int) -> torch.Tensor:
    """Row d of a (2, C) per-direction parameter; a shared (C,) parameter serves both directions."""
    return p if p.dim() == 1 else p[d]


class _DiagBiRecurrence(torch.autograd.Function):
    """Both directions of the diagonal recurrence on a batch-major block.

    x: (B, L, C) contiguous; w, u, b: (C,) shared or (2, C) per direction. Returns h: (B, L, 2, C) with
    h[:, :, 0] the forward and h[:, :, 1] the backward direction, both in time order.
    """

    @staticmethod
    def forward(ctx, x, w, u, b):
        n_steps = x.shape[1]
        # (B, L, D, C), D = 1 when w and b are shared: the input part of every step in one op
        z = torch.addcmul(b, w, x.unsqueeze(2))
        h = x.new_empty(x.shape[0], n_steps, 2, x.shape[2])
        zf, zb = z[:, :, 0].unbind(1), z[:, :, -1].unbind(1)
        hf, hb = h[:, :, 0].unbind(1), h[:, :, 1].unbind(1)
        uf, ub = _per_direction(u, 0), _per_direction(u, 1)
        last = n_steps - 1
        torch.tanh(zf[0], out=hf[0])
        torch.tanh(zb[last], out=hb[last])
        for t in range(1, n_steps):
            s = last - t  # the backward direction's step t, in time order
            torch.addcmul(zf[t], uf, hf[t - 1], out=hf[t]).tanh_()
            torch.addcmul(zb[s], ub, hb[s + 1], out=hb[s]).tanh_()
        ctx.save_for_backward(x, h, w, u, b)
        return h

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_h):
        x, h, w, u, b = ctx.saved_tensors
        last = h.shape[1] - 1
        dz = torch.empty_like(h).copy_(grad_h)  # (B, L, 2, C), becomes dLoss/dz_t in place
        dtanh = torch.addcmul(h.new_ones(()), h, h, value=-1.0)  # 1 - h^2 in one pass
        dzf, dzb = dz[:, :, 0].unbind(1), dz[:, :, 1].unbind(1)
        gf, gb = dtanh[:, :, 0].unbind(1), dtanh[:, :, 1].unbind(1)
        uf, ub = _per_direction(u, 0), _per_direction(u, 1)
        dzf[last].mul_(gf[last])
        dzb[0].mul_(gb[0])
        for t in range(last - 1, -1, -1):
            s = last - t
            # h_t feeds its own output and, through u, the next step of its direction
            dzf[t].addcmul_(uf, dzf[t + 1]).mul_(gf[t])
            dzb[s].addcmul_(ub, dzb[s - 1]).mul_(gb[s])

        # x, w and b enter both directions alike: with shared parameters the two directions' dz add up
        # first, which halves the work of dx, dw and db
        dz_both = dz[:, :, 0] + dz[:, :, 1] if w.dim() == 1 or b.dim() == 1 else None  # (B, L, C)
        dx = dw = du = db = None
        if ctx.needs_input_grad[0]:
            if w.dim() == 1:
                dx = dz_both * w
            else:
                dx = torch.addcmul(dz[:, :, 0] * w[0], dz[:, :, 1], w[1])
        if ctx.needs_input_grad[1]:
            dw = (dz_both * x).sum((0, 1)) if w.dim() == 1 else (dz * x.unsqueeze(2)).sum((0, 1))
        if ctx.needs_input_grad[2]:
            # the previous step of the forward direction is t-1, of the backward direction t+1
            duf = (dz[:, 1:, 0] * h[:, :-1, 0]).sum((0, 1))
            dub = (dz[:, :-1, 1] * h[:, 1:, 1]).sum((0, 1))
            du = duf + dub if u.dim() == 1 else torch.stack((duf, dub))
        if ctx.needs_input_grad[3]:
            db = dz_both.sum((0, 1)) if b.dim() == 1 else dz.sum((0, 1))
        return dx, dw, du, db


def diag_birnn(x: torch.Tensor, w: torch.Tensor, u: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Bidirectional diagonal RNN, fast exact path.

    x: (B, C, L); w, u, b: (C,) shared by both directions or (2, C) per direction (row 0 forward).
    Returns (B, 2C, L) = cat[forward, backward] on channels.
    """
    batch, channels, n_steps = x.shape
    h = _DiagBiRecurrence.apply(x.transpose(1, 2).contiguous(), w, u, b)
    return h.reshape(batch, n_steps, 2 * channels).transpose(1, 2).contiguous()


def diag_birnn_reference(x: torch.Tensor, w: torch.Tensor, u: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Plain step-by-step bidirectional diagonal RNN with autograd (ground truth; slow).

    Same arguments and result as `diag_birnn`.
    """
    outs = []
    for d, seq in enumerate((x, x.flip(-1))):
        wd, ud, bd = (_per_direction(p, d) for p in (w, u, b))
        h = torch.zeros_like(seq[:, :, 0])
        steps = []
        for t in range(seq.shape[-1]):
            h = torch.tanh(wd * seq[:, :, t] + ud * h + bd)
            steps.append(h)
        out = torch.stack(steps, dim=-1)
        outs.append(out if d == 0 else out.flip(-1))
    return torch.cat(outs, dim=1)


class DiagBiRNN(nn.Module):
    """Bidirectional diagonal RNN, (B, C, L) -> (B, 2C, L).

    w, u, b have shape (C,) when `shared` (one set for both directions: the published model's count) or
    (2, C) (row 0 forward, row 1 backward). Initialisation as the authors': w = 1, u ~ N(0, u_std^2),
    b = 0; h0 = 0. `impl`: "fast" (the custom Function) or "reference" (step by step, for comparison).
    """

    IMPLS = ("fast", "reference")

    def __init__(self, channels: int, shared: bool = True, u_std: float = 0.01, impl: str = "fast"):
        super().__init__()
        if impl not in self.IMPLS:
            raise ValueError(f"DiagBiRNN impl must be one of {self.IMPLS}, got {impl!r}")
        shape = (channels,) if shared else (2, channels)
        self.channels, self.shared, self.impl = channels, shared, impl
        self.w = nn.Parameter(torch.ones(shape))
        self.u = nn.Parameter(torch.randn(shape) * u_std)
        self.b = nn.Parameter(torch.zeros(shape))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        fn = diag_birnn if self.impl == "fast" else diag_birnn_reference
        return fn(x, self.w, self.u, self.b)

    def extra_repr(self) -> str:
        return f"{self.channels}, shared={self.shared}, impl={self.impl!r}"
