"""Convolutions of the 1-D models run channels last: Conv1d / ConvTranspose1d (the nn modules, same
parameters and state_dict) that, given a (B, C, 1, L) map in torch.channels_last (NHWC) memory, run as
2-D convolutions of height 1.

oneDNN's channels-last kernels ran a training step of the encoder-decoders 15-25 % faster than its
channel-major 1-D ones (forward at ~95 % of SGEMM against 69-80 %). Given a (B, C, L) tensor they are
the plain nn modules.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import nn

from .isa import cpu_avx2_widest


def to_nhwc(x: torch.Tensor) -> torch.Tensor:
    """(B, C, L) -> a channels-last (B, C, 1, L) map."""
    return x.unsqueeze(2).contiguous(memory_format=torch.channels_last)


class Flatten(nn.Flatten):
    """nn.Flatten whose gradient comes back in its input's memory layout.

    Flattening a channels-last map copies it into channel-major order, so autograd's gradient arrives
    channel-major; the ReLU before it then mixes two layouts in its backward, which took 3.1 ms (1
    thread) instead of 0.26 for the Shallow CNN's last map (batch 256). One copy into the input's
    layout here costs 0.28 ms.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.start_dim != 1 or self.end_dim != -1 or x.is_contiguous() or not x.requires_grad:
            return super().forward(x)
        return _FlattenKeepLayout.apply(x)


class _FlattenKeepLayout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        ctx.shape, ctx.stride = x.shape, x.stride()
        return x.reshape(x.shape[0], -1)

    @staticmethod
    def backward(ctx, dy):
        return torch.empty_strided(ctx.shape, ctx.stride, dtype=dy.dtype, device=dy.device).copy_(
            dy.reshape(ctx.shape))


@functools.cache
def im2col_convs_pay() -> bool:
    """Whether `Conv1d`'s GEMM paths train faster than oneDNN's kernels: on a CPU whose widest vectors
    are AVX2. There (an AMD EPYC, Zen 3) the CNN steps ran 1.07-1.28x faster with them and the
    encoder-decoders' 1.03-1.21x; on an AVX-512 CPU (Intel) the CNNs' 0.91-0.97x, so oneDNN's stay
    there (the encoders' weight-gradient path was not measured on it)."""
    return cpu_avx2_widest()


class Conv1d(nn.Conv1d):
    """nn.Conv1d that also takes a channels-last (B, C, 1, L) map, as a 2-D convolution of height 1.

    `gemm`, on a CPU where it pays (`im2col_convs_pay`), for an unpadded map:
    * "full" (the CNNs' small strided maps): forward and backward as an im2col and one GEMM each
      (`_Im2colConv`);
    * "weights" (the encoder-decoders' encoders): oneDNN's forward and input gradient, the weight
      gradient as one GEMM (`_ConvGemmWeightGrad`), for layers of 32 input channels or more;
    * "none": oneDNN's kernels. The same parameters on every path."""

    GEMMS = ("none", "full", "weights")

    def __init__(self, *args, gemm: str = "none", **kwargs):
        super().__init__(*args, **kwargs)
        if gemm not in self.GEMMS:
            raise ValueError(f"gemm must be one of {self.GEMMS}, got {gemm!r}")
        self.gemm = gemm

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 4:
            return super().forward(x)
        if self.gemm == "full" and self._gemm_applies(x):
            return _Im2colConv.apply(x, self.weight, self.bias, self.stride[0])
        if self.gemm == "weights" and self.in_channels >= 32 and self._gemm_applies(x):
            return _ConvGemmWeightGrad.apply(x, self.weight, self.bias, self.stride[0])
        return F.conv2d(x, self.weight.unsqueeze(2), self.bias, (1, self.stride[0]))

    def _gemm_applies(self, x: torch.Tensor) -> bool:
        # (autocast casts the plain op's inputs; the GEMM paths are float32/64 only, like the one below)
        return (x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64)
                and self.padding == (0,) and self.dilation == (1,) and self.groups == 1
                and not torch.is_autocast_enabled("cpu") and im2col_convs_pay())


