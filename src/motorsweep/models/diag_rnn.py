"""The diagonal bidirectional RNN of the paper's recurrent skip connections, exact and fast.

Recurrence, per channel and per direction (elementwise, so channels never mix):

    h_t = tanh(w * x_t + u * h_{t-1} + b),   h_{-1} = 0

The backward direction runs the same recurrence from the last step to the first; the output is
cat[forward, backward] on the channel axis (the order `nn.RNN(bidirectional=True)` uses).

Four implementations of the one recurrence, all (B, C, L) -> (B, 2C, L):
- `diag_birnn` on CPU: the numba kernels of `diag_kernels`, one compiled pass forward and one backward
  (batch rows in parallel, channels as SIMD lanes; time stays sequential, since tanh admits no exact
  parallel scan), reading the channels-last convolution's output (B, L, C) as it is and writing the
  result channels last (other layouts are copied once); float32/64 (a bf16 or fp16 input is widened).
- `diag_birnn` on CUDA: the Triton kernels of `diag_triton`, the same two passes with the time loop on
  the device (float32 arithmetic; a bf16 input under autocast is widened).
- `diag_birnn_torch`, where Triton is missing (and for float64 on CUDA): torch ops in a custom autograd
  Function, two in-place ops per time step and direction in both passes (`_DiagBiRecurrence`).
- `diag_birnn_reference`: plain step by step with autograd, the ground truth for tests and the bench.
The layouts measured for the fast paths, and those dropped, are in docs/reference.md, section 5.
"""

from __future__ import annotations

import functools
from contextlib import contextmanager

import numba
import numpy as np
import torch
from torch import nn
from torch.autograd.function import once_differentiable

from . import diag_kernels


@contextmanager
def _one_cpu_thread(t: torch.Tensor):
    """Run the per-step loop on one CPU thread.

    Each step is a handful of tiny elementwise ops; with two or more intra-op threads every op pays an
    OpenMP fork/join, which costs far more than the op itself (measured here: 1.4-6 ms per step with 2
    threads on a busy machine vs 20-60 us with 1). Whole-tensor work outside the loop keeps all threads.
    """
    n = torch.get_num_threads()
    if t.device.type != "cpu" or n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _per_direction(p: torch.Tensor, d: int) -> torch.Tensor:
    """Row d of a (2, C) per-direction parameter; a shared (C,) parameter serves both directions."""
    return p if p.dim() == 1 else p[d]


def _param_grad(grads: tuple[torch.Tensor, torch.Tensor], p: torch.Tensor) -> torch.Tensor:
    """Per-direction (C,) gradients -> the gradient of p: their sum if p is shared, else stacked (2, C)."""
    return grads[0] + grads[1] if p.dim() == 1 else torch.stack(grads)


class _DiagBiRecurrence(torch.autograd.Function):
    """Both directions of the diagonal recurrence on a batch-major block.

    x: (B, L, C) contiguous; w, u, b: (C,) shared or (2, C) per direction. Returns (h_fwd, h_bwd), each
    (B, L, C) in time order. One buffer per direction rather than a stacked (B, L, 2, C) one: at the
    paper's batch of 256 the stacked deepest level passes 32 MB, where glibc hands each allocation back
    to the OS and every batch pays its page faults again.
    """

    @staticmethod
    def forward(ctx, x, w, u, b, channels_last=False):
        ctx.channels_last = channels_last  # the caller's layout, for dx
        last = x.shape[1] - 1
        # the input part w * x_t + b of every step in one op; the loop then overwrites it with h in place
        hf = torch.addcmul(_per_direction(b, 0), _per_direction(w, 0), x)
        hb = torch.addcmul(_per_direction(b, 1), _per_direction(w, 1), x)
        sf, sb = hf.unbind(1), hb.unbind(1)  # per-step (B, C) views
        uf, ub = _per_direction(u, 0), _per_direction(u, 1)
        with _one_cpu_thread(x):
            sf[0].tanh_()
            sb[last].tanh_()
            for t in range(1, last + 1):
                s = last - t  # the backward direction's t-th step, in time order
                sf[t].addcmul_(uf, sf[t - 1]).tanh_()
                sb[s].addcmul_(ub, sb[s + 1]).tanh_()
        ctx.save_for_backward(x, hf, hb, w, u, b)
        return hf, hb

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_f, grad_b):
        x, hf, hb, w, u, b = ctx.saved_tensors
        last = x.shape[1] - 1
        # dz: dLoss/d(pre-activation), built in place over the incoming gradients
        dzf = grad_f.clone(memory_format=torch.contiguous_format)
        dzb = grad_b.clone(memory_format=torch.contiguous_format)
        one = hf.new_ones(())
        gf = torch.addcmul(one, hf, hf, value=-1.0).unbind(1)  # 1 - h^2 per step
        gb = torch.addcmul(one, hb, hb, value=-1.0).unbind(1)
        sf, sb = dzf.unbind(1), dzb.unbind(1)
        uf, ub = _per_direction(u, 0), _per_direction(u, 1)
        with _one_cpu_thread(x):
            sf[last].mul_(gf[last])
            sb[0].mul_(gb[0])
            for t in range(last - 1, -1, -1):
                s = last - t
                # h_t feeds its own output and, through u, the next step of its own direction
                sf[t].addcmul_(uf, sf[t + 1]).mul_(gf[t])
                sb[s].addcmul_(ub, sb[s - 1]).mul_(gb[s])

        def total(g: torch.Tensor) -> torch.Tensor:
            return g.sum((0, 1))  # over batch and time: (B, L, C) -> (C,)

        dx = dw = du = db = None
        if ctx.needs_input_grad[0]:
            if w.dim() == 1:
                dx = (dzf + dzb).mul_(w)
            else:
                dx = torch.addcmul(dzf * w[0], dzb, w[1])
            # hand dx back in the memory layout x came in (channel-major or channels last), so the
            # convolution before us gets the gradient layout it runs fastest on
            if not ctx.channels_last:
                dx = dx.transpose(1, 2).contiguous().transpose(1, 2)
        if ctx.needs_input_grad[1]:
            dw = total((dzf + dzb) * x) if w.dim() == 1 else torch.stack((total(dzf * x), total(dzb * x)))
        if ctx.needs_input_grad[2]:
            # the previous step of the forward direction is t-1, of the backward direction t+1
            du = _param_grad((total(dzf[:, 1:] * hf[:, :-1]), total(dzb[:, :-1] * hb[:, 1:])), u)
        if ctx.needs_input_grad[3]:
            db = _param_grad((total(dzf), total(dzb)), b)
        return dx, dw, du, db, None


