"""Triton kernels of the bidirectional diagonal recurrence: the CUDA path, one launch per pass.

    h_t = tanh(w * x_t + u * h_{t-1} + b)        (forward direction; the backward one runs t = L-1 .. 0)

The same recurrence and layout as the numba kernels of `diag_kernels`: x channels last (B, L, C), output
(B, L, 2C) = cat[fwd, bwd] on channels, float32 arithmetic (a bf16 or fp16 input under autocast is read
as it is and widened), tanh as the same rational function (`diag_kernels.tanh32`). One program owns a
(batch row, channel block, direction) and walks its time loop on the device, so a step costs no kernel
launch: the torch formulation launches two small kernels per step and direction in each pass.

The backward is the reverse-time recurrence dz_t = (dh_t + u * dz_{t+1}) * (1 - h_t^2) on the saved
outputs. Each program writes its direction's part of dx and its row's partial sums of dw, du, db; the
caller adds them up, so no atomics are used and the sums are the same on every run.

The kernels run on CUDA. With TRITON_INTERPRET=1 (set before this module is imported) they run on CPU
tensors through Triton's interpreter, which is how the tests check them on a machine without a GPU.
"""

from __future__ import annotations

import torch
import triton
import triton.language as tl

_HI = tl.constexpr(7.99881172180175781)  # as diag_kernels: beyond it tanh rounds to +-1 in float32
_TINY = tl.constexpr(0.0004)  # below it tanh(v) == v to float32 precision


@triton.jit
def _tanh(v):
    """float32 tanh, Eigen's 13/6 rational form (diag_kernels.tanh32): max abs error 4e-7."""
    x = tl.minimum(tl.maximum(v, -_HI), _HI)
    x2 = x * x
    p = x2 * -2.76076847742355e-16 + 2.00018790482477e-13
    p = x2 * p + -8.60467152213735e-11
    p = x2 * p + 5.12229709037114e-08
    p = x2 * p + 1.48572235717979e-05
    p = x2 * p + 6.37261928875436e-04
    p = x2 * p + 4.89352455891786e-03
    p = x * p
    q = x2 * 1.19825839466702e-06 + 1.18534705686654e-04
    q = x2 * q + 2.26843463243900e-03
    q = x2 * q + 4.89352518554385e-03
    return tl.where(tl.abs(v) < _TINY, v, p / q)


@triton.jit
def _program(C, BLOCK_C: tl.constexpr):
    """This program's batch row, direction, channel indices and their mask."""
    c = tl.program_id(1) * BLOCK_C + tl.arange(0, BLOCK_C)
    return tl.program_id(0).to(tl.int64), tl.program_id(2), c, c < C


@triton.jit
def _direction_row(p_ptr, d, c, m, C):
    """Direction d's row of a (2, C) parameter, as float32."""
    return tl.load(p_ptr + d * C + c, mask=m, other=0.0).to(tl.float32)


@triton.jit
def _forward_kernel(x_ptr, w_ptr, u_ptr, b_ptr, out_ptr, L, C, BLOCK_C: tl.constexpr):
    """x (B, L, C); w, u, b (2, C); out (B, L, 2C). Program (row, channel block, direction)."""
    row, d, c, m = _program(C, BLOCK_C)
    w = _direction_row(w_ptr, d, c, m, C)
    u = _direction_row(u_ptr, d, c, m, C)
    b = _direction_row(b_ptr, d, c, m, C)
    x_row = x_ptr + row * L * C + c
    o_row = out_ptr + row * L * 2 * C + d * C + c
    h = tl.zeros([BLOCK_C], dtype=tl.float32)
    for k in range(0, L):
        t = k + d * (L - 1 - 2 * k)  # d = 0: k; d = 1: L-1-k
        xv = tl.load(x_row + t * C, mask=m, other=0.0).to(tl.float32)
        h = _tanh((w * xv + b) + u * h)  # the numba kernel's order of operations
        tl.store(o_row + t * 2 * C, h, mask=m)