def _im2col(x: torch.Tensor, k: int, s: int) -> torch.Tensor:
    """(B * L_out, k * C): row (b, t) holds x[b, t*s : t*s + k, :] of a channels-last (B, C, 1, L) map,
    the k taps' C channels in a row, which in channels-last memory is one contiguous run (the copy
    reads whole rows)."""
    b, c, _, length = x.shape
    out_len = (length - k) // s + 1
    rows = x.permute(0, 2, 3, 1).reshape(b, length, c)  # a view for a channels-last x
    return rows.as_strided((b, out_len, k * c), (rows.stride(0), s * c, 1)).reshape(b * out_len, k * c)


class _Im2colConv(torch.autograd.Function):
    """An unpadded Conv1d, stride s, on a channels-last (B, C, 1, L) map as one GEMM of its im2col
    (`_im2col`) against the weight as (O, k*C). Backward: dW = dy^T @ im2col, dx the overlap-add of
    dy @ W's k column blocks. Output and dx channels-last."""

    @staticmethod
    def forward(ctx, x, weight, bias, s):
        b, c, _, length = x.shape
        o, _, k = weight.shape
        cols = _im2col(x, k, s)
        out_len = cols.shape[0] // b
        w = weight.permute(0, 2, 1).reshape(o, k * c)
        out = torch.empty((b, o, 1, out_len), dtype=x.dtype, memory_format=torch.channels_last)
        flat = out.permute(0, 2, 3, 1).view(b * out_len, o)
        if bias is None:
            torch.mm(cols, w.t(), out=flat)
        else:
            torch.addmm(bias, cols, w.t(), out=flat)
        ctx.save_for_backward(cols, w)
        ctx.dims = (b, c, length, o, k, s, out_len, bias is not None)
        return out

    @staticmethod
    def backward(ctx, dy):
        cols, w = ctx.saved_tensors
        b, c, length, o, k, s, out_len, has_bias = ctx.dims
        dyl = dy.permute(0, 2, 3, 1).reshape(b * out_len, o)  # a view for a channels-last dy
        dx = dw = db = None
        if ctx.needs_input_grad[0]:
            dcols = (dyl @ w).view(b, out_len, k, c)
            rows = dy.new_zeros(b, length, c)
            for j in range(k):  # tap j of output t read input row t*s + j
                rows[:, j: j + s * (out_len - 1) + 1: s] += dcols[:, :, j]
            dx = rows.view(b, 1, length, c).permute(0, 3, 1, 2)
        if ctx.needs_input_grad[1]:
            dw = (dyl.t() @ cols).view(o, k, c).transpose(1, 2).contiguous()
        if has_bias and ctx.needs_input_grad[2]:
            db = dyl.sum(0)
        return dx, dw, db, None


class _ConvGemmWeightGrad(torch.autograd.Function):
    """An unpadded Conv1d, stride s, on a channels-last (B, C, 1, L) map: oneDNN's forward and input
    gradient, the weight gradient as one GEMM, dy^T (O, B*L_out) @ im2col(x) (B*L_out, k*C), the im2col
    made in the backward (the forward saves only x, as oneDNN's does). On the AMD EPYC (AVX2), batch
    256, W = 100, the encoder layers 32 -> 64 (k 7) to 256 -> 512 (k 3) trained 1.05-1.32x faster than
    with oneDNN's backward-weights kernel (1 and 2 threads); the 3 -> 32 (k 10) input layer 0.88-0.91x,
    so it keeps oneDNN's. dx and dW both as GEMMs (no oneDNN backward) measured 0.69-1.20x."""

    @staticmethod
    def forward(ctx, x, weight, bias, s):
        ctx.save_for_backward(x, weight)
        ctx.dims = (s, bias is not None)
        return F.conv2d(x, weight.unsqueeze(2), bias, (1, s))

    @staticmethod
    def backward(ctx, dy):
        x, weight = ctx.saved_tensors
        s, has_bias = ctx.dims
        o, c, k = weight.shape
        dy = dy.contiguous(memory_format=torch.channels_last)
        dyl = dy.permute(0, 2, 3, 1).reshape(-1, o)  # (B*L_out, O), a view
        dx = dw = db = None
        if ctx.needs_input_grad[0]:
            one, zero = [1, 1], [0, 0]
            dx = torch.ops.aten.convolution_backward(
                dy, x, weight.unsqueeze(2), None, [1, s], zero, one, False, zero, 1, [True, False, False]
            )[0]
        if ctx.needs_input_grad[1]:
            dw = (dyl.t() @ _im2col(x, k, s)).view(o, k, c).transpose(1, 2).contiguous()
        if has_bias and ctx.needs_input_grad[2]:
            db = dyl.sum(0)
        return dx, dw, db, None