def numba_threads() -> int:
    """Give numba's pool as many threads as torch's intra-op pool (within the cores numba started).

    With numba's OpenMP layer, launching its pool (on first use) resets OpenMP's thread count, which is
    torch's too: torch's count is put back, or a one-thread job would run on every core from then on."""
    n_torch = torch.get_num_threads()
    n = max(1, min(n_torch, numba.config.NUMBA_NUM_THREADS))
    if numba.get_num_threads() != n:
        numba.set_num_threads(n)
    if torch.get_num_threads() != n_torch:
        torch.set_num_threads(n_torch)
    return n


def _both_directions(p: torch.Tensor) -> np.ndarray:
    """A (C,) shared or (2, C) per-direction parameter as a contiguous (2, C) numpy array."""
    p = p.detach()
    return (p.expand(2, -1) if p.dim() == 1 else p).contiguous().numpy()


class _DiagBiRecurrenceNumba(torch.autograd.Function):
    """CPU: the whole recurrence, forward and backward, in the numba kernels of `diag_kernels`.

    x: (B, C, L) float32 or float64; w, u, b: (C,) or (2, C). Returns (B, 2C, L) = cat[fwd, bwd]. The
    kernels work channels last: a channels-last x (the encoder-decoder's layout) passes in as it is and
    the result and dx come back channels last; any other x is copied once.
    """

    @staticmethod
    def forward(ctx, x, w, u, b):
        xl = x.detach().transpose(1, 2).contiguous()  # (B, L, C): free when x is channels last
        out = xl.new_empty(xl.shape[0], xl.shape[1], 2 * xl.shape[2])
        numba_threads()
        diag_kernels.forward(
            xl.numpy(), _both_directions(w), _both_directions(u), _both_directions(b), out.numpy()
        )
        ctx.save_for_backward(xl, out, w, u, b)
        return out.transpose(1, 2)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        xl, out, w, u, b = ctx.saved_tensors
        n, c = xl.shape[0], xl.shape[2]
        gl = grad.transpose(1, 2).contiguous()
        dx = torch.empty_like(xl)
        partial = [xl.new_empty(n, 2, c) for _ in range(3)]  # dw, du, db per batch row and direction
        numba_threads()
        diag_kernels.backward(
            xl.numpy(),
            out.numpy(),
            gl.numpy(),
            _both_directions(w),
            _both_directions(u),
            dx.numpy(),
            *(p.numpy() for p in partial),
        )
        dw, du, db = (
            _param_grad(tuple(s.sum(0).unbind(0)), p) for s, p in zip(partial, (w, u, b), strict=True)
        )
        return dx.transpose(1, 2), dw, du, db


def diag_birnn(x: torch.Tensor, w: torch.Tensor, u: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Bidirectional diagonal RNN, fast exact path (numba kernels on CPU, Triton kernels on CUDA).

    x: (B, C, L); w, u, b: (C,) shared by both directions or (2, C) per direction (row 0 forward).
    Returns (B, 2C, L) = cat[forward, backward] on channels.
    """
    if x.device.type == "cpu":
        if x.dtype not in (torch.float32, torch.float64):  # bf16 or fp16 (autocast): widened, as on CUDA
            x, w, u, b = (t.float() for t in (x, w, u, b))
        return _DiagBiRecurrenceNumba.apply(x, w, u, b)
    kernels = _triton_kernels() if x.device.type == "cuda" and x.dtype != torch.float64 else None
    if kernels is not None:
        return kernels.diag_birnn_triton(x, w, u, b)
    return diag_birnn_torch(x, w, u, b)


@functools.cache
def _triton_kernels():
    """The Triton module (CUDA), or None where Triton is not installed (the per-step torch ops then)."""
    try:
        from . import diag_triton
    except ImportError:
        return None
    return diag_triton


def diag_birnn_torch(x: torch.Tensor, w: torch.Tensor, u: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The same recurrence as torch ops (CUDA without Triton): one in-place op pair per step and direction.

    Same arguments and result as `diag_birnn`.
    """
    channels_last = x.stride(1) == 1
    hf, hb = _DiagBiRecurrence.apply(x.transpose(1, 2).contiguous(), w, u, b, channels_last)
    if channels_last:  # the encoder-decoder's layout: (B, L, 2C) viewed as (B, 2C, L)
        return torch.cat((hf, hb), dim=2).transpose(1, 2)
    # one pass back to channel-major, both directions written straight into the output
    return torch.cat((hf.transpose(1, 2), hb.transpose(1, 2)), dim=1)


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
    b = 0; h0 = 0. `impl`: "fast" (`diag_birnn`: numba on CPU, Triton on CUDA) or "reference" (step by
    step, for comparison).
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