@triton.jit
def _backward_kernel(
    x_ptr, h_ptr, g_ptr, w_ptr, u_ptr, dx_ptr, dw_ptr, du_ptr, db_ptr, B, L, C, BLOCK_C: tl.constexpr
):
    """x (B, L, C); h, g (B, L, 2C); w, u (2, C). Writes dx (2, B, L, C) per direction and the partial
    sums dw, du, db (2, B, C) of this program's row."""
    row, d, c, m = _program(C, BLOCK_C)
    w = _direction_row(w_ptr, d, c, m, C)
    u = _direction_row(u_ptr, d, c, m, C)
    x_row = x_ptr + row * L * C + c
    h_row = h_ptr + row * L * 2 * C + d * C + c
    g_row = g_ptr + row * L * 2 * C + d * C + c
    dx_row = dx_ptr + (d * B + row) * L * C + c
    dz = tl.zeros([BLOCK_C], dtype=tl.float32)
    dw = tl.zeros([BLOCK_C], dtype=tl.float32)
    du = tl.zeros([BLOCK_C], dtype=tl.float32)
    db = tl.zeros([BLOCK_C], dtype=tl.float32)
    for k in range(0, L):
        t = (L - 1 - k) + d * (2 * k + 1 - L)  # the reverse of this direction's order: d = 0: L-1-k; d = 1: k
        hv = tl.load(h_row + t * 2 * C, mask=m, other=0.0)
        # h_t fed the step visited just before (t+1 forward, t-1 backward) through u
        du += dz * hv
        gv = tl.load(g_row + t * 2 * C, mask=m, other=0.0).to(tl.float32)
        dz = (gv + u * dz) * (1.0 - hv * hv)
        xv = tl.load(x_row + t * C, mask=m, other=0.0).to(tl.float32)
        tl.store(dx_row + t * C, w * dz, mask=m)
        dw += dz * xv
        db += dz
    part = (d * B + row) * C + c
    tl.store(dw_ptr + part, dw, mask=m)
    tl.store(du_ptr + part, du, mask=m)
    tl.store(db_ptr + part, db, mask=m)


def _grid(n: int, c: int) -> tuple[tuple[int, int, int], int]:
    block = min(128, triton.next_power_of_2(c))
    return (n, triton.cdiv(c, block), 2), block


def _both_directions(p: torch.Tensor) -> torch.Tensor:
    """A (C,) shared or (2, C) per-direction parameter as a contiguous float32 (2, C) tensor."""
    p = p.detach()
    return (p.expand(2, -1) if p.dim() == 1 else p).float().contiguous()


class DiagBiRecurrenceTriton(torch.autograd.Function):
    """x (B, C, L) in any layout (channels last passes as it is); w, u, b (C,) or (2, C).

    Returns (B, 2C, L) float32 = cat[fwd, bwd], channels last; dx comes back in x's dtype."""

    @staticmethod
    def forward(ctx, x, w, u, b):
        xl = x.detach().transpose(1, 2).contiguous()  # (B, L, C): free when x is channels last
        n, length, c = xl.shape
        out = torch.empty(n, length, 2 * c, device=x.device, dtype=torch.float32)
        grid, block = _grid(n, c)
        wd, ud, bd = (_both_directions(p) for p in (w, u, b))
        _forward_kernel[grid](xl, wd, ud, bd, out, length, c, BLOCK_C=block)
        ctx.save_for_backward(xl, out, w, u, b)
        return out.transpose(1, 2)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        xl, out, w, u, b = ctx.saved_tensors
        n, length, c = xl.shape
        gl = grad.transpose(1, 2).contiguous()
        dx = torch.empty(2, n, length, c, device=xl.device, dtype=torch.float32)
        partial = [torch.empty(2, n, c, device=xl.device, dtype=torch.float32) for _ in range(3)]
        grid, block = _grid(n, c)
        wd, ud = _both_directions(w), _both_directions(u)
        _backward_kernel[grid](xl, out, gl, wd, ud, dx, *partial, n, length, c, BLOCK_C=block)
        dx = dx.sum(0).to(xl.dtype)
        # (2, B, C) partial sums -> (C,) for a parameter both directions share, else (2, C)
        dw, du, db = (
            (s.sum((0, 1)) if p.dim() == 1 else s.sum(1)).to(p.dtype)
            for s, p in zip(partial, (w, u, b), strict=True)
        )
        return dx.transpose(1, 2), dw, du, db


def diag_birnn_triton(x: torch.Tensor, w: torch.Tensor, u: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The bidirectional diagonal RNN through the Triton kernels: same arguments and result as
    `diag_rnn.diag_birnn` (the result in float32)."""
    return DiagBiRecurrenceTriton.apply(x, w, u, b)