class ConvTranspose1d(nn.ConvTranspose1d):
    """nn.ConvTranspose1d that also takes a channels-last (B, C, 1, L) map (see Conv1d)."""

    def forward(self, x: torch.Tensor, output_size=None) -> torch.Tensor:
        if x.dim() != 4:
            return super().forward(x, output_size)
        wide = self.in_channels >= 128 and self.kernel_size[0] <= 5
        # (under CPU autocast the plain op, which autocast casts; the GEMM path is float32/64 only)
        if wide and self.stride[0] == 1 and x.device.type == "cpu" and not torch.is_autocast_enabled("cpu"):
            return _ConvTransposeGemmWeightGrad.apply(x, self.weight, self.bias)
        stride, padding = (1, self.stride[0]), (0, self.output_padding[0])
        return F.conv_transpose2d(x, self.weight.unsqueeze(2), self.bias, stride, output_padding=padding)


class _ConvTransposeGemmWeightGrad(torch.autograd.Function):
    """Stride-1 ConvTranspose on a channels-last (B, C, 1, L) map, weight (C, O, k), whose backward
    computes the weight gradient as one GEMM, x^T (C, B*L) @ im2col(dy) (B*L, k*O). The encoder-decoders'
    layers with C >= 128 and k <= 5 ran their backward 1.07-1.35x faster than with oneDNN's
    backward-weights kernel (1 and 2 threads); the C = 64, k = 7 layer measured no gain. Forward and
    input gradient stay oneDNN's. CPU only (it measured oneDNN; on CUDA the layer stays cuDNN's,
    autocast included)."""

    @staticmethod
    def forward(ctx, x, weight, bias):
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        return F.conv_transpose2d(x, weight.unsqueeze(2), bias)

    @staticmethod
    def backward(ctx, dy):
        x, weight = ctx.saved_tensors
        c, o, k = weight.shape
        dy = dy.contiguous(memory_format=torch.channels_last)
        dx = dw = db = None
        if ctx.needs_input_grad[0]:
            w4, one, zero = weight.unsqueeze(2), [1, 1], [0, 0]
            dx = torch.ops.aten.convolution_backward(
                dy, x, w4, None, one, zero, one, True, zero, 1, [True, False, False]
            )[0]
        dyl = dy.squeeze(2).transpose(1, 2)  # (B, L + k - 1, O), contiguous
        if ctx.needs_input_grad[1]:
            # (B*L, k*O): row (b, t) holds dy[b, t + j, :] for j = 0..k-1, as y[t + j] took x[t] @ W[:, :, j].
            # Tap-major: the copy reads whole O-runs of dy (O-major read k floats at a time: 3x slower)
            cols = dyl.unfold(1, k, 1).transpose(2, 3).reshape(-1, k * o)
            dw = (x.squeeze(2).transpose(1, 2).reshape(-1, c).t() @ cols).view(c, k, o).transpose(1, 2)
            dw = dw.contiguous()
        if ctx.has_bias and ctx.needs_input_grad[2]:
            db = dyl.sum((0, 1))
        return dx, dw, db
